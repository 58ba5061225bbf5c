"""The mathematics: the per-robot laws, the ring and its chains, the estimators and the stopping
rule, the exact stability analysis, polygons, the description of perturbations and events, and
the ring as it changes. No I/O, no engines: everything here is a function of its arguments."""
