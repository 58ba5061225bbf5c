"""Engine throughput and memory, the numbers behind docs/performance.md.

    python benchmarks/bench_engines.py [--quick] [--json FILE]

Runs the same grid as `polyform bench`: robot-steps per second for each engine (fused numba
kernel, NumPy reference, per-robot Python loop for small rings), both phases and both sigma,
n in {1e3, 1e5, 1e6} and a batch of 1000 runs of 120 robots, all in one process so that ratios
compare like with like: every case is warmed up, then the cases are timed in turns (each once,
then each again, three times), so a machine whose speed drifts shifts all of them alike. Each
figure is the median of the three. Peak memory is tracemalloc's peak for a run with recording
off.
"""

from __future__ import annotations

import argparse
import json
import sys

from polyformation.cli import bench_table
from polyformation.studies.bench import default_cases, measure_all, runs_made


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args()
    cases = default_cases(quick=args.quick)
    done = [0]

    def progress(k):
        done[0] += k
        print(f"\r  {done[0]} of {runs_made(cases)} runs", end="", file=sys.stderr,
              flush=True)

    rows = measure_all(cases, repeats=3, progress=progress)
    print(file=sys.stderr)
    print(bench_table(rows))
    fused = {(r["phase"], r["sigma"], r["batch"]): r for r in rows
             if r["backend"] == "fused" and r["robots"] in (120, 1_000_000)}
    for phase in ("estimation", "formation"):
        for sigma in (1, 2):
            big, batch = fused.get((phase, sigma, 1)), fused.get((phase, sigma, 1000))
            if big and batch:
                print(f"{phase} sigma={sigma}: batch 1000x120 / n=1e6 per robot-step rate = "
                      f"{batch['robot_steps_per_s'] / big['robot_steps_per_s']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
