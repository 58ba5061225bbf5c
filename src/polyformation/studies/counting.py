"""How fast and how surely each strategy counts a chain (beyond the paper): Monte Carlo runs of
one chain per size, ideal (``settling``) and under velocity noise, message loss and delay
(``perturbed``). Returns rows; ``benchmarks/bench_counting.py`` prints them and
``docs/beyond-the-paper.md`` quotes them.

Examples
--------
>>> [(r["robots"], r["correct"], r["max_settled_step"]) for r in settling("echo", [2, 9], runs=3)]
[(2, 3, 17), (9, 3, 59)]
"""

from __future__ import annotations

import numpy as np

from ..model.ring import Ring
from ..sim.engine import run_estimation
from .robustness import estimation_point

__all__ = ["settling", "perturbed", "PERTURBATION_GRID", "STEPS_PER_ROBOT_TARGET"]

#: The target of the echo strategy: a settled count within this many steps per robot.
STEPS_PER_ROBOT_TARGET = 10
#: The conditions of the perturbed study (velocity noise in excitations: the excitation is
#: 1 m/s), one at a time and all together.
PERTURBATION_GRID = (
    {"noise_velocity": 0.01}, {"noise_velocity": 0.05},
    {"loss": 0.1}, {"loss": 0.3},
    {"delay": 1}, {"delay": 2}, {"delay": 3},
    {"noise_velocity": 0.05, "loss": 0.3, "delay": 3},
    {"noise_velocity": 0.05, "loss": 0.3, "delay": 3, "noise_position": 1e-3},
)


def settling(strategy: str, sizes, *, runs: int, spread: float = 10.0, seed: int = 0,
             max_steps: int = 200_000) -> list[dict]:
    """``runs`` ideal estimations of one chain of each size (random starts in
    ``[-spread, spread]^2``, the paper's alpha and dt): how many stopped on the right count, on
    a wrong one, or never, and the largest and median ``settled_step`` and stopping step
    (``settled_step``: the first instant from which the rounded estimate is the truth to the
    end of a run twice as long).

    Examples
    --------
    >>> settling("token", [5], runs=2)[0]["max_settled_step"]
    5
    """
    rows = []
    rng = np.random.default_rng(seed)
    for n in sizes:
        ring = Ring.single_chain(int(n))
        q0 = Ring.single_chain_positions(rng.uniform(-spread, spread, (runs, n - 1, 2)))
        with np.errstate(over="ignore", invalid="ignore"):
            est = run_estimation(ring, q0, strategy=strategy, truth=[n, 1], continue_for=1.0,
                                 record_every=None, history=False, max_steps=max_steps)
        stop = est.stopped_step[:, 0]
        settled = est.settled[:, 0]
        stopped = stop >= 0
        right = stopped & (est.estimate[:, 0] == n)
        rows.append({
            "strategy": strategy, "robots": int(n), "runs": runs, "correct": int(right.sum()),
            "wrong": int((stopped & ~right).sum()), "no_stop": int((~stopped).sum()),
            "max_settled_step": int(settled.max()) if (settled >= 0).all() else None,
            "median_settled_step": float(np.median(settled)) if (settled >= 0).all() else None,
            "max_stopped_step": int(stop.max()) if stopped.all() else None,
            "target_steps": STEPS_PER_ROBOT_TARGET * int(n)})
    return rows


def perturbed(strategy: str, robots: int, *, runs: int, grid=PERTURBATION_GRID,
              seed: int = 0) -> list[dict]:
    """``runs`` estimations of one chain of ``robots`` per condition of ``grid``, on the
    mission engine (``robustness.estimation_point``): right, wrong, never, median steps.

    Examples
    --------
    >>> [r["correct"] for r in perturbed("echo", 5, runs=2, grid=[{"loss": 0.3}])]
    [2]
    """
    cap = 20 * robots + 200
    return [estimation_point(strategy, dict(point), runs=runs, robots=robots, cap=cap,
                             seed=seed) for point in grid]
