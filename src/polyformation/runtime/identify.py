"""Identify a body's closed loop from a step and a ramp of its velocity command
(``model.body_model.BodyResponse``): what the flight's checks, its safety filter and the lag-aware
analysis of the formation laws allow for.

One drone takes off and hovers; then its command steps from rest to ``step`` m/s for
``hold`` seconds and back to rest, steps to ``big`` m/s and back (the largest acceleration),
and ramps at 1 m/s^2 up to ``big`` m/s and back to rest. From where the drone flew against
its setpoints:

- ``lag_s``: the largest tracking error (setpoint minus flown, along the step) over the step's
  size, the lag a first-order model with the same peak error has;
- ``overshoot``: how far the flown speed passes the command, over the step's size;
- ``max_accel``: the largest acceleration flown in the ``big`` step;
- ``ramp_error``: the largest tracking error while the command ramps;
- ``tracking``: the second-order loop with a delay fitted to the small step
  (``model.body_model.fit_tracking``), what the laws' analysis on the body uses; none for a
  body that flies its setpoints (no lag).

Flown speed and acceleration are differences over ``window`` seconds (a setpoint's difference
would turn a real drone's estimation noise into speed).

Examples
--------
>>> from polyformation.runtime.body import KinematicBody
>>> r = identify(KinematicBody(1, 50.0))
>>> r.lag_s, r.overshoot, r.ramp_error
(0.0, 0.0, 0.0)
"""

from __future__ import annotations

import numpy as np

from ..model.body_model import BodyResponse, fit_tracking
from .body import Body

__all__ = ["identify"]


def _fly(body: Body, speeds, dt: float) -> tuple[int, int]:
    start = len(body.log.t)
    for v in speeds:
        body.follow(np.array([[v, 0.0, 0.0]]), dt, "formation")
    return start, len(body.log.t)


def identify(body: Body, *, step: float = 0.5, big: float = 1.0, hold: float = 3.0,
             window: float = 0.04, height: float = 1.0) -> BodyResponse:
    """The closed loop of ``body`` (one drone), from a step of ``step`` m/s, one of ``big``
    m/s and a ramp at 1 m/s^2 (module doc).

    Examples
    --------
    >>> from polyformation.runtime.body import KinematicBody
    >>> round(identify(KinematicBody(1, 50.0), hold=1.0).max_accel, 6)  # a step in 40 ms
    12.5
    """
    dt = 1.0 / body.hz
    body.start(np.zeros((1, 2)))
    body.follow(np.array([[0.0, 0.0, height / 2.0]]), 2.0, "takeoff")
    body.follow(np.zeros((1, 3)), 1.0, "hover")
    rest = [0.0] * int(round(hold / dt))
    small = _fly(body, [step] * int(round(hold / dt)) + rest, dt)
    large = _fly(body, [big] * int(round(hold / dt)) + rest, dt)
    ramp_n = int(round(big / dt))
    ramp = _fly(body, [big * (j + 1) / ramp_n for j in range(ramp_n)], dt)
    _fly(body, rest, dt)
    log = body.log.arrays()
    t, ref, flown = log["t"], log["ref"][:, 0, 0], log["flown"][:, 0, 0]
    k = max(1, int(round(window * body.hz)))

    def speed(a: int, b: int) -> np.ndarray:
        return (flown[a + k:b] - flown[a:b - k]) / (t[a + k:b] - t[a:b - k])

    err_small = np.abs(ref[slice(*small)] - flown[slice(*small)]).max()
    w_small = speed(*small)
    w_large = speed(*large)
    over = (w_small.max() - step) / step
    accel = np.abs(np.diff(w_large[::k])) / (k * dt) if w_large.size > k else np.zeros(1)
    a, b = small[0] - 1, small[1]  # from the last setpoint at rest
    track = fit_tracking(t[a:b] - t[a], ref[a:b], flown[a:b])[0] if err_small > 1e-9 else None
    return BodyResponse(
        tracking=track,
        lag_s=float(err_small / step),
        overshoot=float(over) if over > 1e-9 else 0.0,
        max_accel=float(accel.max()),
        step=float(big),
        ramp_error=float(np.abs(ref[slice(*ramp)] - flown[slice(*ramp)]).max()),
    )
