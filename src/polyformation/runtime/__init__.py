"""What runs robots outside the simulation: robot processes (``node``) and their messages
(``wire``) over a transport (``transport``: Zenoh), the launcher of a swarm of robot processes
and its ground station (``launcher``), the bodies that carry robots (``body``: kinematic;
``crazyflow_body``: simulated Crazyflies; ``cflib_body``: real ones) and flights on them
(``flight``)."""
