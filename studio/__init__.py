"""The operator's side, in rooms by role, each importing only those below it (.importlinter's studio-rooms): cli.py on
run/ (the demo, its scene, the soak), director/ (the web studio) and evaluation/ (the scenario benchmark), on ops/ (the
operator's tools) and report/, on recording/ (the Foxglove side), on measure/ (the cut, the pictures, the metrics)."""
