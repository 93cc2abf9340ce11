"""The Foxglove side of the studio: skyrail's traffic recorded to MCAP (record.py, skyrail record, and the sim's
shot.mcap), a recording published back on Zenoh (replay.py), the live Foxglove WebSocket view (view.py, served by
record.py's tool shell) and the one translation of skyrail messages into a Foxglove scene they all write
(foxglove_scene.py). Above the measures (the recorder draws the cut and the framing errors), under the report (which
reads a recording back)."""
