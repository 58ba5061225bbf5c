"""A robot's safety filter (beyond the paper): the velocity closest to the one its law
commands that keeps it at least the safety radius from every robot it senses, inside the
arena and under the speed limit, one robot at a time, on numbers.

Each pair's barrier certificate is shared (Wang, Ames and Egerstedt, "Safety barrier
certificates for collisions-free multirobot systems", IEEE T-RO 2017, decentralized form):
for robots ``i`` and ``j`` at ``d = p_i - p_j`` with ``h = |d|^2 - R^2``, robot ``i`` keeps
``d . u_i >= -h / (4 dt)`` and robot ``j`` the same with ``-d``. Both together give
``d . (u_i - u_j) >= -h / (2 dt)``, and since the displacement's own square is never
negative, ``|d + dt (u_i - u_j)|^2 >= |d|^2 + 2 dt d . (u_i - u_j) >= R^2``: for the
integrator ``p <- p + dt u`` the set ``|d| >= R`` is forward invariant, exactly, at every
instant, whatever ``dt``. The arena's walls are the same for one robot: ``lo + r <= p + dt u
<= hi - r``, each coordinate. A margin on ``R`` covers a body's lag and an instant's latency.

The problem, ``min |u - u_ref|^2`` over the half-planes ``a_k . u >= b_k`` and the disk
``|u| <= v_max``, is two-dimensional; its solution is the closest feasible point among the
reference, its projections onto each boundary line and onto the circle, the lines' pairwise
intersections and the lines' intersections with the circle (an optimum has at most two active
constraints). ``project`` enumerates them: exact, no iteration, no solver. Where no point is
feasible (robots already closer than ``R``, or cornered), the robot heads away from what it is
too close to, the half-planes that ask to move away are relaxed to ``a_k . u >= 0`` (not
closer), which holding still satisfies, and the robot is reported blocked. Robots that hold each other up (two head on: each may only slide
sideways, and neither has a reason to) are stuck; a stuck robot veers to its right
(``stuck_count``, ``veered``), every robot the same way, and the two pass.

The guarantee needs every robot that could come within ``R`` in one instant to be sensed:
a sensing radius of at least ``sensing_radius(R, v_max, dt)``. Sensing robots that are not
ring neighbours is an assumption of this filter, not of the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: How far (in velocity) a candidate may miss a constraint and still count as meeting it:
#: the intersections of nearly parallel lines are rounded.
TOLERANCE = 1e-9

__all__ = ["Safety", "project", "pair_share", "wall_shares", "safe_velocity", "sensing_radius",
           "stuck_count", "veered", "TOLERANCE", "STUCK_SHARE", "STUCK_AFTER", "VEER"]


def _feasible(x, y, A, b, m, vmax):
    """Whether ``(x, y)`` meets every half-plane and the speed limit (to ``TOLERANCE``)."""
    if vmax > 0.0 and math.sqrt(x * x + y * y) > vmax + TOLERANCE:
        return False
    for k in range(m):
        if A[k, 0] * x + A[k, 1] * y < b[k] - TOLERANCE * (1.0 + abs(b[k])):
            return False
    return True


def project(ux, uy, A, b, m, vmax):
    """``argmin |u - (ux, uy)|^2`` subject to ``A[k] . u >= b[k]`` (``k < m``) and
    ``|u| <= vmax`` (``vmax <= 0``: no limit). Returns ``(x, y, ok)``; ``ok`` is False where
    no velocity is feasible (then ``(nan, nan)``).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[1.0, 0.0]]); b = np.array([0.5])
    >>> [float(v) for v in project(0.0, 1.0, A, b, 1, -1.0)]  # onto u_x >= 0.5
    [0.5, 1.0, 1.0]
    >>> [float(v) for v in project(0.0, 1.0, A, b, 1, 0.4)][2]  # and under 0.4 m/s: none
    0.0
    """
    best, bx, by = math.inf, math.nan, math.nan
    if _feasible(ux, uy, A, b, m, vmax):
        return ux, uy, True
    for k in range(m):  # onto each line
        ax, ay = A[k, 0], A[k, 1]
        nn = ax * ax + ay * ay
        if nn <= 0.0:
            continue
        t = (b[k] - (ax * ux + ay * uy)) / nn
        x, y = ux + t * ax, uy + t * ay
        d = (x - ux) ** 2 + (y - uy) ** 2
        if d < best and _feasible(x, y, A, b, m, vmax):
            best, bx, by = d, x, y
    if vmax > 0.0:  # onto the circle
        s = math.sqrt(ux * ux + uy * uy)
        if s > 0.0:
            x, y = ux * vmax / s, uy * vmax / s
            d = (x - ux) ** 2 + (y - uy) ** 2
            if d < best and _feasible(x, y, A, b, m, vmax):
                best, bx, by = d, x, y
    for k in range(m):
        ax, ay = A[k, 0], A[k, 1]
        nn = ax * ax + ay * ay
        if nn <= 0.0:
            continue
        for j in range(k + 1, m):  # two lines
            cx, cy = A[j, 0], A[j, 1]
            det = ax * cy - ay * cx
            if abs(det) <= 1e-14 * (nn + cx * cx + cy * cy):
                continue
            x = (b[k] * cy - ay * b[j]) / det
            y = (ax * b[j] - b[k] * cx) / det
            d = (x - ux) ** 2 + (y - uy) ** 2
            if d < best and _feasible(x, y, A, b, m, vmax):
                best, bx, by = d, x, y
        if vmax > 0.0:  # a line and the circle
            r = math.sqrt(nn)
            c = b[k] / r  # the line n . u = c, n unit
            if abs(c) <= vmax:
                nx, ny = ax / r, ay / r
                h = math.sqrt(max(vmax * vmax - c * c, 0.0))
                for sg in (-1.0, 1.0):
                    x, y = c * nx - sg * h * ny, c * ny + sg * h * nx
                    d = (x - ux) ** 2 + (y - uy) ** 2
                    if d < best and _feasible(x, y, A, b, m, vmax):
                        best, bx, by = d, x, y
    return bx, by, best < math.inf


def pair_share(dx, dy, radius, dt):
    """Robot ``i``'s share of the barrier certificate of the pair ``(i, j)``, with ``(dx, dy) =
    p_j - p_i`` (what ``i`` senses): the half-plane ``a . u_i >= b``. With ``j`` taking the
    same share of the pair, ``|p_i - p_j| >= radius`` holds at the next instant.

    Examples
    --------
    >>> pair_share(1.0, 0.0, 0.5, 0.1)  # j one metre ahead: i may close at most 1.875 m/s
    (-1.0, -0.0, -1.875)
    """
    h = dx * dx + dy * dy - radius * radius
    return -dx, -dy, -h / (4.0 * dt)


def wall_shares(px, py, x0, x1, y0, y1, margin, dt):
    """The arena's four walls as half-planes ``a . u >= b`` for a robot at ``(px, py)``: its
    next position stays within ``[x0 + margin, x1 - margin] x [y0 + margin, y1 - margin]``.
    Returns ``(ax, ay, b)`` for the left, right, bottom and top wall.

    Examples
    --------
    >>> wall_shares(0.0, 0.0, -1.0, 1.0, -1.0, 1.0, 0.5, 0.1)[0]
    (1.0, 0.0, -5.0)
    """
    return ((1.0, 0.0, (x0 + margin - px) / dt), (-1.0, 0.0, (px - (x1 - margin)) / dt),
            (0.0, 1.0, (y0 + margin - py) / dt), (0.0, -1.0, (py - (y1 - margin)) / dt))


def safe_velocity(ux, uy, rel, m, radius, dt, vmax, px, py, arena, margin, A, b):
    """The velocity closest to ``(ux, uy)`` that keeps a robot at ``(px, py)`` at least
    ``radius`` from the ``m`` robots it senses at ``rel[:m]`` (relative positions), inside
    ``arena`` (``x0, x1, y0, y1``, each wall ``margin`` away; an empty arena: none) and under
    ``vmax`` (``<= 0``: no limit). ``A``, ``b``: scratch for ``m + 4`` half-planes. Returns
    ``(x, y, acted, blocked)``: whether the filter changed the command, and whether no
    velocity met every constraint (then it heads away from the robots already inside the
    radius and the walls already passed, and the constraints that ask it to move away only
    ask it not to come closer, which holding still meets).

    Examples
    --------
    >>> import numpy as np
    >>> rel = np.array([[1.0, 0.0]]); A, b = np.empty((5, 2)), np.empty(5)
    >>> x, y, acted, blocked = safe_velocity(3.0, 0.0, rel, 1, 0.5, 0.1, -1.0, 0.0, 0.0,
    ...                                      np.empty(0), 0.0, A, b)
    >>> float(x), float(y), bool(acted), bool(blocked)
    (1.875, 0.0, True, False)
    """
    k = 0
    for j in range(m):
        A[k, 0], A[k, 1], b[k] = pair_share(rel[j, 0], rel[j, 1], radius, dt)
        k += 1
    if arena.size == 4:
        for ax, ay, bb in wall_shares(px, py, arena[0], arena[1], arena[2], arena[3], margin,
                                      dt):
            A[k, 0], A[k, 1], b[k] = ax, ay, bb
            k += 1
    x, y, ok = project(ux, uy, A, b, k, vmax)
    blocked = not ok
    if blocked:  # already too close, or cornered: head away, and come no closer
        ax, ay = 0.0, 0.0
        for j in range(k):
            if b[j] > 0.0:  # a pair already inside the radius, a wall already passed
                n = math.sqrt(A[j, 0] * A[j, 0] + A[j, 1] * A[j, 1])
                ax, ay = ax + A[j, 0] / n, ay + A[j, 1] / n
            b[j] = min(b[j], 0.0)
        n = math.sqrt(ax * ax + ay * ay)
        if n > 0.0:
            speed = vmax if vmax > 0.0 else math.sqrt(ux * ux + uy * uy)
            ux, uy = speed * ax / n, speed * ay / n
        x, y, ok = project(ux, uy, A, b, k, vmax)
    return x, y, (x != ux or y != uy), blocked


def sensing_radius(radius, vmax, dt):
    """The smallest sensing radius under which the filter's guarantee holds: two robots
    farther apart than ``radius + 2 vmax dt`` cannot come within ``radius`` in one instant.

    Examples
    --------
    >>> sensing_radius(0.3, 1.0, 0.05)
    0.4
    """
    return radius + 2.0 * vmax * dt


#: A robot whose filtered speed stays under ``STUCK_SHARE`` of its command's for
#: ``STUCK_AFTER`` instants is stuck (robots that block each other, e.g. head on).
STUCK_SHARE, STUCK_AFTER = 0.1, 5
#: A stuck robot veers by this angle to its right (every robot the same way, so that two that
#: meet head on pass each other left to left, as a right-hand traffic rule).
VEER = math.pi / 4


def stuck_count(stuck, ux, uy, x, y):
    """The instants a robot has been stuck, after an instant at which the filter turned its
    command ``(ux, uy)`` into ``(x, y)``: one more where it kept less than ``STUCK_SHARE`` of
    the command's speed; else one less while it veers (it veers about as long as it was held
    up), or none.

    Examples
    --------
    >>> stuck_count(3, 1.0, 0.0, 0.01, 0.0), stuck_count(3, 1.0, 0.0, 0.5, 0.0)
    (4, 0)
    >>> stuck_count(9, 1.0, 0.0, 0.5, 0.0)  # veering, and moving: it goes on veering
    8
    """
    want = math.sqrt(ux * ux + uy * uy)
    got = math.sqrt(x * x + y * y)
    if want > 0.0 and got < STUCK_SHARE * want:
        return stuck + 1
    if stuck >= STUCK_AFTER:  # veering: it goes on a while, as long as it was held up
        return stuck - 1
    return 0


def veered(ux, uy, stuck):
    """The command a robot hands the filter: its own, or, once it has been stuck for
    ``STUCK_AFTER`` instants, the same turned by ``VEER`` to its right.

    Examples
    --------
    >>> [round(v, 6) for v in veered(1.0, 0.0, STUCK_AFTER)]
    [0.707107, -0.707107]
    """
    if stuck < STUCK_AFTER:
        return ux, uy
    c, s = math.cos(VEER), math.sin(VEER)
    return c * ux + s * uy, -s * ux + c * uy


@dataclass(frozen=True)
class Safety:
    """What every robot's safety filter keeps: ``radius`` from each robot it senses within
    ``sensing`` (which must reach ``sensing_radius(radius, v_max, dt)`` for the guarantee),
    plus ``margin`` (a body's lag, an instant's latency), and inside ``arena``
    (``x0, x1, y0, y1``; ``None``: no walls), each wall ``radius`` away.

    Examples
    --------
    >>> Safety(0.3, 0.5).keep
    0.3
    >>> Safety(0.3, 0.2)
    Traceback (most recent call last):
    ...
    ValueError: the sensing radius (0.2) must be at least the safety radius (0.3)
    """

    radius: float
    sensing: float
    margin: float = 0.0
    arena: tuple | None = None

    def __post_init__(self) -> None:
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"the safety radius must be positive, got {self.radius}")
        if not self.margin >= 0:
            raise ValueError(f"the safety margin must be >= 0, got {self.margin}")
        if not self.sensing >= self.radius + self.margin:
            raise ValueError(f"the sensing radius ({self.sensing}) must be at least the "
                             f"safety radius ({self.radius + self.margin})")
        if self.arena is not None:
            x0, x1, y0, y1 = (float(v) for v in self.arena)
            if not (x1 - x0 > 2 * self.keep and y1 - y0 > 2 * self.keep):
                raise ValueError(f"the arena {self.arena} leaves no room inside its walls "
                                 f"at {self.keep} from them")

    @property
    def keep(self) -> float:
        """The distance kept: the radius and the margin."""
        return self.radius + self.margin
