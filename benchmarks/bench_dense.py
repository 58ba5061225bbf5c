"""Dense random starts with the safety filter: does every run keep the radius, and form?

    python benchmarks/bench_dense.py                 # 100 starts of 60 robots, both laws
    python benchmarks/bench_dense.py --starts 10 --robots 60 --law fast --json

Each start puts the robots uniformly at random in a square, at least ``--gap`` apart (so the
radius holds at the start), on a ring whose hexagon is ``--radius`` across; the formation runs
from the true counts (the kinematic integrator, dt = 0.05 s, speed limit 1 m/s) with every
robot's safety filter at radius 0.25 m. For each run: the closest pair over every instant
(the filter's own record, the final positions included), whether it formed (every vertex pair
within 1e-3 m), the robot-instants the filter acted and found no safe velocity, the robots it
held up at the end (a jam), and the
formation time over the travel-time bound (the largest distance between a robot's start and
its place in the final polygon, over the speed limit). The figures printed are the worst
closest pair, how many formed, how many were blocked at some instant or jammed at the end, how
many did neither but did not form, and the median, 90th percentile and largest time over
bound.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.io.scenario import load_scenario
from polyformation.sim.simulation import run_scenario
from polyformation.studies.compare import final_places

RADIUS, VMAX, DT = 0.25, 1.0, 0.05


def dense_start(rng, n: int, gap: float, half: float) -> np.ndarray:
    """``n`` points uniform in the square ``[-half, half]^2``, each at least ``gap`` from the
    others (drawn one by one, a draw too close is drawn again)."""
    q: list = []
    while len(q) < n:
        p = rng.uniform(-half, half, 2)
        if all(np.hypot(*(p - o)) >= gap for o in q):
            q.append(p)
    return np.array(q)


def one(seed: int, robots: int, law: str, gap: float, half: float, radius: float,
        max_steps: int) -> dict:
    q0 = dense_start(np.random.default_rng(seed), robots, gap, half)
    form = {"law": law, "dt": DT, "tolerance": 1e-3, "max_steps": max_steps}
    if law == "paper":
        form["alpha"] = 0.5 / DT * 0.1  # alpha dt = 0.05 (stable for chains of 10)
    data = {"name": f"dense-{robots}-{seed}", "robots": robots, "vertices": "auto",
            "shape": "regular:6", "radius": radius, "formation": form,
            "initial": {"positions": q0.tolist()},
            "perturbations": {"max_speed": VMAX}, "safety": {"radius": RADIUS}}
    sc = load_scenario(data)
    bound = float(np.linalg.norm(q0 - final_places(sc), axis=1).max() / VMAX)
    res = run_scenario(data, skip_estimation=True, record_every=10**9)
    s = res.summary()
    conv = s["formation_converged_step"]
    return {"seed": seed, "closest_m": s["safety"]["closest"], "formed": conv is not None,
            "acted": s["safety"]["acted"], "blocked": s["safety"]["blocked"],
            "held_up": s["safety"]["held_up"],
            "time_over_bound": None if conv is None else conv * DT / bound,
            "bound_s": bound, "final_vertex_error": s["final_vertex_error"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--robots", type=int, default=60)
    ap.add_argument("--law", action="append", help="fast and/or paper (default both)")
    ap.add_argument("--gap", type=float, default=0.3, help="least distance at the start [m]")
    ap.add_argument("--half", type=float, default=2.0, help="the start square's half side [m]")
    ap.add_argument("--radius", type=float, default=4.0, help="the hexagon's radius [m]")
    ap.add_argument("--max-steps", type=int, default=3000, help="the formation's steps "
                    "(the bound is 8 to 11 s, 160 to 220 steps)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = []
    for law in a.law or ["fast", "paper"]:
        t0 = time.perf_counter()
        runs = [one(s, a.robots, law, a.gap, a.half, a.radius, a.max_steps)
                for s in range(a.starts)]
        ratios = np.array([r["time_over_bound"] for r in runs if r["formed"]])
        row = {"law": law, "robots": a.robots, "starts": a.starts,
               "closest_m": min(r["closest_m"] for r in runs),
               "formed": sum(r["formed"] for r in runs),
               "blocked_runs": sum(r["blocked"] > 0 for r in runs),
               "held_up_runs": sum(r["held_up"] > 0 for r in runs),
               "not_formed_and_not_reported": sum(
                   not r["formed"] and r["blocked"] == 0 and r["held_up"] == 0 for r in runs),
               "time_over_bound": None if not ratios.size else {
                   "median": round(float(np.median(ratios)), 2),
                   "p90": round(float(np.percentile(ratios, 90)), 2),
                   "max": round(float(ratios.max()), 2)},
               "wall_s": round(time.perf_counter() - t0, 1)}
        out.append({**row, "runs": runs} if a.json else row)
        print(json.dumps(row), flush=True)
    if a.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
