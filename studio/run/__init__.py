"""The demo and the service it starts besides the agents and the coordinator: launcher.py (skyrail demo, the
distributed run on one machine and its collector, and the flights skyrail bench --distributed is handed), cluster.py
(the run's child processes), scene.py (skyrail scene, the simulated set as a service) and soak.py (skyrail soak, the
demo flown for minutes, every process watched)."""
