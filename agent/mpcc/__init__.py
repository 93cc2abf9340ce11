"""The per-drone MPCC of Nägeli et al. 2017 on the vehicle (``vehicle``: model, dynamics, camera, rails): the named
parameter layout, the problem, the solver and the planner. No I/O, no Zenoh."""
