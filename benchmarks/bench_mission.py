"""The mission engine (perturbations and events) on its NumPy and compiled backends, measured in
one run, with the ratio per step.

    python benchmarks/bench_mission.py [--batch 200] [--quick] [--json FILE]

Cases: ``polyform bench --mission``'s batch of hexagon-120 missions under noise and loss
(estimation and formation), plus the robustness study's batch of 200 runs of a chain of 10
robots under 30 % loss, and the hexagon with a robot leaving and another joining (one run).
Every case is warmed up (numba compiles then), then timed in turns, three rounds; the figure is
the median.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.io.scenario import EstimationConfig, load_scenario
from polyformation.model.perturb import Perturbations
from polyformation.model.ring import Ring
from polyformation.sim.mission import run_mission
from polyformation.studies.bench import measure_all, mission_cases


def chain_batch(backend):
    ring = Ring.single_chain(10)
    q0 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-10, 10, (200, 9, 2)))
    res = run_mission(ring, [[1.0, 0.0], [-1.0, 0.0]], q0,
                      estimation=EstimationConfig(max_steps=20000, stale_messages="alternate"),
                      perturbations=Perturbations(loss=0.3), history=False,
                      record_every=20000, backend=backend)
    return res.steps, 200 * 10


def join_leave(backend):
    sc = load_scenario("hexagon-120")
    events = [{"step": 16000, "leave": 30},
              {"step": 28000, "join": {"after": 70, "position": [0.0, 0.0]}}]
    form = sc.formation.model_copy(update={"max_steps": 40000})
    res = run_mission(sc.ring(), sc.desired_r_star(), sc.initial_positions(),
                      estimation=sc.estimation, formation=form, events=events, backend=backend)
    return res.steps, 120


def timed(case, backend, repeats):
    case(backend)  # warm-up
    times, steps, robots = [], 0, 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps, robots = case(backend)
        times.append(time.perf_counter() - t0)
    return steps, robots, float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args()
    rows = measure_all(mission_cases(quick=args.quick, batch=args.batch), repeats=args.repeats)
    base = {r["phase"]: r["robot_steps_per_s"] for r in rows if r["backend"] == "mission-numpy"}
    print(f"{'case':<44} {'engine':<14} {'robot-steps/s':>14} {'vs numpy':>9}")
    for r in rows:
        print(f"{'hexagon-120 x ' + str(r['batch']) + ', ' + r['phase']:<44} {r['engine']:<14} "
              f"{r['robot_steps_per_s']:>14.3g} {r['robot_steps_per_s'] / base[r['phase']]:>8.2f}x")
    for name, case in (("chain of 10 x 200, loss 0.3 (robustness)", chain_batch),
                       ("hexagon-120, a leave and a join (1 run)", join_leave)):
        out = {}
        for backend in ("numpy", "fused"):
            steps, robots, t = timed(case, backend, 1 if args.quick else args.repeats)
            out[backend] = robots * steps / t
            rows.append({"backend": f"mission-{backend}", "case": name, "steps": steps,
                         "seconds": t, "robot_steps_per_s": out[backend]})
            print(f"{name:<44} {'mission-' + backend:<14} {out[backend]:>14.3g} "
                  f"{out[backend] / out['numpy']:>8.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
