"""Crazyflies in crazyflow: the paper's experiment, then the limits.

    python benchmarks/bench_crazyflie.py              # everything (about 12 minutes on 2 cores)
    python benchmarks/bench_crazyflie.py --only paper  # one part: paper | dt | noise | scale
    python benchmarks/bench_crazyflie.py --json

- paper: crazyflie-7 with both strategies: counts, final vertex error, tracking, times.
- dt: the estimation's dt shortened at the paper's alpha*dt = 0.1 (the same discrete dynamics,
  so the kinematic counts are the same at every dt); where do real drone dynamics break them?
- noise: motion-capture noise on every sensed position (std in mm), several seeds.
- scale: rings of n drones hovering and flying the formation law; the simulated seconds per
  wall second of the whole loop (physics, setpoints and the robot program), to find the
  largest swarm crazyflow runs at real time here.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.io.scenario import scenario_data
from polyformation.runtime.body import BodyError
from polyformation.runtime.flight import fly


def _scenario(**est):
    data = scenario_data("crazyflie-7")[0]
    data["estimation"] = {**data["estimation"], **est}
    return data


def _row(res, wall):
    s = res.summary()
    return {"counts": [c["estimate"] for c in s["chains"]],
            "right": [c["estimate"] for c in s["chains"]] == [c["robots"] for c in s["chains"]],
            "estimation_steps": s["estimation_steps"],
            "final_vertex_error_cm": round(100 * s["final_vertex_error"], 2),
            "max_tracking_error_cm": round(100 * s["max_tracking_error_m"], 1),
            "min_separation_m": round(s["min_separation_m"], 3),
            "flight_time_s": round(s["flight_time_s"], 1), "wall_s": round(wall, 1)}


def paper():
    rows = []
    for strategy in ("latest", "two-instant"):
        t = time.perf_counter()
        res = fly(_scenario(strategy=strategy), backend="crazyflow")
        rows.append({"strategy": strategy, **_row(res, time.perf_counter() - t)})
        print("paper", rows[-1], flush=True)
    return rows


def _fly(sc, **kw):
    """A crazyflow flight's row; a flight whose counts never came is a row too."""
    t = time.perf_counter()
    try:
        res = fly(sc, backend="crazyflow", **kw)
    except BodyError as e:
        return {"counts": None, "right": False, "error": str(e)}
    return _row(res, time.perf_counter() - t)


def shorter_dt(dts=(1.0, 0.8, 0.7, 0.6, 0.5, 0.3)):
    rows = []
    for strategy in ("latest", "two-instant"):
        for dt in dts:
            sc = _scenario(strategy=strategy, dt=dt, alpha=0.1 / dt)
            kin = fly(sc)
            rows.append({"strategy": strategy, "dt": dt,
                         "kinematic_counts": [c["estimate"] for c in kin.summary()["chains"]],
                         **_fly(sc)})
            print("dt", rows[-1], flush=True)
    return rows


def noise(stds_mm=(0.3, 1.0, 3.0, 10.0), seeds=2):
    rows = []
    for strategy in ("latest", "two-instant"):
        for mm in stds_mm:
            right = 0
            for seed in range(seeds):
                r = _fly(_scenario(strategy=strategy), mocap_noise=mm / 1000, seed=seed)
                right += r["right"]
                print("noise", strategy, mm, seed, r, flush=True)
            rows.append({"strategy": strategy, "noise_mm": mm, "right": right, "runs": seeds})
    return rows


def scale(sizes=(7, 25, 50, 100, 200, 400, 800, 1600), seconds=20.0):
    from polyformation.robot.agent import RobotRing
    from polyformation.runtime.crazyflow_body import CrazyflowBody
    from polyformation.model.ring import Ring

    rows = []
    for n in sizes:
        ring = Ring(n, tuple(range(0, n, max(1, n // 6)))[:6])
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        q0 = np.column_stack([np.cos(ang), np.sin(ang)]) * max(1.5, 0.3 * n / (2 * np.pi))
        t = time.perf_counter()
        body = CrazyflowBody(n)
        build = time.perf_counter() - t
        body.start(q0)
        body.follow(np.tile([0, 0, 0.5], (n, 1)), 2.0, "takeoff")  # compiles the step
        swarm = RobotRing(ring, q0, strategy="latest", alpha=0.1, dt=0.2)
        t = time.perf_counter()
        steps = int(seconds / 0.2)
        for _ in range(steps):
            v = swarm.instant(body.position()[:, :2])
            body.follow(np.column_stack([v, np.zeros(n)]), 0.2, "estimation")
        wall = time.perf_counter() - t
        body.close()
        rows.append({"drones": n, "build_s": round(build, 1),
                     "realtime_factor": round(seconds / wall, 2)})
        print("scale", rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=["paper", "dt", "noise", "scale"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    parts = {"paper": paper, "dt": shorter_dt, "noise": noise, "scale": scale}
    out = {k: f() for k, f in parts.items() if a.only in (None, k)}
    if a.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
