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

    def describe(self, lim: Limits) -> str:
        if self.kind == "arena":
            x0, x1, y0, y1 = lim.arena
            x, y = self.value
            return (f"drone {self.drone} would leave the arena x {x0:g}..{x1:g} m, "
                    f"y {y0:g}..{y1:g} m (at {x:.2f}, {y:.2f})")
        if self.kind == "separation":
            return (f"drones {self.drone} and {self.other} would come {self.value:.3f} m "
                    f"apart (safety radius {lim.safety_radius:g} m)")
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


def check_segment(p0, p1, v, lim: Limits) -> Violation | None:
    """The first violation on the straight segment ``p0 -> p1`` ``(n, 3)`` flown with the
    commanded velocities ``v`` ``(n, 3)``, or ``None``.

    Examples
    --------
    >>> lim = Limits(arena=(-1, 1, -1, 1), max_speed=1.0)
    >>> p = np.zeros((1, 3))
    >>> check_segment(p, p + [2.0, 0, 0], np.array([[0.5, 0, 0]]), lim).describe(lim)
    'drone 0 would leave the arena x -1..1 m, y -1..1 m (at 2.00, 0.00)'
    >>> check_segment(p, p, np.zeros((1, 3)), lim) is None
    True
    """
    p1 = np.asarray(p1, dtype=float)
    if lim.max_speed is not None:
        speed = np.linalg.norm(np.asarray(v, dtype=float), axis=-1)
        bad = np.flatnonzero(speed > lim.max_speed * (1 + 1e-9))  # (at the limit: allowed)
        if bad.size:
            i = int(bad[np.argmax(speed[bad])])
            return Violation("speed", i, None, float(speed[i]))
    if lim.arena is not None:
        x0, x1, y0, y1 = lim.arena
        x, y = p1[:, 0], p1[:, 1]
        bad = np.flatnonzero((x < x0) | (x > x1) | (y < y0) | (y > y1))
        if bad.size:
            i = int(bad[0])
            return Violation("arena", i, None, (float(x[i]), float(y[i])))
    if lim.safety_radius > 0 and len(p1) > 1:
        dist = segment_min_distance(p0, p1)
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if dist[i, j] < lim.safety_radius:
            i, j = sorted((int(i), int(j)))
            return Violation("separation", i, j, float(dist[i, j]))
    return None
