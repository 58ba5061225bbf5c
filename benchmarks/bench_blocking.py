"""The two details behind the fused kernels' speed, measured (docs/performance.md).

    python benchmarks/bench_blocking.py

1. The inner loop (the midpoint law and the move over one coordinate's buffers, from
   ``polyformation.model.laws``) with signed and with unsigned indices and bounds known only at run
   time, as in the kernels, on a buffer of 1024 robots that stays in the L1 cache: updates
   per second.
2. The formation kernel on a ring of 1e6 robots with chunks of about 900, 2000 and 4000
   robots (``fused.formation_steps(..., block=...)``): robot-steps per second.

Each figure is the best of 7 runs taken in turns, so the ratios compare like with like.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit, uint64

from polyformation.model import laws
from polyformation.sim import fused

mid = njit(inline="always")(laws.midpoint_law)
move = njit(inline="always")(laws.move)


@njit
def line_signed(q, v, s, qo, vo, lo, hi, reps, alpha, dt):
    for _ in range(reps):
        for i in range(lo, hi):
            vo[i] = mid(q[i], q[i - 1], q[i + 1], s[i - 1], s[i + 1], alpha)
            qo[i] = move(q[i], v[i], dt)


@njit
def line_unsigned(q, v, s, qo, vo, lo, hi, reps, alpha, dt):
    one = uint64(1)
    for _ in range(reps):
        for i in range(uint64(lo), uint64(hi)):
            vo[i] = mid(q[i], q[i - one], q[i + one], s[i - one], s[i + one], alpha)
            qo[i] = move(q[i], v[i], dt)


def best_in_turns(runs: dict, rounds: int = 7) -> dict:
    times = {k: [] for k in runs}
    for f in runs.values():
        f()  # warm-up and compilation
    for _ in range(rounds):
        for k, f in runs.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    return {k: min(t) for k, t in times.items()}


def main() -> None:
    n, reps = 1024, 20_000
    arrs = [np.random.default_rng(i).random(n) for i in range(5)]
    # the bounds are run-time values, as in the kernels (a block's valid stretch shrinks)
    t = best_in_turns({name: (lambda f=f: f(*arrs, 1, n - 1, reps, 0.5, 0.05))
                       for name, f in (("signed", line_signed), ("unsigned", line_unsigned))})
    for name, sec in t.items():
        print(f"inner loop, {name} indices, buffer of {n}: {(n - 2) * reps / sec:.3g} updates/s")

    n, steps, m = 1_000_000, 128, 6
    s_idx = np.array([i * n // m for i in range(m)])
    c = {"s_idx": s_idx, "movers": s_idx[1:], "anchor": 0, "lstar": np.zeros((2, m - 1)),
         "r_star": np.zeros((m, 2)), "alpha": 0.5, "dt": 0.05, "sigma": 1}
    st = {k: np.random.default_rng(7).normal(size=(1, 2, n)) for k in ("q", "v", "vo")}
    blocks = {f"chunks of {size} robots": (size, 64) for size in (896, 1984, 4032)}
    t = best_in_turns({name: (lambda b=b: fused.formation_steps(st, c, steps, False, block=b))
                       for name, b in blocks.items()})
    for name, sec in t.items():
        print(f"formation, n = 1e6, {name}, blocks of 64 steps: {n * steps / sec:.3g} "
              "robot-steps/s")


if __name__ == "__main__":
    main()
