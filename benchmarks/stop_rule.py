"""Measure the online stopping rule: how often it stops on a wrong integer, and how late it stops
compared with the instant the rounded estimate became right for good.

    python benchmarks/stop_rule.py [--seeds 50] [--spreads 0.5,10,100]

Each chain size runs as one chain of a ring holding every size at once, for every seed in one
batch; the run continues as long again after the last stop so that settling can be judged.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from polyformation.model.ring import Ring
from polyformation.model.stability import estimation_spectral_radius
from polyformation.sim.engine import run_estimation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--spreads", default="0.5,10,100")
    ap.add_argument("--alpha", type=float, default=0.5)
    ap.add_argument("--dt", type=float, default=0.01)
    args = ap.parse_args()
    delta = args.alpha * args.dt
    print(f"alpha = {args.alpha}, dt = {args.dt}, {args.seeds} seeds per size and spread")
    print(f"{'strategy':<12} {'sizes':>7} {'spread':>6} {'runs':>6} {'wrong':>5} "
          f"{'no stop':>7} {'median stop/settle':>18} {'max stop [s]':>12} {'time [s]':>8}")
    for strategy, sigma in (("latest", 1), ("two-instant", 2)):
        top = 40
        while estimation_spectral_radius(top - 1, delta, sigma) >= 1.0:
            top -= 1
        if sigma == 2:
            top = min(top, 28)  # the last stable sizes need ~1e5 steps; see the slow tests
        sizes = np.arange(2, top + 1)
        ring = Ring.from_chain_sizes(sizes)
        for spread in (float(s) for s in args.spreads.split(",")):
            q0 = np.stack([np.random.default_rng(s).uniform(-spread, spread, (ring.n, 2))
                           for s in range(args.seeds)])
            t0 = time.perf_counter()
            est = run_estimation(ring, q0, strategy=strategy, alpha=args.alpha, dt=args.dt,
                                 continue_for=1.0, record_every=None, history=False,
                                 truth=sizes)
            elapsed = time.perf_counter() - t0
            truth = np.broadcast_to(sizes, est.estimate.shape)
            wrong = int((est.estimate != truth).sum())
            nostop = int((est.stopped_step < 0).sum())
            settled = est.settled
            ok = (est.stopped_step >= 0) & (settled > 0)
            ratio = np.median(est.stopped_step[ok] / settled[ok])
            print(f"{strategy:<12} {f'2..{top}':>7} {spread:>6g} {truth.size:>6} {wrong:>5} "
                  f"{nostop:>7} {ratio:>18.2f} {est.stopped_step.max() * args.dt:>12.1f} "
                  f"{elapsed:>8.1f}")


if __name__ == "__main__":
    main()
