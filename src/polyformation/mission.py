"""A live mission: every robot runs its own local state machine on one clock, under
perturbations, while robots leave and join and the polygon changes.

The phase engine (``engine``) runs the paper's two phases one after the other on a fixed ring.
A mission runs the same laws (``laws``) but lets each chain be in its own phase, so that a
chain that changed re-estimates its size while the rest of the ring keeps its formation.

How a robot knows what to do, by local means only
-------------------------------------------------
Every robot keeps a *chain version* (a vertex robot keeps two: one for the chain that ends at
it, which it estimates, and one for the chain that starts at it). An odd version means "this
chain is being counted", an even one "counted". Each message a robot sends carries its version,
and a robot adopts the larger version it hears from a neighbour of the same chain. So:

* a robot whose predecessor or successor changed (a leave, a join, a role change) moves its
  version up to the next odd number; the news travels hop by hop to both ends of its chain;
* the chain's last vertex robot, on an odd version, holds still and counts the chain again
  (alternating virtual velocity, Theorem 2 or 4, the stopping rule); when its estimate is final
  it moves the version up to the next even number, which travels back down the chain;
* a vertex robot follows its predecessor (law (22)) only while both its chains are counted;
  otherwise it holds still (every vertex robot holds still while estimating, as in the paper);
* non-vertex robots run the midpoint law throughout, with the estimation's gain while their
  chain is being counted and the formation's otherwise.

A vertex robot that leaves hands its role over first (graceful leave): to its predecessor if
that is not a vertex robot, else to its successor if that is not one; if both neighbours are
vertex robots the leave is refused. The heir inherits ``r*`` (and the anchor role) and both of
its chains are counted again. A crashed robot cannot hand anything over: it stays where it
stopped, still sensed by its neighbours, and sends nothing more (model a detected crash of a
non-vertex robot by a ``leave`` event at the detection step).

Speed limit
-----------
With ``max_speed`` set, a vertex robot sends an excitation of at most half that speed: the
counting response in its chain then stays below the limit once the chain has settled, so the
steady ratio, and the count, are those of the unsaturated law (the ratio does not depend on the
excitation's size).

Averaging out noise
-------------------
With ``smoothing = L > 1`` an estimating vertex robot does not take the ratio of one
measurement: it demodulates what it hears from its predecessor (times the sign its own
virtual velocity had when that value was sent) and averages it, over all samples so far and
then exponentially with weight ``1/L``; the ratio is that average's norm over the excitation's.
In the steady state the demodulated velocity is constant, so the average is exact there and
the noise on it falls like ``1/sqrt(L)``. Since the average lags by about ``L`` steps, the
stopping rule's window grows by ``3 L``. ``L = 1`` is the paper's estimator.

One clock
---------
All robots sample at the formation's ``dt`` (or the estimation's when there is no formation).
A chain that is being counted uses the gain ``alpha_e dt_e / dt`` and the excitation
``e dt_e / dt``: its motion per step, and therefore its estimate and the step at which the
rule stops, are exactly those of the estimation phase with ``alpha_e, dt_e``.

Examples
--------
>>> from polyformation.ring import Ring
>>> from polyformation.scenario import EstimationConfig, FormationConfig
>>> ring = Ring(7, (0, 2, 5))
>>> q0 = np.random.default_rng(0).uniform(-2, 2, (7, 2))
>>> res = run_mission(ring, [[1, -2], [2, 2], [-3, 0]], q0,
...                   estimation=EstimationConfig(alpha=0.1, dt=1.0),
...                   formation=FormationConfig(alpha=0.3, dt=0.2, max_steps=1500))
>>> sorted((e["chain"], e["estimate"]) for e in res.estimates)
[([0, 2], 2), ([2, 5], 3), ([5, 0], 2)]
>>> bool(res.final_error < 1e-3)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from . import defaults, laws
from .errors import InputError, PolyformError
from .estimators import StopRule, estimate_count, stop_update, strategy_sigma
from .perturb import Event, Perturbations
from .ring import Ring, check_r_star, polygon_corners

__all__ = ["Topology", "MissionResult", "run_mission", "check_events"]


#: What a robot of a chain being counted does with a message that is not from the current
#: instant (delayed, or the last one before some were lost): ``reuse`` it as it is, or
#: ``alternate`` it: a value ``a`` instants old is taken times ``(-1)^a``, since the counting
#: excitation alternates in sign at every instant.
STALE_MESSAGES = ("reuse", "alternate")


def _next_odd(v):
    return np.where(v % 2 == 0, v + 1, v + 2)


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
        pos = {r: i for i, r in enumerate(self.order())}
        n = len(pos)
        idx = [pos[v] for v in self.vertices]
        return np.array([(idx[(j + 1) % self.m] - idx[j]) % n or n for j in range(self.m)])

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


def _sorted_events(events) -> list[Event]:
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
    evs = _sorted_events(events)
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


@dataclass
class MissionResult:
    """Everything a mission produced (leading batch axis ``B`` on the arrays; ``B = 1`` for a
    single run).

    Attributes
    ----------
    dt : the clock's sampling interval [s].
    steps : instants simulated after instant 0.
    formation_start : int or None
        Instant at which the last vertex robot of the first round finished its estimate (event
        steps count from here); ``None`` if some never did.
    events : list of dict
        Every event as applied: its step, instant, time, what it was and what changed.
    estimates : list of dict
        Every estimate a vertex robot made: run, chain (from, to), true size at that time,
        estimate, real value, started and stopped instants, trigger, ``forced`` when the step
        cap ended it.
    max_error : array ``(steps + 1, B)`` (or ``(1, B)`` without history)
        ``max_j ||r_j - r*_j||`` for the vertex robots and ``r*`` of each instant.
    converged : int array ``(B,)``
        First instant from which ``max_error`` stays below ``tolerance`` to the end (``-1``).
    q, v : final state ``(B, capacity, 2)`` (NaN for robots not in the ring).
    record_steps, positions : recorded frames ``(F,)`` and ``(F, B, capacity, 2)`` (NaN for
        robots not in the ring at that frame).
    order, vertices : the final ring order and vertex robots (ids).
    """

    dt: float
    steps: int
    formation_start: int | None
    tolerance: float
    perturbations: Perturbations
    events: list
    estimates: list
    max_error: np.ndarray
    converged: np.ndarray
    q: np.ndarray
    v: np.ndarray
    record_steps: np.ndarray
    positions: np.ndarray
    order: list
    vertices: list
    r_star: np.ndarray
    initial_order: list = field(default_factory=list)
    initial_vertices: list = field(default_factory=list)
    name: str | None = None
    stable: bool = True
    topologies: list = field(default_factory=list)
    frame_topology: np.ndarray | None = None
    frame_counting: np.ndarray | None = None

    @property
    def time(self) -> np.ndarray:
        """Time [s] of every recorded frame."""
        return self.record_steps * self.dt

    @property
    def phase(self) -> np.ndarray:
        """Per frame: ``"estimation"`` before the first estimates are complete, then
        ``"formation"``, or ``"re-counting"`` while some chain counts itself again."""
        start = np.inf if self.formation_start is None else self.formation_start
        out = np.where(self.record_steps < start, "estimation", "formation").astype(object)
        out[(self.record_steps >= start) & self.frame_counting] = "re-counting"
        return out.astype(str)

    def frame_ring(self, k: int) -> dict:
        """The ring at recorded frame ``k``: ``order``, ``vertices`` and ``r_star``."""
        return self.topologies[int(self.frame_topology[k])]

    def frame_target(self, k: int, run: int = 0) -> np.ndarray:
        """The polygon the vertex robots aim at in frame ``k``, anchored at the anchor."""
        ring = self.frame_ring(k)
        return polygon_corners(ring["r_star"], self.positions[k, run, ring["vertices"][0]])

    def target(self) -> np.ndarray:
        """The final vertex robots' desired positions, anchored at the final anchor (run 0)."""
        return polygon_corners(self.r_star, self.q[0, self.vertices[0]])

    @property
    def batch_size(self) -> int:
        return self.q.shape[0]

    @property
    def final_error(self) -> float | np.ndarray:
        """Final ``max_error`` (a float for a single run)."""
        e = self.max_error[-1]
        return float(e[0]) if e.size == 1 else e

    def recovery(self) -> list[dict]:
        """For each event: the first instant after it from which the error stays below the
        tolerance up to the next event (or the end), and the time that took."""
        out = []
        if self.max_error.shape[0] != self.steps + 1:
            return out
        instants = [e["instant"] for e in self.events]
        for ev in self.events:
            until = min([i for i in instants if i > ev["instant"]] + [self.steps + 1])
            seg = self.max_error[ev["instant"]:until, 0] < self.tolerance
            bad = np.flatnonzero(~seg)
            first = 0 if bad.size == 0 else int(bad[-1]) + 1
            ok = first < seg.size
            out.append({"event": ev["what"], "instant": ev["instant"],
                        "recovered_instant": ev["instant"] + first if ok else None,
                        "recovery_time": first * self.dt if ok else None})
        return out

    def summary(self) -> dict:
        """The JSON object of ``polyform run --json`` for a mission (first run of a batch)."""
        conv = int(self.converged[0])
        return {
            "scenario": self.name,
            "mission": True,
            "stable": self.stable,
            "robots": len(self.order),
            "vertices": [int(v) for v in self.vertices],
            "initial_robots": len(self.initial_order),
            "initial_vertices": [int(v) for v in self.initial_vertices],
            "perturbations": self.perturbations.to_dict(),
            "dt": self.dt,
            "steps": self.steps,
            "formation_start": self.formation_start,
            "events": self.events,
            "estimates": [e for e in self.estimates if e["run"] == 0],
            "recovery": self.recovery(),
            "converged_instant": None if conv < 0 else conv,
            "final_vertex_error": float(self.max_error[-1, 0]),
            "tolerance": self.tolerance,
        }

    def plot(self):
        """Final formation and the vertex error over time, events marked.

        Examples
        --------
        >>> from polyformation.simulation import run_scenario
        >>> len(run_scenario("triangle-7", perturbations={"noise_position": 1e-3}).plot().axes)
        2
        """
        from .plotting import plot_mission

        return plot_mission(self)

    def save(self, directory, figures: bool = True):
        """Write the mission to ``directory`` (``output.write_mission``), every file
        atomically."""
        from .output import write_mission

        return write_mission(self, directory, figures=figures)


class _Channel:
    """Messages between ring neighbours: each robot broadcasts a velocity towards each side and
    its chain versions; a message sent at ``k`` arrives at ``k + delay`` unless lost. The
    receiver keeps the last value it got and its age (instants since it was sent); the laws
    hear ``rp_v`` / ``rs_v`` (and the previous instant's, for sigma = 2)."""

    def __init__(self, B, cap, p: Perturbations, rng):
        self.d = p.delay
        self.D = p.delay + 1
        self.loss, self.noise, self.rng = p.loss, p.noise_velocity, rng
        self.hs_v = np.zeros((self.D, B, cap, 2))   # towards the successor
        self.hp_v = np.zeros((self.D, B, cap, 2))   # towards the predecessor
        self.hs_ver = np.zeros((self.D, B, cap), dtype=np.int64)
        self.hp_ver = np.zeros((self.D, B, cap), dtype=np.int64)
        self.h_ok = np.zeros((self.D, cap), dtype=bool)
        self.raw_p = np.zeros((B, cap, 2))          # last value from the predecessor
        self.raw_s = np.zeros((B, cap, 2))          # ... from the successor
        self.age_p = np.zeros((B, cap), dtype=np.int64)
        self.age_s = np.zeros((B, cap), dtype=np.int64)
        self.rp_v, self.rs_v = self.raw_p.copy(), self.raw_s.copy()
        self.rp_old, self.rs_old = self.raw_p.copy(), self.raw_s.copy()
        self.rp_ver = np.zeros((B, cap), dtype=np.int64)
        self.rs_ver = np.zeros((B, cap), dtype=np.int64)
        self.fresh_p = np.zeros((B, cap), dtype=bool)

    def send(self, k, to_succ, to_pred, ver_succ, ver_pred, ok):
        s = k % self.D
        self.hs_v[s], self.hp_v[s] = to_succ, to_pred
        self.hs_ver[s], self.hp_ver[s] = ver_succ, ver_pred
        self.h_ok[s] = ok

    def deliver(self, k, pred, succ, alive, alternate=None):
        """Messages of instant ``k``. Where ``alternate`` is set (a robot of a chain being
        counted, whose velocities alternate in sign) a value ``a`` instants old is heard as
        ``(-1)^a`` times itself; elsewhere as it is."""
        self.rp_old, self.rs_old = self.rp_v, self.rs_v
        self.age_p += 1
        self.age_s += 1
        self.fresh_p = np.zeros(self.age_p.shape, dtype=bool)
        if k >= self.d:
            s = (k - self.d) % self.D
            B = self.raw_p.shape[0]
            ok_p = np.broadcast_to(self.h_ok[s][pred] & alive, (B, alive.size))
            ok_s = np.broadcast_to(self.h_ok[s][succ] & alive, (B, alive.size))
            if self.loss:
                ok_p = ok_p & (self.rng.random(ok_p.shape) >= self.loss)
                ok_s = ok_s & (self.rng.random(ok_s.shape) >= self.loss)
            vp, vs = self.hs_v[s][:, pred], self.hp_v[s][:, succ]
            if self.noise:
                vp = vp + self.rng.normal(0.0, self.noise, vp.shape)
                vs = vs + self.rng.normal(0.0, self.noise, vs.shape)
            self.raw_p = np.where(ok_p[..., None], vp, self.raw_p)
            self.raw_s = np.where(ok_s[..., None], vs, self.raw_s)
            self.age_p = np.where(ok_p, self.d, self.age_p)
            self.age_s = np.where(ok_s, self.d, self.age_s)
            self.rp_ver = np.where(ok_p, self.hs_ver[s][:, pred], self.rp_ver)
            self.rs_ver = np.where(ok_s, self.hp_ver[s][:, succ], self.rs_ver)
            self.fresh_p = ok_p
        self.rp_v, self.rs_v = self.raw_p, self.raw_s
        if alternate is not None:
            flip_p = (alternate & (self.age_p % 2 == 1))[..., None]
            flip_s = (alternate & (self.age_s % 2 == 1))[..., None]
            self.rp_v = np.where(flip_p, -self.raw_p, self.raw_p)
            self.rs_v = np.where(flip_s, -self.raw_s, self.raw_s)

    def forget(self, robots, side):
        """A robot's neighbour on ``side`` changed: nothing heard from the new one yet."""
        robots = list(robots)
        names = ("raw_p", "rp_v", "rp_old") if side == "pred" else ("raw_s", "rs_v", "rs_old")
        for name in names:
            arr = getattr(self, name).copy()
            arr[:, robots] = 0.0
            setattr(self, name, arr)
        (self.rp_ver if side == "pred" else self.rs_ver)[:, robots] = 0


def run_mission(
    ring: Ring,
    r_star,
    q0,
    *,
    estimation=None,
    formation=None,
    perturbations: Perturbations | None = None,
    events=(),
    counts=None,
    excitation=defaults.EXCITATION,
    rule: StopRule | None = None,
    record_every: int | None = None,
    history: bool = True,
    progress=None,
) -> MissionResult:
    """Run a mission: every chain estimated (unless ``counts`` are given), then the formation,
    with perturbations and events, every robot on its own local rules (see the module's doc).

    Parameters
    ----------
    ring, r_star : the initial ring and polygon.
    q0 : array ``(n, 2)`` or ``(B, n, 2)``
        Initial positions; a batch runs ``B`` missions with the same events and independent
        noise and losses.
    estimation : object with ``strategy, alpha, dt, max_steps``
        (``scenario.EstimationConfig``); ``max_steps`` caps each estimation round.
    formation : object with ``sigma, alpha, dt, max_steps, tolerance`` or None
        ``None``: stop when the first round of estimates is complete.
    counts : array of int, optional
        Give the vertex robots these chain sizes and skip the first round.
    history : bool
        Keep ``max_error`` of every instant (``False``: only the last; ``converged`` is still
        tracked exactly).

    Examples
    --------
    >>> from polyformation.scenario import EstimationConfig
    >>> ring = Ring.single_chain(10)
    >>> q0 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-1, 1, (9, 2)))
    >>> res = run_mission(ring, [[1, 0], [-1, 0]], q0, estimation=EstimationConfig())
    >>> [(e["chain"], e["estimate"]) for e in res.estimates if e["chain"] == [0, 10]]
    [([0, 10], 10)]
    """
    p = perturbations or Perturbations()
    rule = rule or StopRule()
    if estimation is None:
        estimation = SimpleNamespace(strategy=defaults.ESTIMATION_STRATEGY,
                                     alpha=defaults.ESTIMATION_ALPHA, dt=defaults.ESTIMATION_DT,
                                     max_steps=defaults.ESTIMATION_MAX_STEPS)
    q0 = np.asarray(q0, dtype=float)
    single = q0.ndim == 2
    q0 = q0[None] if single else q0
    if q0.ndim != 3 or q0.shape[1:] != (ring.n, 2):
        raise ValueError(f"initial positions must have shape (n, 2) or (B, n, 2) with n = "
                         f"{ring.n}, got {q0.shape}")
    if not np.all(np.isfinite(q0)):
        raise ValueError("initial positions must be finite")
    evs = _sorted_events(events)
    if formation is None and evs:
        raise ValueError("events need a formation phase")
    for c in p.crashes:
        if not 0 <= c.robot < ring.n:
            raise InputError(f"crash: robot {c.robot} is not in the ring (0..{ring.n - 1})")
    crash_at = {c.step: [] for c in p.crashes}
    for c in p.crashes:
        crash_at[c.step].append(c.robot)

    B = q0.shape[0]
    cap = ring.n + sum(e.kind == "join" for e in evs)
    topo = Topology(ring, r_star, capacity=cap)
    initial_order, initial_vertices = topo.order(), list(topo.vertices)
    rng = np.random.default_rng(p.seed)
    dt = float(formation.dt if formation is not None else estimation.dt)
    exc = np.broadcast_to(np.asarray(excitation, dtype=float), (2,))
    strategy = estimation.strategy
    sig_e = strategy_sigma(strategy)
    delta_e = estimation.alpha * estimation.dt
    alpha_e = delta_e / dt
    exc = exc * (estimation.dt / dt)
    est_cap = int(estimation.max_steps)
    stale = getattr(estimation, "stale_messages", "reuse")
    if stale not in STALE_MESSAGES:
        raise ValueError(f"stale_messages must be one of {STALE_MESSAGES}, got {stale!r}")
    alternate = stale == "alternate" and (p.loss > 0 or p.delay > 0)
    if p.max_speed is not None:  # keep the counting response out of saturation
        exc = exc * min(1.0, 0.5 * p.max_speed / max(float(np.linalg.norm(exc)), 1e-300))
    exc_norm = float(np.linalg.norm(exc))
    if exc_norm <= 0:
        raise ValueError("the excitation velocity must be non-zero")
    alpha_f = float(formation.alpha) if formation is not None else 0.0
    sig_f = int(formation.sigma) if formation is not None else 1
    tol = float(formation.tolerance) if formation is not None else defaults.FORMATION_TOLERANCE

    Q = np.zeros((B, cap, 2))
    Q[:, :ring.n] = q0
    V = np.zeros((B, cap, 2))
    virt = np.zeros((B, cap, 2))
    crashed = np.zeros(cap, dtype=bool)
    first = 1 if counts is None else 2
    vu = np.full((B, cap), first, dtype=np.int64)  # version of the chain ending here
    vd = vu.copy()                                  # ... starting here (same for non-vertex)
    vu[:, ring.n:] = vd[:, ring.n:] = 0
    count = np.zeros((B, cap), dtype=np.int64)
    nhat = np.full((B, cap), -1, dtype=np.int64)
    run = np.zeros((B, cap), dtype=np.int64)
    started = np.zeros((B, cap), dtype=np.int64)
    last_x = np.full((B, cap), np.nan)
    smoothing = int(getattr(estimation, "smoothing", 1))
    if smoothing < 1:
        raise ValueError(f"smoothing must be >= 1, got {smoothing}")
    lockin = np.zeros((B, cap, 2))   # averaged demodulated velocity of the predecessor
    heard = np.zeros((B, cap, 2))
    samples = np.zeros((B, cap), dtype=np.int64)
    trigger = np.full((B, cap), "start", dtype=object)
    if counts is not None:
        c = np.asarray(counts, dtype=np.int64)
        for j, v in enumerate(topo.vertices):
            count[:, v] = c[j - 1]
    else:
        virt[:, topo.vertices] = exc
    chan = _Channel(B, cap, p, rng)
    estimates: list[dict] = []
    events_log: list[dict] = []

    E = 0 if counts is not None else None
    horizon = (est_cap if counts is None else 0) + (formation.max_steps if formation else 0)
    if formation is None:
        horizon = est_cap + 1  # the cap ends a round at instant est_cap
    pending = list(evs)
    new_id = ring.n
    rec_every = record_every
    if rec_every is None:
        rec_every = max(1, (formation.max_steps if formation is not None else 1500) // 1500)
    rec_steps: list[int] = []
    rec_pos: list[np.ndarray] = []
    errors: list[np.ndarray] = []
    last_bad = np.full(B, -1, dtype=np.int64)
    last_err = np.zeros(B)

    topologies: list[dict] = []
    rec_topology: list[int] = []
    rec_counting: list[bool] = []

    def record(k, Q, vu):
        """Keep the frame of instant k, with the ring as it is and whether any chain counts."""
        if rec_steps and rec_steps[-1] == k:
            return
        now = {"order": topo.order(), "vertices": list(topo.vertices),
               "r_star": topo.r_star.tolist()}
        if not topologies or topologies[-1] != now:
            topologies.append(now)
        pos = Q.copy()
        pos[:, ~topo.alive] = np.nan
        rec_steps.append(k)
        rec_pos.append(pos)
        rec_topology.append(len(topologies) - 1)
        rec_counting.append(bool((vu[0, topo.vertices] % 2 == 1).any()))

    def chain_of(v):
        """Start vertex and true size of the chain that ends at vertex robot v."""
        order = topo.order()
        pos = {r: i for i, r in enumerate(order)}
        j = topo.vertices.index(v)
        u = topo.vertices[j - 1]
        size = (pos[v] - pos[u]) % len(order) or len(order)
        return u, size

    def log_estimate(b, v, final_value, forced, k):
        u, size = chain_of(v)
        estimates.append({"run": int(b), "chain": [int(u), int(v)], "robots": int(size),
                          "estimate": int(count[b, v]), "value": final_value,
                          "started": int(started[b, v]), "stopped": int(k),
                          "trigger": str(trigger[b, v]), "forced": bool(forced)})

    def restart(mask, why, k):
        """The vertex robots where ``mask`` (B, capacity) count their upstream chain again
        from instant k."""
        nhat[mask], run[mask], started[mask] = -1, 0, k
        samples[mask], lockin[mask] = 0, 0.0
        virt[mask] = exc
        trigger[mask] = why
        last_x[mask] = np.nan

    def apply_event(ev, k):
        nonlocal new_id
        before = topo.is_vertex()
        info = topo.apply(ev, new_id)
        after = topo.is_vertex()
        if ev.kind == "join":
            x = new_id
            new_id += 1
            Q[:, x] = ev.position
            V[:, x] = 0.0
            vu[:, x] = vd[:, x] = 0
        if ev.kind == "leave":
            Q[:, ev.leave] = np.nan
            V[:, ev.leave] = 0.0
        bump_up, bump_down = set(), set()
        nb = info["neighbours"]
        if nb:
            a, s = nb  # a's successor changed, s's predecessor changed
            chan.forget([a], "succ")
            chan.forget([s], "pred")
            bump_down.add(a)
            bump_up.add(s)
        roles = set(info["roles"])  # robots that became or stopped being vertex robots
        recount = []
        for r in sorted(bump_up | bump_down | roles):
            if not after[r]:  # a non-vertex robot keeps a single version
                vu[:, r] = vd[:, r] = _next_odd(np.maximum(vu[:, r], vd[:, r]))
                virt[:, r] = 0.0
            elif not before[r]:  # a new vertex robot: both its chains are new to it
                vu[:, r] = vd[:, r] = _next_odd(np.maximum(vu[:, r], vd[:, r]))
                count[:, r] = 0
                recount.append(r)
            else:
                if r in bump_up:
                    vu[:, r] = _next_odd(vu[:, r])
                    recount.append(r)
                if r in bump_down:
                    vd[:, r] = _next_odd(vd[:, r])
        mask = np.zeros((B, cap), dtype=bool)
        mask[:, recount] = True
        restart(mask, ev.kind, k)
        entry = {"step": ev.step, "instant": k, "time": k * dt, "what": ev.describe(),
                 **ev.to_dict(), "robots": len(topo.order()), "vertices": list(topo.vertices)}
        if info.get("heir") is not None:
            entry["heir"] = int(info["heir"])
        if ev.kind == "join":
            entry["id"] = int(info["id"])
        entry["recount"] = sorted({int(v) for v in topo.vertices if vu[0, v] % 2 == 1})
        events_log.append(entry)

    is_v, up_r_star = topo.is_vertex(), topo.upstream_r_star()  # refreshed at each event
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        k = 0
        while True:
            # --- events (their steps count from the formation's start) and crashes
            while E is not None and pending and E + pending[0].step == k:
                apply_event(pending.pop(0), k)
                is_v, up_r_star = topo.is_vertex(), topo.upstream_r_star()
            for r in crash_at.get(k, []):
                if topo.alive[r]:
                    crashed[r] = True
                    V[:, r] = 0.0
            alive = topo.alive
            # --- measure instant k
            verts = np.asarray(topo.vertices)
            nxt = np.roll(verts, -1)
            rs = topo.r_star
            err = np.linalg.norm(Q[:, verts] - Q[:, nxt] - rs, axis=-1).max(axis=-1)
            err = np.where(np.isfinite(err), err, np.inf)
            if history:
                errors.append(err)
            last_err = err
            if E is not None:
                last_bad = np.where(err < tol, last_bad, k)
            if k % rec_every == 0 or k == horizon:
                record(k, Q, vu)
            if k >= horizon:
                break
            # --- communicate instant k
            est_here = is_v[None] & (vu % 2 == 1)
            to_pred = np.where(est_here[..., None], virt, V)
            ok = alive & ~crashed
            chan.send(k, V, to_pred, vd, vu, ok)
            chan.deliver(k, topo.pred, topo.succ, alive,
                         (vu % 2 == 1) if alternate else None)
            listening = (alive & ~crashed)[None]
            old_vu = vu.copy()
            up = np.where(listening, np.maximum(vu, chan.rp_ver), vu)
            down = np.where(listening, np.maximum(vd, chan.rs_ver), vd)
            single = np.maximum(up, down)
            vu = np.where(is_v[None], up, single)
            vd = np.where(is_v[None], down, single)
            restart(is_v[None] & (vu > old_vu) & (vu % 2 == 1), "news", k)
            # --- estimators: measure, decide
            est_now = is_v[None] & (vu % 2 == 1) & listening
            if est_now.any():
                fresh = est_now & chan.fresh_p
                if fresh.any():
                    # demodulate: the heard value is chan.age_p old; the virtual velocity had
                    # the sign (-1)^(instants since the round began) then
                    sign = np.where((k - chan.age_p - started) % 2 == 0, 1.0, -1.0)
                    heard[fresh] = (chan.raw_p * sign[..., None])[fresh]
                    samples[fresh] += 1
                    w = 1.0 / np.minimum(samples, smoothing)[..., None]
                    lockin = np.where(fresh[..., None], lockin + w * (heard - lockin), lockin)
                    ratio = np.linalg.norm(lockin[fresh], axis=-1) / exc_norm
                    x = estimate_count(ratio, delta_e, strategy)
                    last_x[fresh] = x
                    nh, rn, fin = stop_update(rule, x, nhat[fresh], run[fresh], delta_e, sig_e)
                    if smoothing > 1 and fin.any():  # the average lags by about L steps
                        fin[fin] = rn[fin] >= (rule.windows(nh[fin], delta_e, sig_e)
                                               + 3 * smoothing)
                    nhat[fresh], run[fresh] = nh, rn
                    done = np.zeros_like(fresh)
                    done[fresh] = fin
                else:
                    done = np.zeros_like(est_now)
                capped = est_now & ~done & (k - started >= est_cap)
                for b, r in zip(*np.nonzero(done | capped)):
                    forced = bool(capped[b, r])
                    if forced:
                        x_ = last_x[b, r]
                        guess = int(np.rint(x_)) if np.isfinite(x_) and x_ >= 0.5 else 0
                        count[b, r] = guess if guess >= 1 else max(1, int(count[b, r]))
                    else:
                        count[b, r] = nhat[b, r]
                    vu[b, r] += 1
                    virt[b, r] = 0.0
                    val = last_x[b, r]
                    log_estimate(b, r, float(val) if np.isfinite(val) else None, forced, k)
                if E is None and not (is_v[None] & (vu % 2 == 1)).any():
                    E = k
                    horizon = k + (formation.max_steps if formation is not None else 0)
                    if formation is None:
                        break
            # --- laws at instant k
            counting = vu % 2 == 1
            alpha_r = np.where(counting, alpha_e, alpha_f)[..., None]
            use_old = np.where(counting, sig_e == 2, sig_f == 2)[..., None]
            vp = np.where(use_old, chan.rp_old, chan.rp_v)
            vs = np.where(use_old, chan.rs_old, chan.rs_v)
            qp = Q[:, topo.pred]
            qs = Q[:, topo.succ]
            if p.noise_position:
                qp = qp + rng.normal(0.0, p.noise_position, qp.shape)
                qs = qs + rng.normal(0.0, p.noise_position, qs.shape)
            new = laws.midpoint_law(Q, qp, qs, vp, vs, alpha_r)
            follow = (is_v[None] & (vu % 2 == 0) & (vd % 2 == 0) & (count > 0))
            follow[:, topo.anchor] = False
            if follow.any():
                ls = up_r_star[None] / np.maximum(count, 1)[..., None]
                vl = laws.vertex_law(Q, qp, vp, ls, alpha_f)
                new = np.where(follow[..., None], vl, new)
            hold = (is_v[None] & ~follow) | crashed[None] | ~alive[None]
            new = np.where(hold[..., None], laws.hold_law(new), new)
            new = laws.saturate(new, p.max_speed)
            moving = (alive & ~crashed)[None, :, None]
            Q = np.where(moving, laws.move(Q, V, dt), Q)
            V = new
            virt = np.where(est_here[..., None], laws.excitation_law(virt), virt)
            k += 1
            if progress is not None and k % 256 == 0:
                progress(256)

    record(k, Q, vu)
    if E is None:
        converged = np.full(B, -1, dtype=np.int64)
    else:
        converged = np.where(last_bad + 1 > k, -1, last_bad + 1)
    qf = Q.copy()
    qf[:, ~topo.alive] = np.nan
    return MissionResult(
        dt=dt, steps=int(k), formation_start=E, tolerance=tol, perturbations=p,
        events=events_log, estimates=estimates,
        max_error=np.stack(errors) if history else last_err[None],
        converged=converged, q=qf, v=V, record_steps=np.asarray(rec_steps),
        positions=np.stack(rec_pos), order=topo.order(), vertices=list(topo.vertices),
        r_star=topo.r_star.copy(), initial_order=initial_order,
        initial_vertices=initial_vertices, topologies=topologies,
        frame_topology=np.asarray(rec_topology), frame_counting=np.asarray(rec_counting))
