"""A robot's safety filter at each instant (beyond the paper): before it flies the velocity
its law commanded, it checks it against the robots it senses within its sensing radius and
the arena's walls, and flies the closest velocity that keeps the safety radius from each of
them, inside the arena and under the speed limit (``model.barrier``: its share of each pair's
barrier certificate, an exact two-dimensional QP). A robot held up for a few instants veers to
its right (``model.barrier.veered``). The velocity it flies is the one it reports, so its
neighbours' laws hear what it does.

The filter acts on the instant's own velocity, with the positions sensed at that instant, so
the radius holds exactly at the next one: ``|p_i + dt u_i - p_j - dt u_j| >= R`` whenever both
robots took their share. It leaves alone the robots of a chain being counted (the counts rest
on the estimation law's exact motion, which is small) and the robots held still.

Sensing robots that are not ring neighbours is an assumption of this filter; the paper's
robots sense their two ring neighbours only.

Examples
--------
>>> import numpy as np
>>> from polyformation.model.barrier import Safety
>>> from polyformation.robot.memory import Params, State
>>> p = Params.make(delta_e=0.1, dt=0.1, safety=Safety(0.5, 1.0))
>>> st = State.blank((1,))
>>> st.V[:] = [[3.0, 0.0]]  # towards a robot 1 m ahead, at 3 m/s
>>> guard(st, np.zeros((1, 2)), np.array([[[1.0, 0.0]]]), np.array([1]), p)
>>> st.V.tolist(), st.acted.tolist()
([[1.875, 0.0]], [1])
"""

from __future__ import annotations

import numpy as np

from ..model.barrier import safe_velocity, stuck_count, veered

try:  # pragma: no cover - numba is an extra
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["guard", "guard_one"]


def guard_one(ux, uy, rel, m, stuck, radius, dt, vmax, px, py, arena, A, b):
    """One robot's filter at one instant, on numbers: the velocity ``(ux, uy)`` it is about
    to fly at ``(px, py)``, with the ``m`` robots it senses at ``rel[:m]`` and the instants it
    has been held up (``stuck``): veered if it is stuck (``veered``), then the closest safe
    velocity (``safe_velocity``). ``A``, ``b``: scratch for ``m + 4`` half-planes. Returns
    ``(x, y, stuck, acted, blocked)``; the rows (``guard_rows``) and the mission kernel call it.

    Examples
    --------
    >>> A, b = np.empty((5, 2)), np.empty(5)
    >>> x, y, stuck, acted, blocked = guard_one(3.0, 0.0, np.array([[1.0, 0.0]]), 1, 0, 0.5,
    ...                                         0.1, -1.0, 0.0, 0.0, np.empty(0), A, b)
    >>> float(x), stuck, bool(acted), blocked
    (1.875, 0, True, False)
    """
    rx, ry = veered(ux, uy, stuck)
    x, y, _, bl = safe_velocity(rx, ry, rel, m, radius, dt, vmax, px, py, arena, radius, A, b)
    return x, y, stuck_count(stuck, ux, uy, x, y), (x != ux or y != uy), bl


def guard_rows(V, Q, rel, count, active, stuck, acted, blocked, radius, dt, vmax, arena):
    """``guard`` for robots in rows: velocities ``V`` (changed in place) at positions ``Q``,
    each sensing ``count[r]`` robots at ``rel[r, :count[r]]``; the filter keeps ``radius``
    (the walls of ``arena`` as far), under ``vmax``."""
    K = rel.shape[1]
    A, b = np.empty((K + 4, 2)), np.empty(K + 4)
    for r in range(V.shape[0]):
        if not active[r]:
            continue
        x, y, stuck[r], act, bl = guard_one(V[r, 0], V[r, 1], rel[r], count[r], stuck[r],
                                            radius, dt, vmax, Q[r, 0], Q[r, 1], arena, A, b)
        if act:
            acted[r] += 1
        if bl:
            blocked[r] += 1
        V[r, 0], V[r, 1] = x, y


_COMPILED: list = []


def _rows():
    """``guard_rows``, compiled where numba is installed."""
    if numba is None:  # pragma: no cover
        return guard_rows
    if not _COMPILED:
        from .jit import compile_step

        _COMPILED.append(compile_step(guard_rows))
    return _COMPILED[0]


def guard(st, q, rel, count, p, hold=None) -> None:
    """Every robot filters the velocity it is about to fly (``st.V``, changed in place) with
    what it senses: ``rel`` ``(..., K, 2)`` the relative positions of the robots within its
    sensing radius, ``count`` ``(...)`` how many (``p.safety``: the filter's radius, margin
    and arena; ``p.max_speed``: the limit). ``hold``: robots that do not move. Counts, per
    robot, the instants it acted (``st.acted``) and those it found every constraint out of
    reach (``st.blocked``).

    Examples
    --------
    >>> from polyformation.model.barrier import Safety
    >>> from polyformation.robot.memory import Params, State
    >>> st = State.blank((2,))
    >>> st.V[:] = [[1.0, 0.0], [-1.0, 0.0]]  # two robots 0.6 m apart, head on at 1 m/s
    >>> rel = np.array([[[0.6, 0.0]], [[-0.6, 0.0]]])
    >>> p = Params.make(delta_e=0.1, dt=0.1, safety=Safety(0.5, 0.8))
    >>> guard(st, np.array([[0.0, 0.0], [0.6, 0.0]]), rel, np.array([1, 1]), p)
    >>> np.round(st.V, 4).tolist()  # each takes its share: 0.508 m apart at the next instant
    [[0.4583, 0.0], [-0.4583, 0.0]]
    """
    s = p.safety
    if s is None:
        return
    shape = st.V.shape[:-1]
    active = (st.vu % 2 == 0) & (st.vd % 2 == 0)
    if hold is not None:
        active = active & ~np.asarray(hold, dtype=bool)
    V = np.ascontiguousarray(st.V, dtype=float).reshape(-1, 2).copy()
    stuck = np.ascontiguousarray(st.stuck).reshape(-1).copy()
    acted = np.ascontiguousarray(st.acted).reshape(-1).copy()
    blocked = np.ascontiguousarray(st.blocked).reshape(-1).copy()
    arena = np.asarray(s.arena if s.arena is not None else (), dtype=float)
    K = rel.shape[-2]
    _rows()(V, np.ascontiguousarray(q, dtype=float).reshape(-1, 2),
            np.ascontiguousarray(rel, dtype=float).reshape(-1, K, 2),
            np.ascontiguousarray(count, dtype=np.int64).reshape(-1),
            np.ascontiguousarray(np.broadcast_to(active, shape)).reshape(-1), stuck, acted,
            blocked, float(s.keep), float(p.dt),
            -1.0 if p.max_speed is None else float(p.max_speed), arena)
    st.V = V.reshape(shape + (2,))
    st.stuck, st.acted = stuck.reshape(shape), acted.reshape(shape)
    st.blocked = blocked.reshape(shape)
