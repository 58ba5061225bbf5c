"""Simulation only: the NumPy phase engine, the fused numba kernels, the mission engine
(perturbations and events) and ``run_scenario``, which picks one and returns a result object.
No middleware and no radio: robot processes and flights on bodies are in ``runtime``."""
