"""Ring topology: robots, vertex robots, chains, and the desired polygon.

Conventions (``NOTES``): robots ``0..n-1`` on a ring, robot ``i`` senses ``i-1`` (predecessor) and
``i+1`` (successor) mod ``n``. Vertex robots ``S = [s_0, ..., s_{m-1}]`` in ring order, ``s_0`` the
anchor. Chain ``i`` runs from ``s_i`` up to, not including, ``s_{i+1}``; its size is
``n^s_i = s_{i+1} - s_i (mod n)``, and ``s_{i+1}`` estimates it. ``r_i = q_{s_i} - q_{s_{i+1}}``.

Examples
--------
>>> ring = Ring(7, (0, 2, 5))
>>> ring.chain_sizes.tolist()
[2, 3, 2]
>>> ring.chain_robots(2)
[5, 6]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import defaults
from ..errors import InputError

__all__ = ["Ring", "r_star_from_polygon", "polygon_corners", "check_r_star", "vertex_offsets",
           "vertex_steps", "l_star", "vertex_errors"]


@dataclass(frozen=True)
class Ring:
    """``n`` robots on a ring with vertex robots ``vertices`` (ring order, anchor first).

    Parameters
    ----------
    n : int
        Number of robots.
    vertices : sequence of int
        Vertex robot indices in ring order starting at the anchor ``s_0``.
    min_vertices : int
        Smallest admissible number of vertex robots (3 for a polygon).

    Examples
    --------
    >>> Ring(120, (1, 21, 41, 61, 81, 101)).chain_sizes.tolist()
    [20, 20, 20, 20, 20, 20]
    """

    n: int
    vertices: tuple[int, ...]
    min_vertices: int = field(default=3, compare=False)

    def __post_init__(self) -> None:
        n = self.n
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError(f"robots must be an integer >= 2, got {n!r}")
        if n > defaults.MAX_ROBOTS:
            raise InputError(f"robots must be <= {defaults.MAX_ROBOTS:,}, got {n:,}")
        verts = tuple(self.vertices)
        for s in verts:
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)):
                raise InputError(f"vertex indices must be integers, got {s!r}")
        if len(verts) < self.min_vertices:
            raise InputError(
                f"need at least {self.min_vertices} vertex robots, got {len(verts)}"
            )
        bad = [s for s in verts if not 0 <= s < n]
        if bad:
            raise InputError(f"vertex index {bad[0]} out of range 0..{n - 1}")
        if len(set(verts)) != len(verts):
            dup = next(s for s in verts if verts.count(s) > 1)
            raise InputError(f"vertex index {dup} is duplicated")
        offsets = [(s - verts[0]) % n for s in verts]
        if any(b <= a for a, b in zip(offsets, offsets[1:])):
            raise InputError(
                f"vertices {list(verts)} are not in ring order (each must follow the previous "
                "one going round the ring from the anchor)"
            )
        object.__setattr__(self, "n", int(n))
        object.__setattr__(self, "vertices", tuple(int(s) for s in verts))

    @classmethod
    def from_chain_sizes(cls, sizes, min_vertices: int = 1) -> "Ring":
        """The ring whose chains have these sizes, in order, with the anchor at robot 0.

        Examples
        --------
        >>> Ring.from_chain_sizes([2, 3, 2]).vertices
        (0, 2, 5)
        """
        sizes = [int(x) for x in sizes]
        if not sizes or min(sizes) < 1:
            raise InputError(f"chain sizes must be integers >= 1, got {sizes}")
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        return cls(int(sum(sizes)), tuple(starts.tolist()), min_vertices=min_vertices)

    @classmethod
    def single_chain(cls, n: int) -> "Ring":
        """Section III's chain as a ring: robots ``0..n-1`` (robot 0 still), the estimating
        virtual robot ``n`` as vertex robot ``n``; chain 0 is the paper's chain of ``n``.

        Examples
        --------
        >>> Ring.single_chain(20).chain_sizes.tolist()
        [20, 1]
        """
        return cls(int(n) + 1, (0, int(n)), min_vertices=2)

    @staticmethod
    def single_chain_positions(moving) -> np.ndarray:
        """Positions for ``single_chain``: the ``n - 1`` moving robots (``(..., n-1, 2)``)
        between robot 0 and the virtual robot ``n``, both at the origin.

        Examples
        --------
        >>> Ring.single_chain_positions(np.ones((2, 2))).tolist()
        [[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [0.0, 0.0]]
        """
        moving = np.asarray(moving, dtype=float)
        out = np.zeros(moving.shape[:-2] + (moving.shape[-2] + 2, 2))
        out[..., 1:-1, :] = moving
        return out

    @property
    def m(self) -> int:
        """Number of vertex robots (and of chains)."""
        return len(self.vertices)

    @property
    def anchor(self) -> int:
        """The anchor ``s_0``: it never moves."""
        return self.vertices[0]

    @property
    def chain_sizes(self) -> np.ndarray:
        """``n^s_i = s_{i+1} - s_i (mod n)`` (a single vertex robot gives one chain of ``n``)."""
        s = np.asarray(self.vertices)
        sizes = (np.roll(s, -1) - s) % self.n
        sizes[sizes == 0] = self.n
        return sizes

    @property
    def prev_index(self) -> np.ndarray:
        """Index of each robot's predecessor."""
        return (np.arange(self.n) - 1) % self.n

    @property
    def next_index(self) -> np.ndarray:
        """Index of each robot's successor."""
        return (np.arange(self.n) + 1) % self.n

    @property
    def is_vertex(self) -> np.ndarray:
        """Boolean mask of the vertex robots."""
        mask = np.zeros(self.n, dtype=bool)
        mask[list(self.vertices)] = True
        return mask

    def chain_robots(self, i: int) -> list[int]:
        """Robots of chain ``i``: ``s_i`` up to, not including, ``s_{i+1}``."""
        start = self.vertices[i]
        return [(start + k) % self.n for k in range(int(self.chain_sizes[i]))]

    def estimator_of(self, i: int) -> int:
        """The vertex robot that estimates chain ``i``: ``s_{i+1}``."""
        return self.vertices[(i + 1) % self.m]

    def describe_chain(self, i: int) -> str:
        """``'chain 2 (robots 41..60, 20 robots)'``."""
        robots = self.chain_robots(i)
        return f"chain {i} (robots {robots[0]}..{robots[-1]}, {len(robots)} robots)"


def r_star_from_polygon(polygon) -> np.ndarray:
    """``r*_i = p_i - p_{i+1}`` from vertex coordinates in ring order (closed by construction).

    Examples
    --------
    >>> r_star_from_polygon([[0, 0], [1, 0], [0, 1]]).tolist()
    [[-1.0, 0.0], [1.0, -1.0], [0.0, 1.0]]
    """
    p = np.asarray(polygon, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError("polygon must be a list of [x, y] vertex coordinates")
    if not np.all(np.isfinite(p)):
        raise InputError("polygon coordinates must be finite numbers")
    return p - np.roll(p, -1, axis=0)


def polygon_corners(r_star, anchor_position=(0.0, 0.0)) -> np.ndarray:
    """The inverse of ``r_star_from_polygon``: corner ``j`` is corner ``j - 1`` minus
    ``r*_{j-1}``, starting at ``anchor_position``.

    Examples
    --------
    >>> polygon_corners([[-1, 0], [1, -1], [0, 1]]).tolist()
    [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    """
    r_star = np.asarray(r_star, dtype=float)
    out = np.empty((len(r_star), 2))
    out[0] = anchor_position
    for j in range(1, len(r_star)):
        out[j] = out[j - 1] - r_star[j - 1]
    return out


def check_r_star(r_star, m: int) -> np.ndarray:
    """Validate ``r*`` against ``m`` vertex robots: shape ``(m, 2)``, finite, closed polygon.

    Examples
    --------
    >>> check_r_star([[1, -2], [2, 2], [-3, 0]], 3).shape
    (3, 2)
    """
    r = np.asarray(r_star, dtype=float)
    if r.ndim != 2 or r.shape[1] != 2:
        raise InputError("r_star must be a list of [x, y] pairs")
    if r.shape[0] != m:
        raise InputError(f"r_star has {r.shape[0]} entries but there are {m} vertex robots")
    if not np.all(np.isfinite(r)):
        raise InputError("r_star entries must be finite numbers")
    total = np.linalg.norm(r.sum(axis=0))
    scale = float(np.linalg.norm(r, axis=1).sum())
    if scale == 0.0:
        raise InputError("r_star is all zeros: the polygon has no size")
    if total > defaults.CLOSURE_RTOL * scale:
        raise InputError(
            f"polygon not closed: sum of r_star is ({r.sum(axis=0)[0]:.6g}, "
            f"{r.sum(axis=0)[1]:.6g}), relative {total / scale:.3g} > {defaults.CLOSURE_RTOL:g}"
        )
    if math.isnan(total):  # pragma: no cover - guarded by isfinite above
        raise InputError("r_star is not finite")
    return r


def vertex_errors(ring: Ring, q, r_star) -> np.ndarray:
    """``||q_{s_i} - q_{s_{i+1}} - r*_i||`` of every vertex pair, for positions ``q`` of any
    leading shape ``(..., n, 2)``: ``(..., m)``.

    Examples
    --------
    >>> q = np.array([[0.0, 0.0], [0.5, 0.5], [-1.0, 2.0], [-2, 1], [-2.5, 0.5], [-3.0, 0.0],
    ...               [-1.5, 0.0]])
    >>> vertex_errors(Ring(7, (0, 2, 5)), q, [[1, -2], [2, 2], [-3, 0]]).tolist()
    [0.0, 0.0, 0.0]
    """
    s = np.asarray(ring.vertices)
    q = np.asarray(q, dtype=float)
    return np.linalg.norm(q[..., s, :] - q[..., np.roll(s, -1), :] - np.asarray(r_star),
                          axis=-1)


def vertex_offsets(ring: Ring, r_star, counts) -> np.ndarray:
    """``l* = r*_{j-1} / n^s_{j-1}`` of the vertex robots ``s_1..s_{m-1}``, in that order,
    ``(m - 1, 2)``.

    Examples
    --------
    >>> vertex_offsets(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], [2, 3, 2]).tolist()
    [[0.5, -1.0], [0.6666666666666666, 0.6666666666666666]]
    """
    r_star = np.asarray(r_star, dtype=float)
    counts = np.asarray(counts)
    return (r_star[:-1] / counts[:-1, None]).reshape(max(ring.m - 1, 0), 2)


def l_star(ring: Ring, r_star, counts) -> np.ndarray:
    """Offsets ``l*`` per robot: ``r*_{j-1} / n^s_{j-1}`` at vertex ``s_j`` (``j >= 1``), else 0.

    Examples
    --------
    >>> l_star(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], [2, 3, 2])[[2, 5]].tolist()
    [[0.5, -1.0], [0.6666666666666666, 0.6666666666666666]]
    """
    out = np.zeros((ring.n, 2))
    out[list(ring.vertices[1:])] = vertex_offsets(ring, r_star, counts)
    return out


def vertex_steps(ring: Ring, r_star, counts) -> np.ndarray:
    """Each robot's step from its predecessor's place that it knows itself ``(n, 2)``: for
    vertex robot ``s_j``, ``-r*_{j-1} / n^s_{j-1}`` (the anchor's from the last chain), zero for
    the others (they hear theirs; ``laws.cascade_law``).

    Examples
    --------
    >>> steps = vertex_steps(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], [2, 3, 2])
    >>> steps[[0, 2, 5]].round(3).tolist(), bool(steps[[1, 3, 4, 6]].any())
    ([[1.5, -0.0], [-0.5, 1.0], [-0.667, -0.667]], False)
    """
    r_star, counts = np.asarray(r_star, dtype=float), np.asarray(counts)
    out = np.zeros((ring.n, 2))
    for j, s in enumerate(ring.vertices):
        out[s] = -(r_star[j - 1] / counts[j - 1])
    return out
