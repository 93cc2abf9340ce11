"""The vehicle: the layer everything else stands on and nobody owns.

The state and input layout, the Bebop-like dynamics (one ODE for the planner and the twin), the camera (intrinsics,
projection, the picture's pyramid) and the rail geometry. No I/O and nothing of the project above it: the planner
(``agent.mpcc``), the drone drivers (``bebop_bridge``) and the operator's tools all import it.
"""
