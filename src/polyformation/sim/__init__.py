"""Executors of many robots: the NumPy phase engine, the fused numba kernels, the mission engine
(perturbations and events), ``run_scenario``, which picks one and returns a result object, the
swarm of robot processes (``swarm``) and flights on bodies (``flight``)."""
