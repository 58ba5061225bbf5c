"""The fast formation law against the paper's, under a speed limit, in one run.

    python benchmarks/bench_fast_law.py            # hexagon-120, then other shapes and sizes
    python benchmarks/bench_fast_law.py --quick    # hexagon-120 only
    python benchmarks/bench_fast_law.py --json

For each scenario (true counts, the formation only, dt = 0.05 s, speed limit 1 m/s): the steps
until every vertex pair stays within 1e-3 m, against the travel-time bound (the largest distance
between a robot's start and its place in the final polygon, divided by the speed limit: no law
can finish sooner), and the peak excursion (largest distance of a robot from the start's
centroid) against twice the larger of the start's and the target's radius.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.io.scenario import BUILTIN, load_scenario
from polyformation.sim.simulation import run_scenario
from polyformation.studies.compare import final_places


def measure(data: dict, law: str, vmax: float, max_steps: int) -> dict:
    form = {k: v for k, v in data.get("formation", {}).items() if k not in ("alpha", "beta")}
    if law == "paper":
        form["alpha"] = data.get("formation", {}).get("alpha", 0.5)
    form.update(law=law, dt=0.05, tolerance=1e-3, max_steps=max_steps)
    d = {**data, "formation": form, "perturbations": {"max_speed": vmax}}
    sc = load_scenario(d)
    q0 = sc.initial_positions()
    c0 = q0.mean(axis=0)
    places = final_places(sc)
    radius = max(np.linalg.norm(q0 - c0, axis=1).max(), np.linalg.norm(places - c0, axis=1).max())
    bound = float(np.linalg.norm(q0 - places, axis=1).max() / vmax)
    t = time.perf_counter()
    res = run_scenario(d, skip_estimation=True, record_every=1)
    wall = time.perf_counter() - t
    s = res.summary()
    pos = res.positions[:, 0]
    peak = float(np.nanmax(np.linalg.norm(pos - c0, axis=-1)))
    conv = s["formation_converged_step"]
    return {"scenario": sc.name, "robots": sc.robots, "law": law,
            "converged_step": conv, "converged_time_s": None if conv is None else conv * 0.05,
            "bound_time_s": round(bound, 2),
            "time_over_bound": None if conv is None else round(conv * 0.05 / bound, 2),
            "peak_excursion_m": round(peak, 2), "radius_m": round(float(radius), 2),
            "excursion_over_radius": round(peak / radius, 3),
            "final_vertex_error": s["final_vertex_error"], "wall_s": round(wall, 1)}


def shapes(quick: bool):
    yield dict(BUILTIN["hexagon-120"])
    if quick:
        return
    for shape, n, radius in (("regular:3", 60, 6.0), ("regular:5", 100, 8.0),
                             ("star:5", 100, 8.0), ("regular:8", 200, 12.0),
                             ("regular:6", 500, 25.0), ("regular:6", 1000, 40.0)):
        yield {"name": f"{shape}-{n}", "robots": n, "vertices": "auto", "shape": shape,
               "radius": radius, "initial": {"seed": 1, "spread": radius / 2}}
    # unequal chains: vertex robots placed by hand
    yield {"name": "unequal-5", "robots": 40, "vertices": [0, 3, 10, 11, 25],
           "polygon": [[0, 0], [6, -1], [8, 3], [5, 7], [-1, 5]],
           "initial": {"seed": 2, "spread": 5.0}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--max-speed", type=float, default=1.0)
    a = ap.parse_args()
    rows = []
    for data in shapes(a.quick):
        fast = measure(data, "fast", a.max_speed, 20000)
        rows.append(fast)
        print(json.dumps(fast), flush=True)
        if data["robots"] <= 200:
            paper = measure(data, "paper", a.max_speed, 40000)
            rows.append(paper)
            if paper["converged_step"] and fast["converged_step"]:
                paper["paper_over_fast_steps"] = round(paper["converged_step"]
                                                       / fast["converged_step"], 1)
            print(json.dumps(paper), flush=True)
    if a.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
