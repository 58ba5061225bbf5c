"""The cascade law against the fast law and the travel-time bound, from random starts, with
every robot's safety filter on.

    python benchmarks/bench_cascade.py                  # rings of 60 to 500 robots
    python benchmarks/bench_cascade.py --quick          # 60 and 120 robots only
    python benchmarks/bench_cascade.py --no-filter --json

Each case draws its robots uniformly at random in a square, at least 0.3 m apart (so the
safety radius, 0.25 m, holds at the start), on a ring whose polygon is a regular one, a star or
a random convex polygon with unequal chains (its vertex robots placed at random). The
formation runs from the true counts on the kinematic integrator (dt = 0.05 s, speed limit
1 m/s). For each run: the steps until every vertex pair stays within 1e-3 m, over the
travel-time bound (the largest distance between a robot's start and its place in the final
polygon, over the speed limit: no law can finish sooner; both laws end on the same polygon),
the steps until every robot is within 1e-3 m of its place, the closest pair over every
instant (the filter's record) and the excursion (the largest distance of a robot from the
start's centroid, over the start's and the target's larger radius).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.io.scenario import load_scenario
from polyformation.sim.simulation import run_scenario
from polyformation.studies.compare import final_places

RADIUS, VMAX, DT, GAP = 0.25, 1.0, 0.05, 0.3


def start(rng, n: int, half: float) -> np.ndarray:
    """``n`` points uniform in ``[-half, half]^2``, each at least ``GAP`` from the others."""
    q = np.empty((0, 2))
    while len(q) < n:
        p = rng.uniform(-half, half, 2)
        if not len(q) or np.hypot(*(q - p).T).min() >= GAP:
            q = np.vstack([q, p])
    return q


def cases(quick: bool):
    for n in ((60, 120) if quick else (60, 120, 250, 500)):
        half = 0.45 * np.sqrt(n)  # about 5 robots a square metre
        yield {"robots": n, "shape": "regular:6", "radius": 1.4 * half, "seed": n}
        yield {"robots": n, "shape": "star:5", "radius": 1.6 * half, "seed": n + 1}
        yield {"robots": n, "shape": "random", "radius": 1.4 * half, "seed": n + 2}


def scenario(case: dict, law: str, safety: bool, max_steps: int) -> dict:
    rng = np.random.default_rng(case["seed"])
    n, r = case["robots"], case["radius"]
    q0 = start(rng, n, r / 1.4)
    data = {"name": f"{case['shape']}-{n}", "robots": n,
            "formation": {"law": law, "dt": DT, "tolerance": 1e-3, "max_steps": max_steps},
            "initial": {"positions": q0.tolist()}, "perturbations": {"max_speed": VMAX}}
    if case["shape"] == "random":  # a convex polygon, vertex robots at random: unequal chains
        m = 5
        ang = np.sort(rng.uniform(0, 2 * np.pi, m))
        data["polygon"] = (r * np.c_[np.cos(ang), np.sin(ang)]).tolist()
        data["vertices"] = sorted(rng.choice(n, m, replace=False).tolist())
    else:
        data.update(vertices="auto", shape=case["shape"], radius=r)
    if safety:
        data["safety"] = {"radius": RADIUS}
    return data


def one(case: dict, law: str, safety: bool, max_steps: int) -> dict:
    data = scenario(case, law, safety, max_steps)
    sc = load_scenario(data)
    q0, places = sc.initial_positions(), final_places(sc)
    bound = float(np.linalg.norm(q0 - places, axis=1).max() / VMAX)
    c0 = q0.mean(axis=0)
    extent = max(np.linalg.norm(q0 - c0, axis=1).max(), np.linalg.norm(places - c0, axis=1).max())
    t = time.perf_counter()
    res = run_scenario(data, skip_estimation=True, record_every=1)
    wall = time.perf_counter() - t
    s = res.summary()
    pos = res.positions[:, 0]
    off = np.linalg.norm(pos - places, axis=-1).max(axis=-1)
    late = np.flatnonzero(~(off < 1e-3))
    placed = int(late[-1]) + 1 if late.size else 0
    conv = s["formation_converged_step"]
    row = {"case": sc.name, "robots": sc.robots, "chains": sc.ring().chain_sizes.tolist(),
           "law": law, "filter": safety, "bound_s": round(bound, 2),
           "converged_step": conv,
           "time_over_bound": None if conv is None else round(conv * DT / bound, 3),
           "all_placed_over_bound": (round(placed * DT / bound, 3)
                                     if placed < pos.shape[0] - 1 else None),
           "excursion_over_extent": round(float(
               np.nanmax(np.linalg.norm(pos - c0, axis=-1)) / extent), 3),
           "final_vertex_error": s["final_vertex_error"], "wall_s": round(wall, 1)}
    if safety:
        row.update(closest_m=s["safety"]["closest"], acted=s["safety"]["acted"],
                   blocked=s["safety"]["blocked"], held_up=s["safety"]["held_up"])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-filter", action="store_true")
    ap.add_argument("--law", action="append", help="cascade and/or fast (default both)")
    ap.add_argument("--max-steps", type=int, default=6000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for case in cases(a.quick):
        for law in a.law or ["cascade", "fast"]:
            row = one(case, law, not a.no_filter, a.max_steps)
            rows.append(row)
            print(json.dumps(row), flush=True)
    for law in a.law or ["cascade", "fast"]:
        x = [r["time_over_bound"] for r in rows if r["law"] == law]
        done = [v for v in x if v is not None]
        print(json.dumps({"law": law, "runs": len(x), "formed": len(done),
                          "time_over_bound_max": max(done) if done else None,
                          "time_over_bound_median": float(np.median(done)) if done else None,
                          "closest_m": min((r.get("closest_m", np.inf) for r in rows
                                            if r["law"] == law), default=None)}), flush=True)
    if a.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
