"""Safety of a planned flight: arena, separation and speed, checked on straight segments.

Between two setpoints of a prediction every drone moves on a straight line at constant speed, so
the checks are exact: a drone leaves a rectangular arena on a segment only if an end of it is
outside, and the smallest distance between two drones on a segment has a closed form.

Examples
--------
>>> import numpy as np
>>> lim = Limits(arena=(-1, 1, -1, 1), safety_radius=0.3, max_speed=1.0)
>>> p0 = np.array([[-0.5, 0.0, 1.0], [0.5, 0.0, 1.0]])
>>> p1 = np.array([[0.5, 0.0, 1.0], [-0.5, 0.0, 1.0]])   # they swap places: they meet midway
>>> check_segment(p0, p1, (p1 - p0), lim).kind
'separation'
>>> q = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])   # 0.5 m apart, both starting to move
>>> v = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
>>> check_segment(q, q + 0.1 * v, v, lim, overshoot=0.4, lag_s=0.2, v_prev=0 * v).describe(lim)
'drone 0 would fly about 1.40 m/s (commanded 1.00 m/s, and its body overshoots; limit 1 m/s)'
>>> float(segment_min_distance(p0, p1)[0, 1])
0.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Limits", "Violation", "check_segment", "segment_min_distance"]


@dataclass(frozen=True)
class Limits:
    """What a flight must keep to: a rectangle ``(x0, x1, y0, y1)`` in m (or ``None``), the
    smallest distance between two drones (m) and the largest commanded speed (m/s)."""

    arena: tuple | None = None
    safety_radius: float = 0.0
    max_speed: float | None = None


@dataclass
class Violation:
    """The first thing a flight would break: ``kind`` is ``arena``, ``separation`` or
    ``speed``; ``drone`` (and ``other`` for a pair); ``value`` the position, distance or
    speed."""

    kind: str
    drone: int
    other: int | None
    value: object
    #: What was allowed for the body's tracking: the commanded speed (a ``speed`` breach of
    #: the flown speed expected) or the distance added to the radius (``separation``).
    allowed: float | None = None

    def describe(self, lim: Limits) -> str:
        if self.kind == "arena":
            x0, x1, y0, y1 = lim.arena
            x, y = self.value
            return (f"drone {self.drone} would leave the arena x {x0:g}..{x1:g} m, "
                    f"y {y0:g}..{y1:g} m (at {x:.2f}, {y:.2f})")
        if self.kind == "separation":
            extra = (f" plus {self.allowed:.3f} m for the drones' tracking errors"
                     if self.allowed else "")
            return (f"drones {self.drone} and {self.other} would come {self.value:.3f} m "
                    f"apart (safety radius {lim.safety_radius:g} m{extra})")
        if self.allowed is not None:
            return (f"drone {self.drone} would fly about {self.value:.2f} m/s (commanded "
                    f"{self.allowed:.2f} m/s, and its body overshoots; limit "
                    f"{lim.max_speed:g} m/s)")
        return (f"drone {self.drone} would be commanded {self.value:.2f} m/s "
                f"(limit {lim.max_speed:g} m/s)")


def segment_min_distance(p0, p1) -> np.ndarray:
    """Smallest distance ``(n, n)`` between every two drones moving in straight lines from
    ``p0`` to ``p1`` ``(n, d)`` over the same interval (the diagonal is infinite).

    Examples
    --------
    >>> d = segment_min_distance(np.array([[0.0, 0.0], [2.0, 1.0]]),
    ...                          np.array([[2.0, 0.0], [0.0, 1.0]]))
    >>> float(d[0, 1])
    1.0
    """
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    d0 = p0[:, None, :] - p0[None, :, :]
    dd = (p1[:, None, :] - p1[None, :, :]) - d0
    den = np.einsum("ijk,ijk->ij", dd, dd)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0, -np.einsum("ijk,ijk->ij", d0, dd) / den, 0.0)
    t = np.clip(t, 0.0, 1.0)
    dist = np.linalg.norm(d0 + t[..., None] * dd, axis=-1)
    np.fill_diagonal(dist, np.inf)
    return dist


def check_segment(p0, p1, v, lim: Limits, *, overshoot: float = 0.0, lag_s: float = 0.0,
                  v_prev=None, separation: bool = True) -> Violation | None:
    """The first violation on the straight segment ``p0 -> p1`` ``(n, 3)`` flown with the
    commanded velocities ``v`` ``(n, 3)``, or ``None``.

    On a body that tracks with a lag (``model.body_model.BodyResponse``), each drone whose
    command changes from ``v_prev`` by ``dv`` is expected to fly up to ``|v| + overshoot dv``
    and to fall up to ``lag_s dv`` behind its path, and two drones must keep the radius plus
    both those errors (``separation=False``: the radius only, where a safety filter keeps its
    own margin for them).

    Examples
    --------
    >>> lim = Limits(arena=(-1, 1, -1, 1), max_speed=1.0)
    >>> p = np.zeros((1, 3))
    >>> check_segment(p, p + [2.0, 0, 0], np.array([[0.5, 0, 0]]), lim).describe(lim)
    'drone 0 would leave the arena x -1..1 m, y -1..1 m (at 2.00, 0.00)'
    >>> check_segment(p, p, np.zeros((1, 3)), lim) is None
    True
    """
    p1, v = np.asarray(p1, dtype=float), np.asarray(v, dtype=float)
    dv = (np.zeros(len(v)) if v_prev is None
          else np.linalg.norm(v - np.asarray(v_prev, dtype=float), axis=-1))
    if lim.max_speed is not None:
        cmd = np.linalg.norm(v, axis=-1)
        speed = cmd + overshoot * dv
        bad = np.flatnonzero(speed > lim.max_speed * (1 + 1e-9))  # (at the limit: allowed)
        if bad.size:
            i = int(bad[np.argmax(speed[bad])])
            return Violation("speed", i, None, float(speed[i]),
                             float(cmd[i]) if overshoot * dv[i] > 0 else None)
    if lim.arena is not None:
        x0, x1, y0, y1 = lim.arena
        x, y = p1[:, 0], p1[:, 1]
        bad = np.flatnonzero((x < x0) | (x > x1) | (y < y0) | (y > y1))
        if bad.size:
            i = int(bad[0])
            return Violation("arena", i, None, (float(x[i]), float(y[i])))
    if lim.safety_radius > 0 and len(p1) > 1:
        dist = segment_min_distance(p0, p1)
        err = lag_s * dv if separation else np.zeros(len(dv))
        need = lim.safety_radius + err[:, None] + err[None, :]
        i, j = np.unravel_index(int(np.argmin(dist - need)), dist.shape)
        if dist[i, j] < need[i, j]:
            i, j = sorted((int(i), int(j)))
            return Violation("separation", i, j, float(dist[i, j]),
                             float(need[i, j] - lim.safety_radius) or None)
    return None
