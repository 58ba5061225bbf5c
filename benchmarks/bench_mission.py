"""Cost of one mission step (the engine behind perturbations and events), median of repeats.

    python benchmarks/bench_mission.py [--repeats 3]

Cases: the hexagon of 120 robots as one run (counts given, 4000 formation steps), and the
robustness study's batch of 200 runs of an 11-robot chain (1000 estimation steps).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from polyformation.io.scenario import EstimationConfig, load_scenario
from polyformation.model.perturb import Perturbations
from polyformation.model.ring import Ring
from polyformation.sim.mission import run_mission


def hexagon():
    sc = load_scenario("hexagon-120")
    ring = sc.ring()
    form = sc.formation.model_copy(update={"max_steps": 4000})
    res = run_mission(ring, sc.desired_r_star(), sc.initial_positions(), estimation=sc.estimation,
                      formation=form, counts=ring.chain_sizes,
                      perturbations=Perturbations(noise_position=1e-6))
    return res.steps, 1


def chain_batch():
    ring = Ring.single_chain(10)
    q0 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-10, 10, (200, 9, 2)))
    res = run_mission(ring, [[1.0, 0.0], [-1.0, 0.0]], q0,
                      estimation=EstimationConfig(max_steps=1000),
                      perturbations=Perturbations(loss=0.5), history=False)
    return res.steps, 200


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"{'case':<28} {'steps':>6} {'median ms/step':>15} {'robot-steps/s':>14}")
    for name, robots, case in (("hexagon-120, 1 run", 120, hexagon),
                               ("chain of 10, batch 200", 11, chain_batch)):
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            steps, batch = case()
            times.append(time.perf_counter() - t0)
        t = float(np.median(times))
        print(f"{name:<28} {steps:>6} {1e3 * t / steps:>15.3f} "
              f"{robots * batch * steps / t:>14.3g}")


if __name__ == "__main__":
    main()
