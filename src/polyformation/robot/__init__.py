"""One robot: the program every robot runs (``program``: estimation, chain versions, handover,
formation, crash detection), a ring of such robots stepped one by one (``agent.Swarm``), one robot
as its own process (``node``, ``wire``, ``transport``) and the bodies that carry robots
(``body``: kinematic; ``crazyflow_body``: simulated Crazyflies; ``cflib_body``: real ones)."""
