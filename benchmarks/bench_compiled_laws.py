"""The phase engine's formation for a law without a hand-fused kernel (the fast law): its own
functions compiled (``sim.fused_laws``) against the NumPy stepper, in one run.

    python benchmarks/bench_compiled_laws.py           # a ring of 1e5, a batch of 1000 x 120
    python benchmarks/bench_compiled_laws.py --json

Each case is timed in turns (compiled, NumPy, compiled, ...), ``--repeats`` times after a
warm-up (numba's compile), without history or records; it prints robot-steps per second (the
median) and the ratio.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.model.ring import Ring
from polyformation.sim.formation_phase import run_formation

CASES = [(100_000, 1, 200), (120, 1000, 200)]  # (robots a ring, rings, steps)


def _ring(n: int) -> Ring:
    return Ring(n, tuple(range(0, n, n // 6))[:6])


def measure(n: int, batch: int, steps: int, repeats: int) -> dict:
    ring = _ring(n)
    q0 = np.random.default_rng(0).uniform(-10, 10, (batch, n, 2) if batch > 1 else (n, 2))

    def once(engine: str) -> float:
        t = time.perf_counter()
        run_formation(ring, np.zeros((ring.m, 2)), ring.chain_sizes, q0, law="fast", alpha=2.0,
                      beta=0.5, dt=0.05, max_steps=steps, record_every=None, history=False,
                      engine=engine)
        return time.perf_counter() - t

    once("fused")
    once("numpy")
    times = {"fused": [], "numpy": []}
    for _ in range(repeats):
        for engine in times:
            times[engine].append(once(engine))
    rate = {e: n * batch * steps / float(np.median(t)) for e, t in times.items()}
    return {"robots": n, "batch": batch, "steps": steps, "fused": rate["fused"],
            "numpy": rate["numpy"], "ratio": rate["fused"] / rate["numpy"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [measure(*c, args.repeats) for c in CASES]
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'robots':>8} {'batch':>6} {'steps':>6} {'compiled':>12} {'numpy':>12} {'ratio':>7}")
    for r in rows:
        print(f"{r['robots']:>8} {r['batch']:>6} {r['steps']:>6} {r['fused']:>12.3g} "
              f"{r['numpy']:>12.3g} {r['ratio']:>6.1f}x")


if __name__ == "__main__":
    main()
