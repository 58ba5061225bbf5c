"""Throughput and memory of the backends: robot-steps per second and peak memory.

``measure_all(cases)`` times configurations in turns (median of ``repeats`` after a warm-up)
with recording and history off, so the memory it reports is the engine's working set;
``measure(...)`` times one.
``default_cases(quick)`` is the grid that ``polyform bench`` and ``benchmarks/bench_engines.py``
run.

Examples
--------
>>> row = measure("numpy", "formation", 1, robots=200, batch=1, steps=20, repeats=1)
>>> sorted(row)[:3]
['backend', 'batch', 'law']
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np

from ..model.estimators import STRATEGIES, StopRule
from ..model.formation_laws import FORMATION_LAWS
from ..model.ring import Ring
from ..robot.agent import RobotRing
from ..sim.engine import run_estimation
from ..sim.formation_phase import run_formation

__all__ = ["measure", "measure_all", "runs_made", "default_cases", "mission_cases",
           "state_bytes"]

_NEVER = StopRule(min_window=2**62)  # the estimation phase then runs exactly max_steps


def _ring(n: int) -> Ring:
    m = 6 if n >= 12 else 3
    return Ring(n, tuple(int(i * n // m) for i in range(m)))


def state_bytes(robots: int, batch: int) -> int:
    """Bytes of the state a step needs: positions, velocities, previous velocities (float64).

    Examples
    --------
    >>> state_bytes(1000, 1)
    48000
    """
    return 3 * robots * batch * 2 * 8


def _python_steps(phase, sigma, ring, q0, steps):
    strategy = "latest" if sigma == 1 else "two-instant"
    swarm = RobotRing(ring, q0, strategy=strategy, alpha=0.5, dt=0.01)
    if phase == "estimation":
        for _ in range(steps):
            swarm.step_estimation()
    else:
        r_star = np.zeros((ring.m, 2))
        swarm.start_formation(r_star, ring.chain_sizes)
        for _ in range(steps):
            swarm.step_formation(sigma, 0.5, 0.01)


#: The perturbations of the mission rows: velocity noise of 0.1 % of the excitation, 10 %
#: message loss (lost values taken with the excitation's alternating sign).
MISSION_PERTURBATIONS = {"noise_velocity": 1e-3, "loss": 0.1, "seed": 0}


def _mission_runner(engine: str, phase: str, sigma: int, robots: int, batch: int, steps: int,
                    law: str = "paper", strategy: str | None = None):
    """A batch of hexagon-shaped missions under noise and loss: the estimation (every chain
    counted with ``strategy``, the rule never stopping, so exactly ``steps`` instants; a
    strategy that counts by events runs until every chain is counted, at most ``steps``
    instants, and the runner returns how many it ran) or the formation under ``law`` (counts
    given; a law with its own best gains gets them), on the mission engine's NumPy or fused
    backend."""
    from ..io.scenario import EstimationConfig, FormationConfig
    from ..model.perturb import Perturbations
    from ..model.ring import r_star_from_polygon
    from ..model.shapes import shape_polygon
    from ..sim.mission import run_mission

    ring = _ring(robots)
    q0 = np.random.default_rng(0).uniform(-6, 6, (batch, robots, 2))
    r_star = r_star_from_polygon(shape_polygon(f"regular:{ring.m}", 5.0))
    strategy = strategy or ("latest" if sigma == 1 else "two-instant")
    est = EstimationConfig(strategy=strategy, alpha=0.5, dt=0.01, max_steps=steps,
                           stale_messages="alternate")
    the_law = FORMATION_LAWS.get(law)
    alpha, beta = (0.5 if sigma == 1 else 0.05), None
    if the_law.best_gains is not None:
        delta, beta = the_law.best_gains(int(ring.chain_sizes.max()))
        alpha = delta / 0.05
    form = FormationConfig(sigma=sigma, alpha=alpha, dt=0.05, max_steps=steps, law=law,
                           beta=beta)
    p = Perturbations(**MISSION_PERTURBATIONS)
    backend = engine.split("-", 1)[1]
    counting = phase == "estimation"

    events = counting and STRATEGIES.get(strategy).events

    def once():
        res = run_mission(ring, r_star, q0, estimation=est, formation=None if counting else form,
                          counts=None if counting else ring.chain_sizes, perturbations=p,
                          rule=_NEVER if counting and not events else None, history=False,
                          record_every=10**12, stop_when_formed=False, backend=backend)
        return res.steps if events else None

    return once


def _runner(engine: str, phase: str, sigma: int, robots: int, batch: int, steps: int,
            law: str = "paper", strategy: str | None = None):
    """One run of a case, ready to time: a function of no arguments."""
    if engine.startswith("mission-"):
        return _mission_runner(engine, phase, sigma, robots, batch, steps, law, strategy)
    ring = _ring(robots)
    shape = (robots, 2) if batch == 1 else (batch, robots, 2)
    q0 = np.random.default_rng(0).uniform(-10, 10, shape)
    r_star = np.zeros((ring.m, 2))

    def once():
        if engine == "python":
            _python_steps(phase, sigma, ring, q0, steps)
        elif phase == "estimation":
            run_estimation(ring, q0, strategy="latest" if sigma == 1 else "two-instant",
                           alpha=0.5, dt=0.01, max_steps=steps, rule=_NEVER,
                           record_every=None, history=False, engine=engine)
        else:
            run_formation(ring, r_star, ring.chain_sizes, q0, sigma=sigma, alpha=0.5,
                          dt=0.01 if sigma == 2 else 0.05, max_steps=steps, record_every=None,
                          history=False, engine=engine)

    return once


def measure_all(cases, repeats: int = 3, progress=None) -> list[dict]:
    """One row per case ``(engine, phase, sigma, robots, batch, steps)``: ``robot_steps_per_s``
    (median of ``repeats``) and ``peak_mem_bytes`` (tracemalloc peak of one run).

    The cases are timed in turns (every case once, then every case again, ...), after a
    warm-up of each (which includes numba's compilation), so that a machine that slows down
    or speeds up for a while shifts every case alike and the ratios between cases hold.
    ``progress(k)`` is called with the number of runs done since the last call.

    Examples
    --------
    >>> rows = measure_all([("numpy", "formation", 1, 200, 1, 10),
    ...                     ("numpy", "formation", 1, 400, 1, 10)], repeats=1)
    >>> [r["robots"] for r in rows]
    [200, 400]
    """
    cases = [tuple(c) for c in cases]
    runs = [_runner(*c) for c in cases]
    tick = progress or (lambda k: None)
    for case, once in zip(cases, runs):
        if case[0] != "python":
            once()  # warm-up (and compilation for the fused engine)
        tick(1)
    times = [[] for _ in cases]
    ran = [None] * len(cases)  # the steps a run that stops on its own ran
    for _ in range(repeats):
        for j, (t, once) in enumerate(zip(times, runs)):
            start = time.perf_counter()
            ran[j] = once()
            t.append(time.perf_counter() - start)
            tick(1)
    rows = []
    for case, once, t, made in zip(cases, runs, times, ran):
        engine, phase, sigma, robots, batch, steps = case[:6]
        steps = steps if made is None else int(made)
        law, strategy = _law_and_strategy(case)
        tracemalloc.start()
        once()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        tick(1)
        rows.append({"backend": engine, "phase": phase, "sigma": sigma, "robots": robots,
                     "batch": batch, "steps": steps,
                     "robot_steps_per_s": robots * batch * steps / float(np.median(t)),
                     "peak_mem_bytes": int(peak), "state_bytes": state_bytes(robots, batch),
                     "law": law, "strategy": strategy})
    return rows


def _law_and_strategy(case) -> tuple[str, str]:
    """A case's formation law and counting strategy (its 7th and 8th items; by default the
    paper's law and the strategy of its sigma)."""
    sigma = case[2]
    law = case[6] if len(case) > 6 else "paper"
    strategy = case[7] if len(case) > 7 and case[7] else (
        "latest" if sigma == 1 else "two-instant")
    return law, strategy


def runs_made(cases, repeats: int = 3) -> int:
    """How many runs ``measure_all(cases, repeats)`` makes (and reports to ``progress``): a
    warm-up, ``repeats`` timed runs and one traced for memory per case.

    Examples
    --------
    >>> runs_made([("numpy", "formation", 1, 200, 1, 10)] * 4)
    20
    """
    return len(cases) * (repeats + 2)


def measure(engine: str, phase: str, sigma: int, robots: int, batch: int, steps: int,
            repeats: int = 3) -> dict:
    """One case on its own: the row ``measure_all`` gives for it.

    Examples
    --------
    >>> measure("python", "estimation", 1, robots=30, batch=1, steps=5, repeats=1)["backend"]
    'python'
    """
    return measure_all([(engine, phase, sigma, robots, batch, steps)], repeats)[0]


def mission_cases(quick: bool = False, batch: int | None = None,
                  engines=("mission-fused", "mission-numpy")):
    """The mission engine's rows: a batch of ``batch`` (default 200; 20 with ``quick``)
    hexagon-120 missions under noise and loss on each backend, with the same number of steps
    on both so that the ratio is per step: the estimation under every counting strategy (one
    that counts by events runs until its counts are made, at most ``steps``; its row gives
    the steps run) and the formation under every registered law (on the kernel, every law
    that sends velocities). A row is
    ``(engine, phase, sigma, robots, batch, steps, law, strategy)``.

    Examples
    --------
    >>> [c[1] + ":" + (c[6] if c[1] == "formation" else c[7])
    ...  for c in mission_cases(quick=True, engines=("mission-numpy",))]
    ['estimation:latest', 'estimation:two-instant', 'estimation:two-instant-as-printed', \
'estimation:echo', 'estimation:token', 'formation:paper', 'formation:fast', \
'formation:cascade']
    """
    b = batch or (20 if quick else 200)
    steps = max(3, int((2e5 if quick else 5e6) / (b * 120)))
    cases = []
    for eng in engines:
        cases += [(eng, "estimation", s.sigma, 120, b, 100 * steps if s.events else steps,
                   "paper", s.name) for s in STRATEGIES]
        cases += [(eng, "formation", 1, 120, b, steps, law.name, "latest")
                  for law in FORMATION_LAWS]
    return cases


def default_cases(quick: bool = False, robots=None, engines=("fused", "numpy", "python"),
                  batch: int | None = None):
    """The benchmark grid: ``(engine, phase, sigma, robots, batch, steps)``: each run does
    a fixed amount of work (robot-steps) per engine, in at most 300,000 steps (3,000 with
    ``quick``, which also does a tenth of the work). The batch rows run ``batch`` rings of
    120 robots (default 1000; 100 with ``quick``).

    Examples
    --------
    >>> len(default_cases(quick=True, engines=("numpy",))) > 0
    True
    """
    sizes = robots or ([1_000, 100_000] if quick else [1_000, 100_000, 1_000_000])
    work = {"fused": 3e8, "numpy": 4e6, "python": 3e4}  # robot-steps per timed run
    cap = 300_000  # steps: an estimation step costs its bookkeeping however small the ring
    if quick:
        work = {k: v / 10 for k, v in work.items()}
        cap = 3_000
    cases = []
    for phase in ("estimation", "formation"):
        for sigma in (1, 2):
            for eng in engines:
                for n in sizes:
                    if eng == "python" and n > 1_000:
                        continue
                    cases.append((eng, phase, sigma, n, 1,
                                  max(3, min(cap, int(work[eng] / n)))))
                if eng != "python" and (robots is None or batch is not None):
                    b, n = (100, 120) if quick else (1000, 120)
                    b = batch or b
                    cases.append((eng, phase, sigma, n, b,
                                  max(3, min(cap, int(work[eng] / (b * n))))))
    return cases
