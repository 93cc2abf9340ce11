"""The scenario benchmark and the plant against the model: scenarios.py (the seeded families of shots; their draws
in families.py, made of shot_parts.py's parts, checked fair by fairness.py), scores.py (a flown shot's scores
against the bounds), evaluate.py (skyrail eval, the runner and its tables), sweep.py (eval --sweep), plantcheck.py
(a run on another plant held against the ideal twin's, eval --compare) and identify.py (skyrail identify, the
planner model's parameters fitted on a plant). Above the report and the measures it scores and draws with."""
