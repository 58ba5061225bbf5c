"""Bodies: where each robot's velocity command goes, and where the position it senses comes from.

The robot program decides one velocity per robot and instant (``agent.RobotRing.instant``). A body
flies it: over the instant's interval it streams setpoints at its own rate, each a position on
the reference path (integrated from the commanded velocities, ``laws.move``) with the velocity
fed forward, the way Crazyflies take full-state setpoints from Crazyswarm or cflib. At the end of
the interval the robots sense where the bodies are.

- ``KinematicBody`` is the paper's single integrator: a body is exactly at its setpoint. It is
  the default and the prediction every flight is checked against before takeoff.
- ``runtime.crazyflow_body.CrazyflowBody`` is simulated quadrotor physics (the ``crazyflow``
  package) with an onboard-style state controller.
- ``runtime.cflib_body.CflibBody`` is real Crazyflies through Bitcraze's cflib, or, dry-run, the
  same packets recorded without a radio.

Every body records each setpoint it sent and where its drones were then (``FlightLog``).

Examples
--------
>>> import numpy as np
>>> b = KinematicBody(2, setpoint_hz=10)
>>> b.start(np.array([[0.0, 0.0], [1.0, 0.0]]))
>>> b.follow(np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5]]), 2.0, "takeoff")
>>> b.position()[:, 2].tolist(), len(b.log.t)
([1.0, 1.0], 21)
"""

from __future__ import annotations

import numpy as np

from .. import defaults
from ..model import laws

__all__ = ["PHASES", "FlightLog", "Body", "KinematicBody", "BodyError"]

#: Phases of a flight, in order; ``FlightLog.phase`` holds their index.
PHASES = defaults.FLIGHT_PHASES


class BodyError(RuntimeError):
    """A body cannot go on (lost link, low battery, no position estimate); one line."""


class FlightLog:
    """Every setpoint a body sent: time ``t`` (s), phase index, the reference position and
    velocity ``(n, 3)``, and where the drones were (``flown``, ``(n, 3)``: the simulator's true
    state, or a real drone's own estimate)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.phase: list[int] = []
        self.ref: list[np.ndarray] = []
        self.vel: list[np.ndarray] = []
        self.flown: list[np.ndarray] = []

    def add(self, t: float, phase: str, ref, vel, flown) -> None:
        self.t.append(float(t))
        self.phase.append(PHASES.index(phase))
        self.ref.append(np.array(ref, dtype=float))
        self.vel.append(np.array(vel, dtype=float))
        self.flown.append(np.array(flown, dtype=float))

    def arrays(self) -> dict:
        """The log as arrays: ``t (T,)``, ``phase (T,)``, ``ref``, ``vel``, ``flown`` ``(T, n, 3)``."""
        return {"t": np.array(self.t), "phase": np.array(self.phase, dtype=np.int8),
                "ref": np.array(self.ref), "vel": np.array(self.vel),
                "flown": np.array(self.flown)}


class Body:
    """The common part of every body: the reference path, the setpoint clock and the log.

    A subclass sends one setpoint in ``_setpoint`` and returns where its drones are then, and
    says what the robots sense in ``position``.
    """

    name = "body"

    def __init__(self, n: int, setpoint_hz: float = 50.0) -> None:
        if setpoint_hz <= 0:
            raise ValueError("setpoint_hz must be > 0")
        self.n = int(n)
        self.hz = float(setpoint_hz)
        self.t = 0.0
        self.ref = np.zeros((self.n, 3))
        self.flown = np.zeros((self.n, 3))
        self.log = FlightLog()
        #: Called as ``on_setpoint(t, phase, flown)`` after every setpoint (the flight's
        #: monitor); what it raises ends the flight.
        self.on_setpoint = None

    def start(self, q0) -> None:
        """The drones stand on the ground at ``q0`` ``(n, 2)``; the clock starts."""
        q0 = np.asarray(q0, dtype=float)
        self.ref = np.column_stack([q0, np.zeros(self.n)])
        self.flown = self._place(self.ref.copy())
        self.t = 0.0
        self.log.add(0.0, "ground", self.ref, np.zeros((self.n, 3)), self.flown)

    def follow(self, v, duration: float, phase: str) -> None:
        """Fly the velocities ``v`` ``(n, 3)`` for ``duration`` seconds: setpoints on the
        reference path at the setpoint rate, the last one exactly at ``laws.move(ref, v,
        duration)``."""
        v = np.asarray(v, dtype=float)
        p0, t0 = self.ref, self.t
        ticks = max(1, int(round(duration * self.hz)))
        for j in range(1, ticks + 1):
            if j == ticks:
                tau, pos = duration, laws.move(p0, v, duration)
            else:
                tau = duration * j / ticks
                pos = p0 + v * tau
            self.flown = self._setpoint(t0 + tau, pos, v, phase)
            self.log.add(t0 + tau, phase, pos, v, self.flown)
            self.ref, self.t = pos, t0 + tau  # (an error from here on lands from here)
            if self.on_setpoint is not None:
                self.on_setpoint(self.t, phase, self.flown)

    def position(self) -> np.ndarray:
        """Where the drones are ``(n, 3)``, as the robots sense it."""
        return self.flown.copy()

    def truth(self) -> np.ndarray:
        """Where the drones really are ``(n, 3)`` (a real drone: its own estimate)."""
        return self.flown.copy()

    def stop(self) -> None:
        """Motors off, setpoints stopped (after landing, or at once on an error)."""

    def close(self) -> None:
        """Release what the body holds (links, simulator)."""

    # what a subclass provides

    def _place(self, ground: np.ndarray) -> np.ndarray:
        return ground

    def _setpoint(self, t: float, pos: np.ndarray, vel: np.ndarray, phase: str) -> np.ndarray:
        raise NotImplementedError


class KinematicBody(Body):
    """The paper's single integrator (1): every drone is exactly at its setpoint."""

    name = "kinematic"

    def _setpoint(self, t, pos, vel, phase):
        return pos
