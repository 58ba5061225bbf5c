"""One robot: the program every robot runs (``program``: estimation, chain versions, handover,
formation, crash detection), the same program compiled for one robot (``compiled``) and a ring
of such robots stepped one by one over an ideal network (``agent.Ring``). No middleware, no
radio: robot processes, transports and bodies are in ``runtime``."""
