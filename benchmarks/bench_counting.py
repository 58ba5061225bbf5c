"""How fast and how surely the counting strategies count one chain, in one run.

    python benchmarks/bench_counting.py            # every size 2..50, 1,000 runs each
    python benchmarks/bench_counting.py --quick    # a few sizes, 100 runs each
    python benchmarks/bench_counting.py --json

1. Ideal (the engine): for each strategy and chain size, ``runs`` random starts; how many
   stopped on the right count, on a wrong one or never, and the largest ``settled_step``
   (the first instant from which the rounded estimate is the truth, over a run twice as long
   as the stop) against the target of 10 n steps. The paper's ``latest`` estimator on a few
   sizes for comparison (fewer runs: it needs hundreds of times the steps).
2. Under real conditions (the mission engine): velocity noise of 1 % and 5 % of the
   excitation, message loss of 0.1 and 0.3, a constant delay of 1 to 3 steps (the robots are
   not told), and all of them together; per point ``runs`` runs of a chain of 10 and of 50.
"""

from __future__ import annotations

import argparse
import json
import time

from polyformation.studies.counting import perturbed, settling


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few sizes, 100 runs")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    runs = 100 if args.quick else 1000
    sizes = [2, 5, 10, 20, 50] if args.quick else list(range(2, 51))
    out = {"runs": runs, "ideal": [], "perturbed": [], "seconds": {}}
    for strategy, which, n_runs in (("echo", sizes, runs), ("token", sizes, runs),
                                    ("latest", [5, 10, 20] if args.quick else [5, 10, 20, 50],
                                     20)):
        t = time.perf_counter()
        out["ideal"] += settling(strategy, which, runs=n_runs)
        out["seconds"][f"ideal {strategy}"] = round(time.perf_counter() - t, 1)
    for strategy in ("echo", "token"):
        for robots in (10, 50):
            t = time.perf_counter()
            out["perturbed"] += [{**r, "robots": robots} for r in
                                 perturbed(strategy, robots, runs=runs)]
            out["seconds"][f"perturbed {strategy} {robots}"] = round(time.perf_counter() - t, 1)
    if args.json:
        print(json.dumps(out))
        return
    print("ideal: runs per size (latest: 20), settled step against the target of 10 n")
    print(f"{'strategy':>8} {'robots':>6} {'right':>6} {'wrong':>5} {'never':>5} "
          f"{'settled (max)':>13} {'10 n':>6}")
    for r in out["ideal"]:
        print(f"{r['strategy']:>8} {r['robots']:>6} {r['correct']:>6} {r['wrong']:>5} "
              f"{r['no_stop']:>5} {str(r['max_settled_step']):>13} {r['target_steps']:>6}")
    print(f"\nunder real conditions: {runs} runs per point")
    print(f"{'strategy':>8} {'robots':>6} {'condition':<44} {'right':>6} {'wrong':>5} "
          f"{'never':>5} {'median steps':>12}")
    for r in out["perturbed"]:
        cond = ", ".join(f"{k} {r[k]:g}" for k in ("noise_velocity", "noise_position", "loss",
                                                   "delay") if r.get(k))
        print(f"{r['strategy']:>8} {r['robots']:>6} {cond:<44} {r['correct']:>6} "
              f"{r['wrong']:>5} {r['no_stop']:>5} {str(r['median_steps']):>12}")
    print("\nseconds: " + ", ".join(f"{k} {v}" for k, v in out["seconds"].items()))


if __name__ == "__main__":
    main()
