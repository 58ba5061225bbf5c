"""Safety in flight (beyond the paper): every drone's safety filter, on by default, and the
monitor that lands every drone when what is flown breaks a limit.

- **The filter.** In the formation phase each drone filters the velocity it is about to fly
  (``robot.safety.guard``) with the relative positions of the drones it senses within the
  sensing radius: it keeps ``safety_radius + filter_margin`` from each of them (the margin
  covers the body's tracking lag: a drone goes on towards its setpoint after its command
  stops) and ``filter_margin`` inside the flight's arena, and holds its command under the
  speed limit less the body's overshoot. A ``[safety]`` table, where the scenario has one,
  sets the filter instead (without an arena of its own it keeps its margin inside the
  flight's). ``[flight] safety_filter = false`` (``polyform fly --no-filter``) flies the law
  as it is. Sensing drones that are not ring neighbours is an assumption the paper does not
  make.
- **The monitor.** At every setpoint, from where the drones are (the simulator's truth, or a
  real drone's own estimate): two drones closer than the safety radius, a drone faster than
  the speed limit (its displacement over the last 0.1 s), or a drone outside the arena by
  more than the safety radius end the flight; every drone lands and the error names the
  drone and the limit. ``--force`` (which flies a refused prediction) watches the arena only.

Examples
--------
>>> from polyformation.io.scenario import load_scenario
>>> f, speed = flight_filter(load_scenario("crazyflie-7"))
>>> f.radius, f.margin, round(f.sensing, 3), speed
(0.25, 0.0, 0.65, 1.0)
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..io.safety_config import SafetyConfig
from ..model.barrier import Safety
from ..sim.sensing import nearby
from .body import BodyError

__all__ = ["flight_filter", "sensed", "Monitor", "SPEED_WINDOW_S"]

#: The monitor's flown speed is a drone's displacement over this long, divided by it (one
#: setpoint's difference would turn a real drone's estimation noise into speed).
SPEED_WINDOW_S = 0.1


def flight_filter(sc, lag_margin: float = 0.0, overshoot: float = 0.0):
    """The safety filter a flight of ``sc`` flies with, and the speed it holds the drones'
    commands under: its ``[safety]`` table where it has one, else the flight's radius, its
    ``filter_margin`` (default ``lag_margin``, the body's tracking lag) and its arena
    (``(None, None)`` with ``safety_filter = false``). The speed is the flight's limit over
    ``1 + overshoot`` (how far the body's flown speed passes its command's); the clock is the
    formation's.

    Examples
    --------
    >>> from polyformation.io.scenario import load_scenario
    >>> sc = load_scenario("crazyflie-7")
    >>> flight_filter(sc.replace(flight={"safety_filter": False}))
    (None, None)
    >>> f, v = flight_filter(sc, lag_margin=0.3, overshoot=0.1)
    >>> f.margin, round(v, 3)
    (0.3, 0.909)
    """
    fl = sc.flight
    if sc.safety.active:
        cfg = sc.safety
    elif fl.safety_filter:
        margin = lag_margin if fl.filter_margin is None else fl.filter_margin
        cfg = SafetyConfig(radius=fl.safety_radius, margin=margin,
                           sensing_radius=fl.sensing_radius)
    else:
        return None, None
    if cfg.arena is None and fl.arena is not None:
        # the flight's arena is where a drone may be: its walls are kept at the margin only
        # (the filter keeps radius + margin from the walls it is given)
        x0, x1, y0, y1 = fl.arena
        r = cfg.radius
        cfg = cfg.model_copy(update={"arena": (x0 - r, x1 + r, y0 - r, y1 + r)})
    speed = fl.max_speed / (1.0 + overshoot)
    try:
        return cfg.model(speed, sc.formation.dt), speed
    except InputError as err:
        if sc.safety.active:
            raise
        raise InputError(str(err).replace("safety.sensing_radius",
                                          "flight.sensing_radius (--sensing-radius)")
                         .replace("[safety]", "[flight]")) from None


def sensed(q, safety: Safety):
    """What each drone senses for its filter at positions ``q`` ``(n, 2)``: the relative
    positions ``(n, K, 2)`` of the drones within the sensing radius and how many ``(n,)``.

    Examples
    --------
    >>> rel, count = sensed(np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]]), Safety(0.25, 1.0))
    >>> count.tolist(), rel[1, 0].tolist()
    ([1, 1, 0], [-0.5, 0.0])
    """
    q = np.asarray(q, dtype=float)
    rel, count, _ = nearby(q[None], np.ones(q.shape[0], dtype=bool), safety.sensing)
    return rel[0], count[0]


class Monitor:
    """Watches every setpoint of a flight (``Body.on_setpoint``) and raises ``BodyError`` at
    the first breach: separation under ``radius``, a drone outside ``arena`` by more than
    ``radius``, a flown speed over ``max_speed`` (``None``: not watched; ``pairs=False``: the
    separation is not watched either). ``closest`` and ``fastest`` hold the worst seen.

    Examples
    --------
    >>> m = Monitor(radius=0.25, max_speed=1.0, arena=None)
    >>> m(0.0, "takeoff", np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    >>> m(0.02, "takeoff", np.array([[0.0, 0.0, 0.1], [1.0, 0.0, 0.0]]))
    Traceback (most recent call last):
    ...
    polyformation.runtime.body.BodyError: drone 0 flew at 5.00 m/s (limit 1 m/s) in the takeoff (t = 0.02 s); every drone landed
    """

    def __init__(self, radius: float, max_speed: float | None, arena,
                 pairs: bool = True) -> None:
        self.radius, self.max_speed, self.arena = float(radius), max_speed, arena
        self.pairs = pairs
        self.closest, self.fastest = np.inf, 0.0
        self._past: list = []

    def __call__(self, t: float, phase: str, flown) -> None:
        p = np.asarray(flown, dtype=float)
        when = f"in the {phase} (t = {t:.2f} s); every drone landed"
        self._separation(p, when)
        self._walls(p, when)
        self._speed(t, p, when)

    def _separation(self, p, when: str) -> None:
        if p.shape[0] < 2 or not self.pairs:
            return
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
        d[np.diag_indices_from(d)] = np.inf
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        self.closest = min(self.closest, float(d[i, j]))
        if d[i, j] < self.radius:
            raise BodyError(f"drones {min(i, j)} and {max(i, j)} flew {d[i, j]:.3f} m apart "
                            f"(safety radius {self.radius:g} m) {when}")

    def _walls(self, p, when: str) -> None:
        if self.arena is None:
            return
        x0, x1, y0, y1 = self.arena
        m = self.radius
        bad = np.flatnonzero((p[:, 0] < x0 - m) | (p[:, 0] > x1 + m) | (p[:, 1] < y0 - m)
                             | (p[:, 1] > y1 + m))
        if bad.size:
            i = int(bad[0])
            raise BodyError(f"drone {i} flew out of the arena (at {p[i, 0]:.2f}, "
                            f"{p[i, 1]:.2f}) {when}")

    def _speed(self, t: float, p, when: str) -> None:
        past = self._past
        past.append((t, p))
        while len(past) > 2 and t - past[1][0] >= SPEED_WINDOW_S - 1e-9:
            past.pop(0)
        t0, p0 = past[0]
        if self.max_speed is None or t <= t0:
            return
        v = np.linalg.norm(p - p0, axis=-1) / (t - t0)
        i = int(np.argmax(v))
        self.fastest = max(self.fastest, float(v[i]))
        if v[i] > self.max_speed * (1.0 + 1e-9):  # (a command at the limit is in it)
            raise BodyError(f"drone {i} flew at {v[i]:.2f} m/s (limit {self.max_speed:g} m/s) "
                            f"{when}")
