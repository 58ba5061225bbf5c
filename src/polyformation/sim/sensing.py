"""What each robot of a simulated world senses for its safety filter (``robot.safety``):
the relative positions of the robots within its sensing radius (every robot present counts,
a crashed one too: it is still there), and the closest pair of each run.

Examples
--------
>>> import numpy as np
>>> Q = np.array([[[0.0, 0.0], [0.4, 0.0], [3.0, 0.0]]])
>>> rel, count, closest = nearby(Q, np.ones(3, dtype=bool), 1.0)
>>> count.tolist(), rel[0, 0, 0].tolist(), closest.round(6).tolist()
([[1, 1, 0]], [0.4, 0.0], [0.4])
"""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - numba is an extra
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["nearby"]


def _count_rows(Q, present, r2, count, closest):
    B, n = Q.shape[0], Q.shape[1]
    for b in range(B):
        best = np.inf
        for i in range(n):
            c = 0
            if present[i]:
                for j in range(n):
                    if j != i and present[j]:
                        dx, dy = Q[b, j, 0] - Q[b, i, 0], Q[b, j, 1] - Q[b, i, 1]
                        d2 = dx * dx + dy * dy
                        if d2 < best:
                            best = d2
                        if d2 <= r2:
                            c += 1
            count[b, i] = c
        closest[b] = np.sqrt(best)


def _fill_rows(Q, present, r2, rel):
    B, n = Q.shape[0], Q.shape[1]
    for b in range(B):
        for i in range(n):
            if not present[i]:
                continue
            c = 0
            for j in range(n):
                if j != i and present[j]:
                    dx, dy = Q[b, j, 0] - Q[b, i, 0], Q[b, j, 1] - Q[b, i, 1]
                    if dx * dx + dy * dy <= r2:
                        rel[b, i, c, 0], rel[b, i, c, 1] = dx, dy
                        c += 1


_COMPILED: list = []


def _kernels():
    if numba is None:  # pragma: no cover
        return None
    if not _COMPILED:
        jit = numba.njit(cache=True)
        _COMPILED.extend([jit(_count_rows), jit(_fill_rows)])
    return _COMPILED


def nearby(Q, present, radius: float):
    """For runs ``Q`` ``(B, n, 2)`` of robots ``present`` ``(n,)``: each robot's relative
    positions of the others within ``radius`` (``rel`` ``(B, n, K, 2)``, the first
    ``count[b, i]`` of them, in robot order), and each run's closest pair (``inf`` for fewer
    than two robots).

    Examples
    --------
    >>> rel, count, closest = nearby(np.zeros((1, 1, 2)), np.ones(1, dtype=bool), 1.0)
    >>> rel.shape, closest.tolist()
    ((1, 1, 1, 2), [inf])
    """
    Q = np.ascontiguousarray(Q, dtype=float)
    present = np.ascontiguousarray(present, dtype=np.bool_)
    B, n = Q.shape[:2]
    r2 = float(radius) ** 2
    count, closest = np.zeros((B, n), dtype=np.int64), np.empty(B)
    kernels = _kernels()
    if kernels is not None:
        kernels[0](Q, present, r2, count, closest)
        rel = np.zeros((B, n, max(int(count.max(initial=0)), 1), 2))
        kernels[1](Q, present, r2, rel)
        return rel, count, closest
    d = Q[:, None, :, :] - Q[:, :, None, :]  # pragma: no cover - without numba
    d2 = (d ** 2).sum(axis=-1)
    pair = present[:, None] & present[None, :] & ~np.eye(n, dtype=bool)
    closest = np.sqrt(np.where(pair, d2, np.inf).min(axis=(1, 2)))
    near = pair & (d2 <= r2)
    count = near.sum(axis=-1)
    rel = np.zeros((B, n, max(int(count.max(initial=0)), 1), 2))
    slot = np.cumsum(near, axis=-1) - 1
    b, i, j = np.nonzero(near)
    rel[b, i, slot[b, i, j]] = d[b, i, j]
    return rel, count, closest
