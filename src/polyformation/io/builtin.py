"""The built-in scenarios (``BUILTIN``: scenario tables by name, each described in one line in
``BUILTIN_ABOUT``), which ``polyform run NAME`` and ``io.scenario.load_scenario`` take by name.

Examples
--------
>>> BUILTIN["hexagon-120"]["robots"]
120
"""

from __future__ import annotations

__all__ = ["BUILTIN", "BUILTIN_ABOUT", "builtin_names"]

#: Built-in scenarios.
BUILTIN: dict[str, dict] = {
    # Section V-B: 120 robots, hexagon, S = {1, 21, ..., 101}, dt = 0.05, alpha = 0.5.
    # The paper does not state sigma; sigma = 2 is unstable here (chains of 20 need
    # alpha*dt < 0.00308). Estimation uses Section V-A's alpha = 0.5, dt = 0.01.
    "hexagon-120": {
        "name": "hexagon-120",
        "robots": 120,
        "vertices": [1, 21, 41, 61, 81, 101],
        "r_star": [[-4, -8], [-8, 0], [-4, 8], [4, 8], [8, 0], [4, -8]],
        "estimation": {"strategy": "latest", "alpha": 0.5, "dt": 0.01},
        "formation": {"sigma": 1, "alpha": 0.5, "dt": 0.05, "tolerance": 1e-3,
                      "max_steps": 24000},
        "initial": {"seed": 0, "spread": 10.0},
    },
    # Section V-C: 7 Crazyflies, triangle, S = {0, 2, 5}; estimation dt = 1, alpha = 0.1;
    # formation dt = 0.2, alpha = 0.3 and r* columns (1,-2), (2,2), (-3,0).
    "triangle-7": {
        "name": "triangle-7",
        "robots": 7,
        "vertices": [0, 2, 5],
        "r_star": [[1, -2], [2, 2], [-3, 0]],
        "estimation": {"strategy": "latest", "alpha": 0.1, "dt": 1.0},
        "formation": {"sigma": 1, "alpha": 0.3, "dt": 0.2, "tolerance": 1e-3,
                      "max_steps": 1500},
        "initial": {"seed": 0, "spread": 2.0},
    },
    # Section V-C flown on Crazyflies: triangle-7 with a start layout, arena and limits for a
    # room. The paper's start layout is a photograph not in its source, so the drones start on
    # a circle of radius 1.49 m in ring order (robot 0, the anchor, where the triangle centred
    # on the origin needs it); the excitation is 0.5 m/s so that counting stays below 0.4 m/s.
    "crazyflie-7": {
        "name": "crazyflie-7",
        "robots": 7,
        "vertices": [0, 2, 5],
        "r_star": [[1, -2], [2, 2], [-3, 0]],
        "estimation": {"strategy": "latest", "alpha": 0.1, "dt": 1.0, "excitation": [0.5, 0]},
        "formation": {"sigma": 1, "alpha": 0.3, "dt": 0.2, "tolerance": 0.01,
                      "max_steps": 1500},
        "initial": {"positions": [[1.333, -0.667], [1.353, 0.627], [0.353, 1.448],
                                  [-0.912, 1.179], [-1.491, 0.022], [-0.947, -1.152],
                                  [0.31, -1.458]]},
        "flight": {"height": 1.0, "max_speed": 1.0, "arena": [-2.0, 2.0, -2.0, 2.0],
                   "safety_radius": 0.25,
                   "uris": [f"radio://0/80/2M/E7E7E7E70{i}" for i in range(7)]},
    },
    # Beyond the paper: 8 Crazyflies that start on the square they form, but twisted (vertex
    # robots 2 and 6 swapped, each robot between two vertex robots at their midpoint, so that
    # counting barely moves them): robots 2 and 6 go head on through the centre, 1 and 7, 3
    # and 5 swap places. The preflight refuses it without the safety filter (two drones would
    # come within the safety radius); with it (the default) it flies.
    "crossing-8": {
        "name": "crossing-8",
        "robots": 8,
        "vertices": [0, 2, 4, 6],
        "r_star": [[0, -2], [2, 0], [0, 2], [-2, 0]],
        "estimation": {"strategy": "latest", "alpha": 0.1, "dt": 1.0, "excitation": [0.5, 0]},
        "formation": {"sigma": 1, "alpha": 0.2, "dt": 0.2, "tolerance": 0.01,
                      "max_steps": 1500},
        "initial": {"positions": [[1, -1], [0, -1], [-1, -1], [-1, 0], [-1, 1], [0, 1], [1, 1],
                                  [1, 0]]},
        "flight": {"height": 1.0, "max_speed": 1.0, "arena": [-2.0, 2.0, -2.0, 2.0],
                   "safety_radius": 0.25,
                   "uris": [f"radio://0/80/2M/E7E7E7E70{i}" for i in range(8)]},
    },
}


#: One line on each built-in scenario (``polyform run --help`` and the docs list them all).
BUILTIN_ABOUT: dict[str, str] = {
    "hexagon-120": "the paper's Section V-B: 120 robots forming a hexagon",
    "triangle-7": "the paper's Section V-C experiment: 7 robots forming a triangle",
    "crazyflie-7": "triangle-7 laid out for 7 Crazyflies in a 4 m room; polyform fly's "
                   "default",
    "crossing-8": "8 Crazyflies on a twisted square whose straight paths cross; it flies "
                  "with the safety filter only",
}


def builtin_names() -> str:
    """The built-in scenarios, named and described in one line for help texts.

    Examples
    --------
    >>> builtin_names().split("; ")[0]
    "hexagon-120 (the paper's Section V-B: 120 robots forming a hexagon)"
    """
    return "; ".join(f"{name} ({BUILTIN_ABOUT[name]})" for name in BUILTIN)
