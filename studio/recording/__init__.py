"""The Foxglove side of the studio: skyrail's traffic recorded to MCAP (record.py, skyrail record, and the sim's
shot.mcap), a recording published back on Zenoh (replay.py), the live Foxglove WebSocket view (view.py, served by
record.py's tool shell) and the one translation of skyrail messages into Foxglove data they all write
(foxglove_sink.py: raw channels, JSON mirrors, and the 3D scene of foxglove_scene.py, a view over the live scene
of studio.live, a drone's frames from frames.py). Above the live scene and the measures (the recorder draws the cut
and the framing errors), under the report (which reads a recording back)."""
