"""The live shot as its watchers know it, pure: scene.py the one model of the scene flying (every drone's newest
state, plan, rail, framing, status and liveliness, the actors, the token's holders, the rounds, the cut), folded from
the decoded messages with the time passed in, and token_watch.py who holds the token. The director's studio, the
Foxglove scene and the monitor are views over it. At the bottom of studio beside the measures: it imports no room."""
