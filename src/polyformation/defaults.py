"""Default parameters, in one place.

Every default that a user can override (CLI flag, scenario key, keyword argument) is read from here,
so that the CLI, the Python API and the docs agree.
"""

from __future__ import annotations

#: Estimation phase (paper, Section V-A): alpha = 0.5, dt = 0.01 s.
ESTIMATION_ALPHA = 0.5
ESTIMATION_DT = 0.01
#: Hard cap on estimation steps; the phase normally ends when every vertex robot has stopped.
ESTIMATION_MAX_STEPS = 500_000
#: The default counting strategy (Theorem 2); every strategy is registered in
#: ``model.estimators.STRATEGIES``.
ESTIMATION_STRATEGY = "latest"
#: Magnitude (and direction) of the virtual excitation velocity v_n(0) sent by a vertex robot.
EXCITATION = (1.0, 0.0)

#: Remark 2's stopping rule, made concrete (see ``estimators.StopRule``).
STOP_BAND = 0.25
STOP_WINDOW_FACTOR = 3.0
STOP_MIN_WINDOW = 50

#: Formation phase (paper, Section V-B): alpha = 0.5, dt = 0.05 s, sigma = 1.
FORMATION_ALPHA = 0.5
FORMATION_DT = 0.05
FORMATION_SIGMA = 1
FORMATION_TOLERANCE = 1e-3
FORMATION_MAX_STEPS = 20_000

#: Initial positions: uniform in a square of this half-width, from this seed.
INITIAL_SPREAD = 10.0
INITIAL_SEED = 0

#: Trajectory recording: keep every k-th state (the first and last state are always kept).
RECORD_EVERY = 10

#: Relative tolerance on the closure of the polygon: |sum r*| <= CLOSURE_RTOL * sum |r*_i|.
CLOSURE_RTOL = 1e-9

#: Largest ring any command accepts, and the step caps (a run keeps per-step outputs).
MAX_ROBOTS = 10_000_000
MAX_ESTIMATION_STEPS = 100_000_000
MAX_FORMATION_STEPS = 10_000_000
#: Longest communication delay accepted [steps].
MAX_DELAY = 1000

#: A robot that has heard nothing from a ring neighbour for this many instants treats it as gone
#: (crash detection by silence; 0: never). It must exceed the delay; with message loss ``l`` a
#: live neighbour is taken for gone with probability ``l^T`` per instant.
SILENCE_TIMEOUT = 50

#: Phases of a flight (``polyform fly``), in order; a flight log holds their index.
FLIGHT_PHASES = ("ground", "takeoff", "hover", "estimation", "formation", "land")
