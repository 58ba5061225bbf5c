"""What a swarm's robots leave behind, read back into results: each robot's log rows, events
and end summary (``runtime.node``), assembled into the ``RunResult`` that ``polyform run``
makes (no fault) or a ``MissionResult`` (kills and joins), with the runtime's counters."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.summary import CORE, summary_of
from .node import LOG_COLUMNS, read_log
from ..sim.engine import first_ok_for_good
from ..sim.formation_phase import law_gains
from ..sim.simulation import record_frames

__all__ = ["SwarmResult", "assemble"]

C = {name: i for i, name in enumerate(LOG_COLUMNS)}


@dataclass
class SwarmResult:
    """What a swarm run produced: ``result`` (``RunResult`` or ``MissionResult``, built from the
    robots' logs) and ``info`` (the runtime's own keys: transport, processes, pids, rounds per
    second, messages, events)."""

    result: object
    info: dict = field(default_factory=dict)
    #: the backend of both phases (``TransportKind.executor``)
    executor: str = "robot-processes"

    def summary(self) -> dict:
        """The result's summary as a ``swarm``'s (``io.summary``): its core keys, each phase
        executed by the robots themselves, then the result's own keys and the runtime's."""
        inner = self.result.summary()
        inner["backend"] = {"estimation": self.executor, "formation": self.executor}
        core = {k: inner.pop(k) for k in CORE if k not in ("kind", "schema")}
        inner.pop("kind"), inner.pop("schema")
        info = dict(self.info)
        core.update((k, info.pop(k)) for k in list(info) if k in core)  # the switch's instant
        return summary_of("swarm", core, **{**inner, **info})

    def save(self, directory, figures: bool = True):
        """The result's files (as ``polyform run`` writes them), with ``summary.json`` holding
        the swarm's keys too, and each robot's own record in ``robots.json``."""
        from ..io.files import atomic_write_bytes

        written = self.result.save(directory, figures=figures)
        d = Path(directory)
        atomic_write_bytes(d / "summary.json",
                           (json.dumps(self.summary(), indent=2) + "\n").encode())
        robots = d / "robots.json"
        atomic_write_bytes(robots, (json.dumps(getattr(self, "logs", {}), indent=1,
                                               default=str) + "\n").encode())
        return [*written, robots]



def assemble(sc, ring, r_star, checks, logs: dict, L, transport: dict, pids: list,
             threads: int, t0: float) -> SwarmResult:
    """The ``SwarmResult`` of a swarm whose robots left ``logs`` (``_gather``), run by
    launcher or ground station ``L`` (its phase switch ``K``, faults and reports) since
    wall-clock ``t0``: ``polyform run``'s ``RunResult`` without faults, else a mission's.

    Examples
    --------
    >>> assemble(sc, ring, r_star, checks, logs, L, {}, [], 7, 0.0)  # doctest: +SKIP
    """
    if not L.faults:
        result = _plain_result(sc, ring, r_star, checks, logs, L.K)
    else:
        result = _mission_result(sc, ring, r_star, logs, L)
    info = {"transport": transport, "processes": len(pids), "threads": threads, "pids": pids,
            **_counters(logs), "events": _events(L, logs, result), "switch_instant": L.K,
            "estimation_steps": L.K, "wall_s": time.time() - t0}
    out = SwarmResult(result, info, executor=L.kind.executor)
    out.logs = {i: {"events": g["events"], "end": g["end"]} for i, g in logs.items()}
    return out


# --- what the robots left
def _gather(log_dir: Path, ids) -> dict:
    """Every robot's log rows, events and end summary."""
    out = {}
    for rid in ids:
        log = log_dir / f"robot-{rid}.log"
        rows = read_log(log) if log.exists() else np.zeros((0, len(LOG_COLUMNS)))
        ev_path = log_dir / f"robot-{rid}.events.jsonl"
        events = ([json.loads(ln) for ln in ev_path.read_text().splitlines() if ln.strip()]
                  if ev_path.exists() else [])
        end_path = log_dir / f"robot-{rid}.json"
        end = json.loads(end_path.read_text()) if end_path.exists() else None
        out[rid] = {"rows": rows, "events": events, "end": end}
    return out


def _plain_result(sc, ring, r_star, checks, logs, K: int):
    """The ``RunResult`` of a swarm without faults, as ``polyform run`` makes it."""
    from ..sim.simulation import result_from_instants

    n, m = ring.n, ring.m
    rows = [logs[i]["rows"] for i in range(n)]
    T = min(len(r) for r in rows)
    Q = np.stack([r[:T, [C["qx"], C["qy"]]] for r in rows], axis=1)
    V = np.stack([r[:T, [C["vx"], C["vy"]]] for r in rows], axis=1)
    est_of = [ring.estimator_of(i) for i in range(m)]
    value = np.stack([rows[s][:K + 1, C["value"]] for s in est_of], axis=1)
    ratio = np.stack([rows[s][:K + 1, C["ratio"]] for s in est_of], axis=1)
    estimate = np.array([int(rows[s][K, C["count"]]) for s in est_of])
    stopped = np.full(m, -1)
    for c, s in enumerate(est_of):
        first = [ev for ev in logs[s]["events"] if ev.get("what") == "count"]
        if first and not first[0]["forced"]:
            stopped[c] = first[0]["instant"]
    return result_from_instants(sc, ring, r_star, checks, Q, V, value, ratio, estimate,
                                stopped, K)


def _counters(logs) -> dict:
    sent = received = 0
    dropped: dict[str, int] = {}
    lat, lat_n, lat_max = 0.0, 0, 0.0
    starts, ends, instants, cpu = [], [], [], []
    late = asked = 0
    for rid, g in logs.items():
        end = g["end"]
        if end is None:
            continue
        sent += end["sent"]
        late += end.get("late", 0)
        asked += end.get("asked", 0)
        if end.get("cpu_per_instant_us") is not None:
            cpu.append(end["cpu_per_instant_us"])
        received += end["received"]
        for reason, c in end["dropped"].items():
            dropped[reason] = dropped.get(reason, 0) + c
        if end["latency_mean_s"] is not None:
            lat += end["latency_mean_s"] * end["received"]
            lat_n += end["received"]
            lat_max = max(lat_max, end["latency_max_s"])
        if end["loop_start"] is not None:
            starts.append(end["loop_start"])
            ends.append(end["loop_end"])
            instants.append(end["instant"] - end.get("loop_start_instant", 0))
    # from the instant every robot had done its first (before it they wait for the last to
    # start) to the last one's end
    wall = (max(ends) - max(starts)) if starts else None
    return {"messages_sent": sent, "messages_received": received,
            "messages_dropped": dict(sorted(dropped.items())),
            "latency_mean_ms": 1e3 * lat / lat_n if lat_n else None,
            "latency_max_ms": 1e3 * lat_max if lat_n else None,
            "rounds_per_s": min(instants) / wall if wall else None,
            "stale_inputs": late, "messages_asked_again": asked,
            "cpu_per_instant_us": (float(np.median(cpu)) if cpu else None),
            "run_wall_s": wall}



def _ring_order(anchor: int, succ: dict, vertex: dict):
    """Ring order from the anchor by successor pointers, and its vertex robots (``None`` if the
    pointers do not close a ring, as for an instant in the middle of a repair)."""
    order, j = [anchor], succ.get(anchor)
    while j is not None and j != anchor and len(order) <= len(succ):
        order.append(j)
        j = succ.get(j)
    if j != anchor:
        return None
    return order, [r for r in order if vertex.get(r)]


def _topology_at(rows_at: dict):
    """Order and vertex robots from one instant's rows (robot id -> row)."""
    anchors = [r for r, row in rows_at.items() if row[C["anchor"]] > 0]
    if len(anchors) != 1:
        return None
    succ = {r: int(row[C["succ"]]) for r, row in rows_at.items()}
    vertex = {r: bool(row[C["vertex"]]) for r, row in rows_at.items()}
    return _ring_order(anchors[0], succ, vertex)


def _mission_result(sc, ring, r_star, logs, L):
    """A ``MissionResult`` of a swarm with faults, from instant 0 (the formation starts at
    the switch, ``K``), as the mission engine gives one."""
    from ..model.perturb import Perturbations
    from ..sim.mission import MissionResult

    K, f = L.K, sc.formation
    ids = sorted(logs)
    cap = max(ids) + 1
    end = max(int(g["rows"][-1, C["step"]]) for g in logs.values() if len(g["rows"]))
    T = end + 1
    Q = np.full((T, cap, 2), np.nan)
    V = np.full((T, cap, 2), np.nan)
    at: list[dict] = [dict() for _ in range(T)]
    for rid, g in logs.items():
        rows = g["rows"]
        idx = rows[:, C["step"]].astype(int)
        Q[idx, rid] = rows[:, [C["qx"], C["qy"]]]
        V[idx, rid] = rows[:, [C["vx"], C["vy"]]]
        for t, row in zip(idx, rows):
            at[t][rid] = row
    err = np.full(T, np.inf)
    topo, order, verts = None, list(range(ring.n)), list(ring.vertices)
    r_star_list = np.asarray(r_star, dtype=float).tolist()
    topologies, topology_at, counting = [], np.zeros(T, dtype=np.int64), np.zeros(T, dtype=bool)
    for t in range(T):
        sig = tuple(sorted((r, int(row[C["succ"]]), int(row[C["vertex"]]), int(row[C["anchor"]]))
                           for r, row in at[t].items()))
        if sig != topo:
            topo = sig
            got = _topology_at(at[t])
            if got is not None:
                order, verts = got
        now = {"order": [int(r) for r in order], "vertices": [int(v) for v in verts],
               "r_star": r_star_list}
        if not topologies or topologies[-1] != now:
            topologies.append(now)
        topology_at[t] = len(topologies) - 1
        counting[t] = any(int(at[t][v][C["vu"]]) % 2 == 1 for v in verts if v in at[t])
        if t >= K and len(verts) == ring.m and all(v in at[t] for v in verts):
            vq = Q[t, verts]
            err[t] = np.linalg.norm(vq - np.roll(vq, -1, axis=0) - r_star, axis=-1).max()
    every = max(1, (K + f.max_steps) // 1500)
    frames = record_frames(every, T - 1)
    estimates = _estimates(logs)
    events = _mission_events(L, logs, f.dt)
    conv = first_ok_for_good(err < f.tolerance)
    return MissionResult(
        dt=float(f.dt), steps=T - 1, formation_start=K, tolerance=float(f.tolerance),
        perturbations=Perturbations(), events=events, estimates=estimates,
        max_error=err[:, None], converged=np.asarray(conv).reshape(1), q=Q[-1][None],
        v=V[-1][None], record_steps=frames, positions=Q[frames][:, None], order=order,
        vertices=verts, r_star=np.asarray(r_star), initial_order=list(range(ring.n)),
        initial_vertices=list(ring.vertices), name=sc.name, stable=True,
        topologies=topologies, frame_topology=topology_at[frames],
        frame_counting=counting[frames],
        gains=law_gains(f.law, f.alpha, f.dt, f.sigma, getattr(f, "beta", None) or 0.0),
        backend=L.kind.executor,
        strategy=sc.estimation.strategy)


def _estimates(logs) -> list[dict]:
    """Every count a vertex robot made, as the mission engine lists them (instants from the
    start)."""
    out = []
    for rid, g in sorted(logs.items()):
        for ev in g["events"]:
            if ev.get("what") != "count":
                continue
            k = ev["instant"]
            start, size = _chain_of(logs, rid, k)
            later = ev.get("phase", 0) == 1
            out.append({"run": 0, "chain": [start, rid], "robots": size,
                        "estimate": ev["estimate"], "value": ev["value"],
                        "started": ev["started"], "stopped": k, "trigger": ev["trigger"],
                        "forced": ev["forced"], "phase": "formation" if later else "estimation"})
    return sorted(out, key=lambda e: (e["phase"] == "formation", e["stopped"]))


def _row(logs, rid: int, k: int):
    """Robot ``rid``'s log row of instant ``k`` (its last one if it has none then)."""
    rows = logs.get(rid, {}).get("rows")
    if rows is None or not len(rows):
        return None
    t = int(k - rows[0, C["step"]])
    if 0 <= t < len(rows) and rows[t, C["step"]] == k:
        return rows[t]
    return rows[-1]


def _chain_of(logs, rid: int, k: int) -> tuple[int, int | None]:
    """The vertex robot that starts the chain ending at ``rid`` at instant ``k``, and the
    chain's size, walking the predecessors in the logs (``(-1, None)`` if they do not lead to
    a vertex robot)."""
    j, size = rid, 0
    while size <= len(logs):
        row = _row(logs, j, k)
        if row is None:
            return -1, None
        j = int(row[C["pred"]])
        size += 1
        prow = _row(logs, j, k)
        if prow is None:
            return -1, None
        if prow[C["vertex"]] > 0:
            return j, size
    return -1, None


def _mission_events(L, logs, dt: float) -> list[dict]:
    """The kills and joins as mission events (instants from the start): ``fault_instant`` is
    the instant the kill took effect (the victim took no part in it), ``instant`` when its
    neighbours repaired the ring (the same instant in lockstep)."""
    out = []
    joins = iter(L.join_ids)
    how = "SIGKILL" if L.kind.processes else "its thread stopped"
    for x in L.faults:
        if x.kind in ("kill", "freeze", "gone"):
            kill = (L.frozen if x.kind == "freeze" else L.killed).get(x.robot, {})
            seen = [r for r in L.reports if r["kind"] == "fault" and r["value"] == x.robot]
            fault = kill.get("seen_instant", x.step)
            k = min([r["instant"] for r in seen], default=fault)
            out.append({"instant": int(k), "time": k * dt,
                        "what": {"kill": f"robot {x.robot} killed ({how})",
                                 "freeze": f"robot {x.robot} frozen (SIGSTOP)",
                                 "gone": f"robot {x.robot} gone"}[x.kind], "leave": x.robot,
                        "fault_instant": int(fault),
                        "detected_by": sorted(r["robot"] for r in seen),
                        "detected_instants": sorted(r["instant"] for r in seen),
                        "detected_after_ms": sorted(round(1e3 * (r["t"] - kill["t"]), 3)
                                                    for r in seen if kill) or None})
        else:
            rid = next(joins)
            mine = [e for e in logs.get(rid, {}).get("events", []) if e.get("what") == "joined"]
            k = mine[0]["instant"] if mine else x.step
            taken = [{"by": r, "instant": e["instant"]} for r, g in logs.items()
                     for e in g["events"] if e.get("what") == "join" and e.get("robot") == rid]
            out.append({"instant": int(k), "time": k * dt,
                        "what": f"robot {rid} joined behind robot {x.robot}",
                        "join": {"after": x.robot}, "id": rid, "taken_by": taken})
    return sorted(out, key=lambda e: e["instant"])


def _events(L, logs, result) -> list[dict]:
    """The swarm's ``events`` key: each kill and join with the instants its neighbours
    detected it and the formation was back within tolerance."""
    if not L.faults:
        return []
    rec = {r["instant"]: r for r in result.recovery()}
    out = []
    for ev in result.events:
        r = rec.get(ev["instant"], {})
        out.append({**ev, "recovered_instant": r.get("recovered_instant"),
                    "recovery_time_s": r.get("recovery_time")})
    return out


