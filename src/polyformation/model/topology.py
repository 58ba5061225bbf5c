"""The ring as it changes: robots leaving and joining, new vertex robots and new polygons, with
stable robot ids; and the check of a mission's events before any run.

Examples
--------
>>> from polyformation.model.ring import Ring
>>> t = Topology(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], capacity=8)
>>> t.leave(3)
(None, [2, 4])
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, PolyformError
from .perturb import Event
from .ring import Ring, check_r_star

__all__ = ["Topology", "check_events", "sorted_events", "chains_of"]


def chains_of(order, vertices) -> list[tuple[int, int, int]]:
    """The chains of a ring given by its robots in ring ``order`` and its vertex robots (ring
    order, anchor first): ``(from, to, size)`` of each, the size counting the robots from
    ``from`` up to, not including, ``to``.

    Examples
    --------
    >>> chains_of([0, 1, 2, 4, 5, 6], [0, 2, 5])
    [(0, 2, 2), (2, 5, 2), (5, 0, 2)]
    """
    pos = {r: i for i, r in enumerate(order)}
    n, m = len(order), len(vertices)
    return [(int(u), int(vertices[(j + 1) % m]),
             (pos[vertices[(j + 1) % m]] - pos[u]) % n or n) for j, u in enumerate(vertices)]


class Topology:
    """The ring as it changes: who is alive, each robot's predecessor and successor, the vertex
    robots (ids, ring order, anchor first) and the ``r*`` each vertex robot holds.

    Ids are stable: the first ``n`` robots are ``0..n-1``, joiners get ``n, n + 1, ...``.

    Examples
    --------
    >>> t = Topology(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], capacity=8)
    >>> t.leave(3)
    (None, [2, 4])
    >>> t.order(), t.chain_sizes().tolist()
    ([0, 1, 2, 4, 5, 6], [2, 2, 2])
    >>> t.join(after=4, new=7), t.order()
    ([4, 5], [0, 1, 2, 4, 7, 5, 6])
    """

    def __init__(self, ring: Ring, r_star, capacity: int | None = None) -> None:
        n = ring.n
        cap = n if capacity is None else capacity
        self.n0 = n
        self.capacity = cap
        self.alive = np.zeros(cap, dtype=bool)
        self.alive[:n] = True
        ids = np.arange(n)
        self.pred = np.zeros(cap, dtype=np.int64)
        self.succ = np.zeros(cap, dtype=np.int64)
        self.pred[:n] = (ids - 1) % n
        self.succ[:n] = (ids + 1) % n
        self.vertices = list(ring.vertices)
        self.r_star = check_r_star(np.asarray(r_star, dtype=float), ring.m)

    @property
    def m(self) -> int:
        return len(self.vertices)

    @property
    def anchor(self) -> int:
        return self.vertices[0]

    def is_vertex(self) -> np.ndarray:
        out = np.zeros(self.capacity, dtype=bool)
        out[self.vertices] = True
        return out

    def order(self) -> list[int]:
        """Alive ids in ring order from the anchor."""
        out = [self.anchor]
        j = int(self.succ[self.anchor])
        while j != self.anchor:
            out.append(j)
            j = int(self.succ[j])
        return out

    def chain_sizes(self) -> np.ndarray:
        """Size of each chain ``s_j .. s_{j+1}`` (exclusive), as ``Ring.chain_sizes``."""
        return np.array([size for _, _, size in chains_of(self.order(), self.vertices)])

    def upstream_r_star(self) -> np.ndarray:
        """``(capacity, 2)``: the ``r*`` that each vertex robot tracks from its predecessor
        vertex, ``r*_{j-1}`` at ``s_j`` (the anchor holds ``r*_{m-1}``), zero elsewhere."""
        out = np.zeros((self.capacity, 2))
        for j, v in enumerate(self.vertices):
            out[v] = self.r_star[j - 1]
        return out

    def as_ring(self) -> tuple[Ring, list[int]]:
        """The equivalent ``Ring`` (robots relabelled in ring order from the anchor) and the
        ids in that order."""
        order = self.order()
        pos = {r: i for i, r in enumerate(order)}
        return Ring(len(order), tuple(pos[v] for v in self.vertices)), order

    def _alive(self, robot: int, what: str) -> None:
        if not (0 <= robot < self.capacity and self.alive[robot]):
            raise InputError(f"{what}: robot {robot} is not in the ring")

    def leave(self, robot: int) -> tuple[int | None, list[int]]:
        """Remove ``robot``; its neighbours become neighbours. Returns the heir of its vertex
        role (or ``None``) and the robots whose neighbours changed."""
        self._alive(robot, "leave")
        if int(self.alive.sum()) <= 3:
            raise InputError(f"robot {robot} cannot leave: a ring needs at least 3 robots")
        p, s = int(self.pred[robot]), int(self.succ[robot])
        heir = None
        if robot in self.vertices:
            vert = set(self.vertices)
            heir = p if p not in vert else s if s not in vert else None
            if heir is None:
                raise InputError(f"vertex robot {robot} cannot leave: both its neighbours are "
                                 "vertex robots, so no one can take over its role")
            self.vertices[self.vertices.index(robot)] = heir
        self.succ[p], self.pred[s] = s, p
        self.alive[robot] = False
        return heir, [p, s]

    def join(self, after: int, new: int) -> list[int]:
        """Insert robot ``new`` behind ``after``. Returns the robots whose neighbours changed."""
        self._alive(after, "join")
        s = int(self.succ[after])
        self.alive[new] = True
        self.pred[new], self.succ[new] = after, s
        self.succ[after], self.pred[s] = new, new
        return [after, s]

    def set_vertices(self, vertices, r_star=None) -> list[int]:
        """New vertex robots (ring order, anchor first). Returns the robots whose role
        changed."""
        vertices = [int(v) for v in vertices]
        for v in vertices:
            self._alive(v, "vertices")
        order = self.order()
        pos = {r: i for i, r in enumerate(order)}
        ring = Ring(len(order), tuple(pos[v] for v in vertices))  # order, duplicates, count
        if r_star is None:
            if ring.m != self.m:
                raise InputError(f"the new vertex robots are {ring.m}, not {self.m}: give "
                                 "r_star with them")
            r_star = self.r_star
        r_star = check_r_star(np.asarray(r_star, dtype=float), ring.m)
        changed = sorted(set(vertices) ^ set(self.vertices))
        self.vertices, self.r_star = vertices, r_star
        return changed

    def set_r_star(self, r_star) -> None:
        """A new polygon for the current vertex robots."""
        self.r_star = check_r_star(np.asarray(r_star, dtype=float), self.m)

    def apply(self, ev: Event, new_id: int) -> dict:
        """Apply one event; returns what changed (``neighbours``, ``roles``, ``heir``)."""
        if ev.kind == "leave":
            heir, nb = self.leave(ev.leave)
            return {"neighbours": nb, "roles": [] if heir is None else [heir], "heir": heir}
        if ev.kind == "join":
            return {"neighbours": self.join(ev.after, new_id), "roles": [], "id": new_id}
        if ev.kind == "r_star":
            self.set_r_star(ev.r_star)
            return {"neighbours": [], "roles": []}
        return {"neighbours": [], "roles": self.set_vertices(ev.vertices, ev.r_star)}


def sorted_events(events) -> list[Event]:
    """Validated events in step order (file order within a step).

    Examples
    --------
    >>> [e.step for e in sorted_events([{"step": 5, "leave": 1}, {"step": 2, "leave": 3}])]
    [2, 5]
    """
    evs = [Event.make(e) for e in events]
    return sorted(evs, key=lambda e: e.step)  # stable: file order within a step


def check_events(ring: Ring, r_star, events, *, max_steps: int | None = None,
                 checks=None) -> list[Ring]:
    """Apply the events to the topology alone, before any run, so that an impossible event is
    refused up front with one line naming it. Returns the ring after each event; ``checks``,
    if given, is called with each of them (e.g. an exact stability check).

    Examples
    --------
    >>> rings = check_events(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]],
    ...                      [{"step": 3, "leave": 1}])
    >>> rings[0].chain_sizes.tolist()
    [1, 3, 2]
    >>> check_events(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], [{"step": 3, "leave": 9}])
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: event 1 (step 3: robot 9 leaves): leave: robot 9 is not in the ring
    """
    evs = sorted_events(events)
    joins = sum(e.kind == "join" for e in evs)
    topo = Topology(ring, r_star, capacity=ring.n + joins)
    new_id = ring.n
    out = []
    for i, ev in enumerate(evs, 1):
        where = f"event {i} ({ev.describe()})"
        if max_steps is not None and ev.step >= max_steps:
            raise InputError(f"{where}: the formation runs only {max_steps} steps")
        try:
            topo.apply(ev, new_id)
            r, _ = topo.as_ring()
        except InputError as e:
            raise InputError(f"{where}: {e}") from None
        new_id += ev.kind == "join"
        if checks is not None:
            try:
                checks(r)
            except PolyformError as e:
                raise type(e)(f"after {where}: {e}") from None
        out.append(r)
    return out
