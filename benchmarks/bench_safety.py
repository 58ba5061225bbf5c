"""The per-robot safety filter (``model.barrier``, compiled) against the centralized all-pairs
QP of the Robotarium's ``create_si_barrier_certificate_with_boundary`` (one QP over every
robot's velocity, a constraint per pair and per wall, solved with CVXOPT), on the same
commands in the same run.

    pip install cvxopt                      # the centralized QP's solver (the Robotarium's)
    python benchmarks/bench_safety.py       # 7, 120 and 1,000 robots
    python benchmarks/bench_safety.py --json

Robots stand at random in a square sized for a few others within each one's sensing
radius (about three, measured), every one commanded at up to 2 m/s (speed limit 1 m/s). A
step of the filter is every robot's own problem (``safe_velocity``: the robots it senses,
the arena, the limit), given what each senses; a step of the centralized QP is the
Robotarium's formulation (barrier gain 100, ``h^3``, the walls, then scaled to the limit).
At 1,000 robots the all-pairs QP has half a million constraints; there it is given only the
pairs within the sensing radius (``--all-pairs`` to insist). Prints the median seconds a
step, microseconds a robot-step, and the ratio.

Then the filter where missions run it (``--mission``, on by default; ``--no-mission`` to skip):
the compiled mission kernel (``backend="fused"``, which also finds each robot's neighbours,
all pairs, as the NumPy backend does) forming the same ring from the same dense start with
and without the filter, and the NumPy backend with it; the median microseconds a robot-step
of each and what the filter adds on the compiled path.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.model import barrier
from polyformation.robot.jit import compile_step

R, DT, VMAX = 0.15, 0.05, 1.0
SENSE = barrier.sensing_radius(R, VMAX, DT)


def _scene(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    side = float(np.sqrt(n * np.pi * SENSE ** 2 / 4.0)) + 2 * R  # ~4 robots within sensing
    q = []
    while len(q) < n:
        p = rng.uniform(R, side - R, 2)
        if not q or np.min(np.linalg.norm(np.asarray(q) - p, axis=1)) >= R:
            q.append(p)
    q = np.asarray(q)
    u = rng.uniform(-2.0, 2.0, (n, 2))
    return q, u, np.array([0.0, side, 0.0, side])


def _neighbours(q):
    """Who senses whom: CSR lists of the relative positions within ``SENSE``."""
    d = q[None, :, :] - q[:, None, :]
    dist = np.linalg.norm(d, axis=-1)
    near = (dist <= SENSE) & ~np.eye(len(q), dtype=bool)
    start = np.concatenate([[0], np.cumsum(near.sum(axis=1))]).astype(np.int64)
    return start, np.ascontiguousarray(d[near]), near


def _filter_all():
    import numba

    safe = compile_step(barrier.safe_velocity)

    @numba.njit(cache=True)
    def run(q, u, start, rel, arena, out):
        n = q.shape[0]
        A = np.empty((64, 2))
        b = np.empty(64)
        acted = 0
        for i in range(n):
            r = rel[start[i]:start[i + 1]]
            x, y, a, _ = safe(u[i, 0], u[i, 1], r, r.shape[0], R, DT, VMAX, q[i, 0], q[i, 1],
                              arena, R, A, b)
            out[i, 0], out[i, 1] = x, y
            acted += a
        return acted

    return run


def _centralized(q, u, arena, pairs, solvers):
    """The Robotarium's single-integrator barrier certificate with boundary, over ``pairs``."""
    from cvxopt import matrix, sparse, spmatrix

    n = len(q)
    gamma = 100.0
    rows, cols, vals, h = [], [], [], []
    for c, (i, j) in enumerate(pairs):
        e = q[i] - q[j]
        hij = e @ e - R ** 2
        rows += [c, c, c, c]
        cols += [2 * i, 2 * i + 1, 2 * j, 2 * j + 1]
        vals += [-2 * e[0], -2 * e[1], 2 * e[0], 2 * e[1]]
        h.append(gamma * hij ** 3)
    m = len(pairs)
    x0, x1, y0, y1 = arena
    for i in range(n):  # the walls, as the Robotarium writes them
        for k, (col, sign, dist) in enumerate(((2 * i, 1.0, x1 - R - q[i, 0]),
                                               (2 * i, -1.0, q[i, 0] - x0 - R),
                                               (2 * i + 1, 1.0, y1 - R - q[i, 1]),
                                               (2 * i + 1, -1.0, q[i, 1] - y0 - R))):
            rows.append(m + 4 * i + k)
            cols.append(col)
            vals.append(sign)
            h.append(0.4 * gamma * dist ** 3)
    G = spmatrix([float(v) for v in vals], [int(r) for r in rows], [int(c) for c in cols],
                 (m + 4 * n, 2 * n))
    P = sparse(spmatrix(2.0, range(2 * n), range(2 * n)))
    f = matrix(-2.0 * u.reshape(-1))
    sol = solvers.qp(P, f, G, matrix([float(x) for x in h]))
    v = np.asarray(sol["x"]).reshape(n, 2)
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.minimum(1.0, VMAX / np.maximum(speed, 1e-300))


def _median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def measure(n: int, repeats: int, all_pairs: bool) -> dict:
    from cvxopt import solvers

    solvers.options["show_progress"] = False
    q, u, arena = _scene(n)
    start, rel, near = _neighbours(q)
    run = _filter_all()
    out = np.empty_like(u)
    run(q, u, start, rel, arena, out)  # compile (or load) first
    t_filter = _median_time(lambda: run(q, u, start, rel, arena, out), repeats * 20)
    ii, jj = np.triu_indices(n, 1)
    every = all_pairs or n <= 200
    pairs = list(zip(ii, jj)) if every else [(i, j) for i, j in zip(ii, jj) if near[i, j]]
    t_qp = _median_time(lambda: _centralized(q, u, arena, pairs, solvers), repeats)
    return {"robots": n, "neighbours_mean": float(near.sum(axis=1).mean()),
            "filter_s": t_filter, "filter_us_per_robot": 1e6 * t_filter / n,
            "qp_s": t_qp, "qp_pairs": "all" if every else "within sensing", "qp_constraints":
            len(pairs) + 4 * n, "ratio": t_qp / t_filter}


def _mission_case(n: int):
    """A ring of ``n`` robots (four vertex robots, a square of side about the start's) from
    a dense start of the bench's scene, commanded at up to 2 m/s of formation law."""
    from polyformation.model.ring import Ring, r_star_from_polygon
    from polyformation.model.shapes import shape_polygon

    q, _, arena = _scene(n)
    ring = Ring(n, tuple(int(x) for x in np.linspace(0, n, 4, endpoint=False)))
    r_star = r_star_from_polygon(shape_polygon("regular:4", 0.35 * float(arena[1])))
    return ring, r_star, q - arena[1] / 2


def measure_mission(n: int, steps: int, repeats: int) -> dict:
    from polyformation.io.scenario import FormationConfig
    from polyformation.model.perturb import Perturbations
    from polyformation.sim.mission import run_mission

    ring, r_star, q0 = _mission_case(n)
    form = FormationConfig(alpha=2.0, dt=DT, max_steps=steps)
    safety = barrier.Safety(R, SENSE)

    def run(backend, with_filter):
        return run_mission(ring, r_star, q0, formation=form, counts=ring.chain_sizes,
                           perturbations=Perturbations(max_speed=VMAX), backend=backend,
                           safety=safety if with_filter else None, record_every=steps,
                           history=False, stop_when_formed=False)

    out = {"robots": n, "steps": steps}
    for name, backend, on, reps in (("fused_bare", "fused", False, repeats),
                                    ("fused_filter", "fused", True, repeats),
                                    ("numpy_filter", "numpy", True, max(1, repeats // 2))):
        res = run(backend, on)  # compile (or load) first
        out[name + "_us"] = 1e6 * _median_time(lambda: run(backend, on), reps) / (n * steps)
        if on:
            out[name + "_acted"] = res.safety["acted"]
            out[name + "_closest"] = res.safety["closest"][0]
    out["filter_added_us"] = out["fused_filter_us"] - out["fused_bare_us"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, nargs="*", default=[7, 120, 1000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--all-pairs", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--mission", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--steps", type=int, default=200, help="instants of each mission")
    a = ap.parse_args()
    rows = [measure(n, a.repeats, a.all_pairs) for n in a.robots]
    missions = [measure_mission(n, a.steps, a.repeats) for n in a.robots] if a.mission else []
    if a.json:
        print(json.dumps({"filter": rows, "mission": missions}, indent=1))
        return
    print(f"{'robots':>7} {'sensed':>7} {'filter/step':>12} {'us/robot':>9} "
          f"{'QP/step':>10} {'QP pairs':>15} {'ratio':>8}")
    for r in rows:
        print(f"{r['robots']:>7} {r['neighbours_mean']:>7.1f} {r['filter_s'] * 1e3:>10.3f}ms "
              f"{r['filter_us_per_robot']:>9.2f} {r['qp_s'] * 1e3:>8.1f}ms "
              f"{r['qp_pairs']:>15} {r['ratio']:>7.0f}x")
    if missions:
        print(f"\nmission, us a robot-step ({a.steps} instants from a dense start):")
        print(f"{'robots':>7} {'fused':>8} {'+filter':>8} {'added':>8} {'numpy+filter':>13} "
              f"{'acted':>7} {'closest':>8}")
    for m in missions:
        print(f"{m['robots']:>7} {m['fused_bare_us']:>8.3f} {m['fused_filter_us']:>8.3f} "
              f"{m['filter_added_us']:>8.3f} {m['numpy_filter_us']:>13.3f} "
              f"{m['fused_filter_acted']:>7} {m['fused_filter_closest']:>8.3f}")


if __name__ == "__main__":
    main()
