"""One robot: the program every robot runs (``program``: estimation, chain versions, handover,
formation, crash detection) and a ring of such robots stepped one by one (``agent.Swarm``)."""
