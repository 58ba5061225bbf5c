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
stopped, still sensed by its neighbours, and sends nothing more. A neighbour that has heard
nothing from it for ``silence_timeout`` instants treats it as gone: the ring is repaired around
it as after a leave (a crashed vertex robot's role goes to its heir by the same rule), and the
changed chain counts itself again.

Every robot runs ``robot.program``: this module is only the world around the robots (the
network with its delays, losses and noise, the sensing, the events) and the bookkeeping. With
``per_robot=True`` each robot's program is stepped on its own memory, one robot at a time;
without, all robots of the batch at once; the two give the same result to the last bit.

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
>>> from polyformation.model.ring import Ring
>>> from polyformation.io.scenario import EstimationConfig, FormationConfig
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

from types import SimpleNamespace

import numpy as np

from .. import defaults
from ..errors import InputError
from ..model import laws
from ..model.estimators import StopRule
from ..model.barrier import Safety
from ..model.perturb import Event, Perturbations
from ..model.ring import Ring
from ..model.topology import Topology, chains_of, sorted_events
from ..robot import program as prog
from ..robot.program import STALE_MESSAGES, State
from .formation_phase import law_gains
from .mission_result import MissionResult
from .mission_robots import (AUTO_FUSED_ROBOTS, AUTO_FUSED_WORK, BACKENDS, _backend, _Fused,
                             _Network, _OneByOne, _params, _Together)
from .sensing import nearby

__all__ = ["MissionResult", "run_mission", "STALE_MESSAGES", "BACKENDS", "AUTO_FUSED_ROBOTS",
           "AUTO_FUSED_WORK"]


#: Instants per call of the compiled kernel at most (it returns earlier for events, records,
#: silences, the end of the first round and the formation's end); shorter while the first
#: round is on or the mission may end, since a stop inside a call runs the call again up to it.
FUSED_CHUNK = 4096
FUSED_CHUNK_SHORT = 512
#: A mission ends once every run has stayed within tolerance for this share of the instants
#: since its last event (or since the formation's start), and for at least ``SETTLE_MIN``.
SETTLE_FRACTION = 0.1
SETTLE_MIN = 20


class _Mission:
    """The world around the robots of one mission (or a batch of them): positions, the
    network, sensing, the ring as it changes, events, detected silences, and the records."""

    def __init__(self, ring, r_star, q0, estimation, formation, p, evs, counts, params,
                 backend, record_every, history, stop_when_formed):
        B = q0.shape[0]
        self.B, self.p, self.pp, self.formation, self.history = B, p, params, formation, history
        self.backend = backend
        self.cap = cap = ring.n + sum(e.kind == "join" for e in evs)
        self.topo = topo = Topology(ring, r_star, capacity=cap)
        self.initial_order, self.initial_vertices = topo.order(), list(topo.vertices)
        self.rng = np.random.default_rng(p.seed)
        self.dt = params.dt
        self.tol = float(formation.tolerance) if formation is not None else \
            defaults.FORMATION_TOLERANCE
        self.Q = np.zeros((B, cap, 2))
        self.Q[:, :ring.n] = q0
        self.crashed = np.zeros(cap, dtype=bool)
        self.crash_at: dict = {}
        for c in p.crashes:
            self.crash_at.setdefault(c.step, []).append(c.robot)
        st = State.blank((B, cap))
        first = 1 if counts is None else 2
        st.vu[:, :ring.n] = st.vd[:, :ring.n] = first
        if counts is not None:
            c = np.asarray(counts, dtype=np.int64)
            for j, v in enumerate(topo.vertices):
                st.count[:, v] = c[j - 1]
        else:
            st.virt[:, topo.vertices] = params.virtual
        self.robots = {"per_robot": _OneByOne, "numpy": _Together, "fused": _Fused}[backend](
            st, params)
        self._sync_roles()
        self.net = _Network(B, cap, p, self.rng)
        self.estimates: list[dict] = []
        self.events_log: list[dict] = []
        self.E = 0 if counts is not None else None
        est_cap = int(estimation.max_steps)
        f_steps = formation.max_steps if formation is not None else 0
        self.horizon = (est_cap if counts is None else 0) + f_steps
        if formation is None:
            self.horizon = est_cap + 1  # the cap ends a round at instant est_cap
        self.pending = list(evs)
        self.new_id = ring.n
        self.closest = np.full(B, np.inf)
        self.abandoned: set = set()
        self.fused_done = None
        self.settle_from = 0
        self.stop_when_formed = stop_when_formed and formation is not None
        if record_every is None:  # about 1500 frames
            record_every = max(1, (formation.max_steps if formation is not None
                                   else est_cap) // 1500)
        self.rec_every = record_every
        self.observer = None  # who watches the frames as they are kept (a live view)
        self.rec_steps, self.rec_pos, self.errors = [], [], []
        self.topologies, self.rec_topology, self.rec_counting = [], [], []
        self.last_bad = np.full(B, -1, dtype=np.int64)
        self.last_err = np.zeros(B)
        self._chains_key, self._chains = None, {}  # chain_of's chains and the ring they are of

    # --- the ring and the robots' roles
    def _sync_roles(self) -> None:
        """Tell each robot its role and the ``r*`` it tracks, as the topology now has them
        (the heir of a vertex role learns its predecessor's ``r*`` and role this way)."""
        topo = self.topo
        self.robots.set("is_vertex", slice(None), False)
        self.robots.set("is_vertex", topo.vertices, True)
        self.robots.set("is_anchor", slice(None), False)
        self.robots.set("is_anchor", [topo.anchor], True)
        up = topo.upstream_r_star()
        for v in topo.vertices:
            self.robots.set("up_r_star", [v], up[v])
        self.is_v = topo.is_vertex()

    def chain_of(self, v):
        """Start vertex and true size of the chain that ends at vertex robot v (the chains
        are worked out once per shape of the ring, not once per logged estimate)."""
        topo = self.topo
        key = (tuple(topo.vertices), topo.succ.tobytes(), topo.alive.tobytes())
        if self._chains_key != key:
            self._chains = {w: (u, size) for u, w, size in chains_of(topo.order(),
                                                                     topo.vertices)}
            self._chains_key = key
        return self._chains[v]

    def apply_event(self, ev, k: int) -> dict:
        topo, B, cap = self.topo, self.B, self.cap
        self.settle_from = k
        self.fused_done = None  # every run counts again: the first round is not over
        info = topo.apply(ev, self.new_id)
        if ev.kind == "join":
            x = self.new_id
            self.new_id += 1
            self.Q[:, x] = ev.position
            self.robots.set("V", [x], 0.0)
        if ev.kind == "leave":
            self.Q[:, ev.leave] = np.nan
            self.robots.set("V", [ev.leave], 0.0)
        pc = np.zeros((B, cap), dtype=bool)
        sc = np.zeros((B, cap), dtype=bool)
        if info["neighbours"]:
            a, s = info["neighbours"]  # a's successor changed, s's predecessor changed
            sc[:, a], pc[:, s] = True, True
        new = np.zeros((B, cap), dtype=bool)
        if ev.kind == "join":  # the new robot has heard from no one yet
            new[:, info["id"]] = True
        self.robots.apply(prog.forget, sc | new, side="succ")
        self.robots.apply(prog.forget, pc | new, side="pred")
        now_v = np.broadcast_to(topo.is_vertex(), (B, cap))
        self.robots.apply(prog.reconfigure, pc, sc, now_v, k=k, why=ev.kind, p=self.pp)
        self._sync_roles()
        entry = {"instant": k, "time": k * self.dt, "what": ev.describe(), **ev.to_dict(),
                 "robots": len(topo.order()), "vertices": list(topo.vertices)}
        # the scenario's event step counts from the formation start; every key that names an
        # instant counts from the start, so the step is given as what it is, a count
        entry["after_formation_start"] = entry.pop("step")
        if info.get("heir") is not None:
            entry["heir"] = int(info["heir"])
        if ev.kind == "join":
            entry["id"] = int(info["id"])
        vu = self.robots.get("vu")
        entry["recount"] = sorted({int(v) for v in topo.vertices if vu[0, v] % 2 == 1})
        self.events_log.append(entry)
        return entry

    def detect_silence(self, k: int) -> None:
        """Neighbours that heard nothing from a robot for ``silence`` instants treat it as
        gone: the ring is repaired around it (a leave, with the handover of a vertex role)."""
        if self.pp.silence <= 0:
            return
        listening = self.topo.alive & ~self.crashed
        sp, ss = self.robots.apply(prog.silent, p=self.pp)
        sp, ss = sp & listening, ss & listening
        if not (sp.any() or ss.any()):
            return
        gone = {}
        for b, i in zip(*np.nonzero(sp)):
            gone.setdefault(int(self.topo.pred[i]), set()).add(int(i))
        for b, i in zip(*np.nonzero(ss)):
            gone.setdefault(int(self.topo.succ[i]), set()).add(int(i))
        for x, by in sorted(gone.items()):
            if x in self.abandoned or not self.topo.alive[x]:
                continue
            ev = Event(k if self.E is None else k - self.E, "leave", leave=x)
            try:
                entry = self.apply_event(ev, k)
            except InputError as e:
                self.abandoned.add(x)
                self.events_log.append({"instant": k, "time": k * self.dt,
                                        "what": f"robot {x} fell silent; not repaired: {e}",
                                        "silent": x, "detected_by": sorted(by),
                                        "crashed": bool(self.crashed[x]), "repaired": False,
                                        **self._fault_instant(x)})
                continue
            entry.update({"what": f"robot {x} silent for {self.pp.silence} instants: "
                                  "removed from the ring", "silent": x,
                          "detected_by": sorted(by), "crashed": bool(self.crashed[x]),
                          "repaired": True, **self._fault_instant(x)})

    def _fault_instant(self, x: int) -> dict:
        """``{"fault_instant": K}`` for a robot that crashed at instant ``K`` (as ``swarm
        --kill`` reports a kill), else nothing."""
        if not self.crashed[x]:
            return {}
        return {"fault_instant": min(k for k, rs in self.crash_at.items() if x in rs)}

    # --- one instant
    def measure(self, k: int) -> None:
        verts = np.asarray(self.topo.vertices)
        nxt = np.roll(verts, -1)
        err = np.linalg.norm(self.Q[:, verts] - self.Q[:, nxt] - self.topo.r_star,
                             axis=-1).max(axis=-1)
        err = np.where(np.isfinite(err), err, np.inf)
        if self.history:
            self.errors.append(err)
        self.last_err = err
        if self.E is not None:
            self.last_bad = np.where(err < self.tol, self.last_bad, k)

    def record(self, k: int) -> None:
        """Keep the frame of instant k, with the ring as it is and whether any chain counts."""
        topo = self.topo
        if self.rec_steps and self.rec_steps[-1] == k:
            return
        now = {"order": topo.order(), "vertices": list(topo.vertices),
               "r_star": topo.r_star.tolist()}
        if not self.topologies or self.topologies[-1] != now:
            self.topologies.append(now)
        pos = self.Q.copy()
        pos[:, ~topo.alive] = np.nan
        self.rec_steps.append(k)
        self.rec_pos.append(pos)
        self.rec_topology.append(len(self.topologies) - 1)
        self.rec_counting.append(bool((self.robots.get("vu")[0, topo.vertices] % 2 == 1).any()))
        if self.observer is not None:  # a live view
            phase = ("estimation" if self.E is None or k < self.E else
                     "re-counting" if self.rec_counting[-1] else "formation")
            self.observer(phase, k, self.dt, pos[0], topology=now, mission=True)

    def formed(self, k: int) -> bool:
        """Whether the mission may end at instant k: nothing left to happen (no event, no
        crash, no undetected crashed robot in the ring), no chain counting, every run within
        tolerance."""
        if not self.stop_when_formed or self.E is None or self.pending:
            return False
        if any(s > k for s in self.crash_at) or not (self.last_err < self.tol).all():
            return False
        if self.pp.silence > 0 and (self.crashed & self.topo.alive).any():
            return False
        if k - int(self.last_bad.max()) < self.settle_window(k):
            return False
        vu = self.robots.get("vu")  # any odd version: a count in progress, or its news
        return not ((vu % 2 == 1) & self.topo.alive[None]).any()

    def settle_window(self, k):
        """Instants every run must have stayed within tolerance before the mission may end at
        instant(s) k: ``SETTLE_FRACTION`` of the time since the last event (or the formation's
        start), at least ``SETTLE_MIN``, so that an error that dips under the tolerance while
        it still swings does not end the run."""
        since = np.asarray(k) - self.settle_from
        return np.maximum(SETTLE_MIN, np.ceil(SETTLE_FRACTION * since))

    def first_settled(self, k_first: int, flags, start_bad):
        """The first instant ``k_first + r`` at which the batch may end, from the kernel's
        per-instant flags (bit 0: within tolerance, bit 1: no count in progress) and each
        run's last instant off tolerance before them; ``None`` if none."""
        K = flags.shape[0]
        ks = k_first + np.arange(K)
        off = np.where((flags & 1) == 0, ks[:, None], -1)
        last_bad = np.maximum(np.maximum.accumulate(off, axis=0), start_bad[None])
        settled = ks - last_bad.max(axis=1) >= self.settle_window(ks)
        calm = ((flags & 2) != 0).all(axis=1)
        hits = np.flatnonzero(settled & calm)
        return int(ks[hits[0]]) if hits.size else None

    def log_finals(self, k: int, done, capped) -> None:
        view = {name: self.robots.get(name) for name in ("count", "last_x", "started", "trigger")}
        chains = {}
        for b, r in zip(*np.nonzero(done | capped)):
            if r not in chains:
                chains[r] = self.chain_of(int(r))
            u, size = chains[r]
            val = view["last_x"][b, r]
            self.estimates.append({
                "run": int(b), "chain": [int(u), int(r)], "robots": int(size),
                "estimate": int(view["count"][b, r]),
                "value": float(val) if np.isfinite(val) else None,
                "started": int(view["started"][b, r]), "stopped": int(k),
                "trigger": str(view["trigger"][b, r]), "forced": bool(capped[b, r])})

    def step(self, k: int) -> bool:
        """Instant k after the measurement: communicate, count, move. Returns False when the
        run ends at this instant (an estimation-only mission whose counts are complete)."""
        topo = self.topo
        ok = topo.alive & ~self.crashed
        if self.pp.safety is not None:  # each robot checks what it is about to fly
            rel, count, closest = nearby(self.Q, topo.alive, self.pp.safety.sensing)
            self.closest = np.minimum(self.closest, closest)
            self.robots.guard(self.Q, rel, count, np.broadcast_to(~ok, (self.B, self.cap)))
        box = self.robots.outbox()
        self.net.send(k, box, ok)
        inbox = self.net.deliver(k, topo.pred, topo.succ, topo.alive)
        listening = np.broadcast_to(ok, (self.B, self.cap))
        done, capped = self.robots.sense(k, inbox, listening)
        if done.any() or capped.any():
            self.log_finals(k, done, capped)
            if self.E is None and not (self.is_v[None] & (self.robots.get("vu") % 2 == 1)).any():
                self.E = self.settle_from = k
                f = self.formation
                self.horizon = k + (f.max_steps if f is not None else 0)
                if f is None:
                    return False
        qp, qs = self.Q[:, topo.pred], self.Q[:, topo.succ]
        if self.p.noise_position:
            qp = qp + self.rng.normal(0.0, self.p.noise_position, qp.shape)
            qs = qs + self.rng.normal(0.0, self.p.noise_position, qs.shape)
        hold = np.broadcast_to(~ok, (self.B, self.cap))
        self.robots.act(self.Q, qp, qs, hold)
        moving = ok[None, :, None]
        self.Q = np.where(moving, laws.move(self.Q, box.v, self.dt), self.Q)
        return True

    def _chunk_end(self, k: int) -> int:
        short = self.E is None or self.stop_when_formed
        ends = [self.horizon, (k // self.rec_every + 1) * self.rec_every,
                k + (FUSED_CHUNK_SHORT if short else FUSED_CHUNK)]
        if self.E is not None and self.pending:
            ends.append(self.E + self.pending[0].step)
        ends += [s for s in self.crash_at if s > k]
        return max(k + 1, min(ends))

    def _fused_chunk(self, k: int, progress) -> tuple[int, bool]:
        """Run the compiled kernel from instant k; returns the instant reached and whether the
        mission ends there (an estimation-only mission whose counts are complete)."""
        from .fused_mission import COUNTS_DONE, E_SET, run_chunk

        may_stop = (self.stop_when_formed and self.E is not None and not self.pending
                    and not any(s > k for s in self.crash_at)
                    and not (self.pp.silence > 0 and (self.crashed & self.topo.alive).any()))
        ignore = np.zeros(self.cap, dtype=bool)
        for x in self.abandoned:
            ignore[[self.topo.pred[x], self.topo.succ[x]]] = True
        k2, code, finals = run_chunk(self, k, self._chunk_end(k), may_stop=may_stop,
                                     ignore=ignore)
        chains = {}  # (the ring does not change within a call)
        for kk, b, r, cnt, val, started, forced, trig in finals:
            if r not in chains:
                chains[r] = self.chain_of(r)
            u, size = chains[r]
            self.estimates.append({"run": b, "chain": [int(u), r], "robots": int(size),
                                   "estimate": cnt, "value": val, "started": started,
                                   "stopped": kk, "trigger": trig, "forced": forced})
        if progress is not None and k2 > k:
            progress(k2 - k)
        f = self.formation
        if code == COUNTS_DONE:
            self.E = self.horizon = k2
            return k2, True
        if code == E_SET:
            self.E = self.settle_from = k2 - 1
            self.horizon = self.E + (f.max_steps if f is not None else 0)
        return k2, False

    def run(self, progress=None) -> int:
        self.observer = getattr(progress, "frame", None)
        k = 0
        fused = isinstance(self.robots, _Fused)
        while True:
            while self.E is not None and self.pending and self.E + self.pending[0].step <= k:
                self.apply_event(self.pending.pop(0), k)
            for r in self.crash_at.get(k, []):
                if self.topo.alive[r]:
                    self.crashed[r] = True
                    self.robots.set("V", [r], 0.0)
            self.detect_silence(k)
            self.measure(k)
            if k % self.rec_every == 0 or k == self.horizon:
                self.record(k)
            if k >= self.horizon or self.formed(k):
                break
            if fused:
                k, end = self._fused_chunk(k, progress)
                if end:
                    break
                continue
            if not self.step(k):
                break
            k += 1
            if progress is not None and k % 256 == 0:
                progress(256)
        self.record(k)
        return k

    def result(self, k: int) -> MissionResult:
        if self.E is None:
            converged = np.full(self.B, -1, dtype=np.int64)
        else:
            converged = np.where(self.last_bad + 1 > k, -1, self.last_bad + 1)
        qf = self.Q.copy()
        qf[:, ~self.topo.alive] = np.nan
        topo = self.topo
        return MissionResult(
            dt=self.dt, steps=int(k), formation_start=self.E, tolerance=self.tol,
            perturbations=self.p, events=self.events_log, estimates=self.estimates,
            max_error=np.stack(self.errors) if self.history else self.last_err[None],
            converged=converged, q=qf, v=self.robots.get("V"),
            record_steps=np.asarray(self.rec_steps), positions=np.stack(self.rec_pos),
            order=topo.order(), vertices=list(topo.vertices), r_star=topo.r_star.copy(),
            initial_order=self.initial_order, initial_vertices=self.initial_vertices,
            topologies=self.topologies, frame_topology=np.asarray(self.rec_topology),
            frame_counting=np.asarray(self.rec_counting),
            gains=None if self.formation is None else law_gains(
                self.pp.law_f, self.pp.alpha_f, self.dt, self.pp.sigma_f, self.pp.beta_f),
            backend=self.backend, strategy=self.pp.strategy, safety=self._safety())

    def _safety(self) -> dict | None:
        """What the safety filter did: the closest any two robots of each run came (the
        final positions included), how many robot-instants it changed a velocity or found
        every constraint out of reach, and how many robots it held up at the end (a jam)."""
        s = self.pp.safety
        if s is None:
            return None
        _, _, closest = nearby(self.Q, self.topo.alive, s.sensing)
        return {"radius": s.radius, "sensing": s.sensing, "margin": s.margin,
                "closest": np.minimum(self.closest, closest).tolist(),
                "acted": int(self.robots.get("acted").sum()),
                "blocked": int(self.robots.get("blocked").sum()),
                "held_up": int((self.robots.get("stuck") > 0).sum())}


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
    stop_when_formed: bool = True,
    per_robot: bool = False,
    backend: str = "auto",
    safety: Safety | None = None,
    progress=None,
) -> MissionResult:
    """Run a mission: every chain estimated (unless ``counts`` are given), then the formation,
    with perturbations and events, every robot on its own program (see the module's doc).

    Parameters
    ----------
    ring, r_star : the initial ring and polygon.
    q0 : array ``(n, 2)`` or ``(B, n, 2)``
        Initial positions; a batch runs ``B`` missions with the same events and independent
        noise and losses.
    estimation : object with ``strategy, alpha, dt, max_steps``
        (``io.scenario.EstimationConfig``); ``max_steps`` caps each estimation round.
    formation : object with ``sigma, alpha, dt, max_steps, tolerance`` or None
        ``None``: stop when the first round of estimates is complete.
    counts : array of int, optional
        Give the vertex robots these chain sizes and skip the first round.
    history : bool
        Keep ``max_error`` of every instant (``False``: only the last; ``converged`` is still
        tracked exactly).
    stop_when_formed : bool
        End the mission at the first instant at which nothing is left to happen (no pending
        event or crash, no chain counting) and every run is within tolerance; ``False``: run
        the formation's ``max_steps``.
    per_robot : bool
        Each robot's program on its own memory, one robot at a time (the same; slower).
    backend : ``"auto"``, ``"numpy"`` or ``"fused"``
        ``fused``: the compiled kernel (``sim.fused_mission``, needs numba): the same program,
        with its own random numbers (without noise and loss, the same result as ``numpy``).
        ``auto``: ``fused`` when numba is installed and the batch has at least
        ``AUTO_FUSED_ROBOTS`` robots or ``AUTO_FUSED_WORK`` robot-steps of formation, else
        ``numpy``.
    safety : ``model.barrier.Safety`` or None
        Every robot filters what it is about to fly (``robot.safety``; beyond the paper).

    Examples
    --------
    >>> from polyformation.io.scenario import EstimationConfig
    >>> ring = Ring.single_chain(10)
    >>> q0 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-1, 1, (9, 2)))
    >>> res = run_mission(ring, [[1, 0], [-1, 0]], q0, estimation=EstimationConfig())
    >>> [(e["chain"], e["estimate"]) for e in res.estimates if e["chain"] == [0, 10]]
    [([0, 10], 10)]
    """
    p = perturbations or Perturbations()
    estimation = estimation or SimpleNamespace(
        strategy=defaults.ESTIMATION_STRATEGY, alpha=defaults.ESTIMATION_ALPHA,
        dt=defaults.ESTIMATION_DT, max_steps=defaults.ESTIMATION_MAX_STEPS)
    q0, evs = _check_start(ring, q0), sorted_events(events)
    if formation is None and evs:
        raise ValueError("events need a formation phase")
    for c in p.crashes:
        if not 0 <= c.robot < ring.n:
            raise InputError(f"crash: robot {c.robot} is not in the ring (0..{ring.n - 1})")
    params = _params(estimation, formation, p, excitation, rule, safety)
    kind = "per_robot" if per_robot else _backend(
        backend, q0.shape[0] * ring.n, getattr(formation, "max_steps", 0), params)
    world = _Mission(ring, r_star, q0, estimation, formation, p, evs, counts, params,
                     kind, record_every, history, stop_when_formed)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        k = world.run(progress)
    return world.result(k)


def _check_start(ring: Ring, q0) -> np.ndarray:
    q0 = np.asarray(q0, dtype=float)
    q0 = q0[None] if q0.ndim == 2 else q0
    if q0.ndim != 3 or q0.shape[1:] != (ring.n, 2):
        raise ValueError(f"initial positions must have shape (n, 2) or (B, n, 2) with n = "
                         f"{ring.n}, got {q0.shape}")
    if not np.all(np.isfinite(q0)):
        raise ValueError("initial positions must be finite")
    return q0
