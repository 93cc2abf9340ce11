"""What a flown shot's cameras saw, measured, pure but for writing metrics.json: the cut (cut.py the editor's rules,
live_cut.py the same cut as the shot flies), every camera's picture at a moment (pictures.py) and the report's
numbers (metrics.py). The bottom of studio: every other room may use it, it uses none of them."""
