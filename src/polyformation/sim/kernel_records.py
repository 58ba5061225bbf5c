"""The records the compiled kernels take: tuples of arrays and numbers, named (numba reads a
``NamedTuple`` as it is, and each kernel unpacks the ones it takes in its first lines).

The mission kernel (``sim.fused_mission``): ``Memory`` (positions and the robots' memory),
``Wires`` (the messages on the way), ``Rings`` (each run's ring), ``Settings`` (constants and
the stopping rule's windows) and ``Logs`` (what the kernel writes for the engine). The phase
engine's estimation with the rule in the kernel (``sim.fused_rule``): ``RingState``,
``Stepping``, ``RuleConstants``, ``RuleTables`` and ``RuleBooks``.

Examples
--------
>>> Settings(fp=1.0, ip=2, windows=3).ip
2
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Memory", "Wires", "Rings", "Settings", "Logs", "RingState", "Stepping",
           "RuleConstants", "RuleTables", "RuleBooks"]


class Memory(NamedTuple):
    """Every run's positions ``(B, cap, 2)`` and its robots' memory (``fused_robot._pack``:
    integers, floats, vectors, booleans)."""
    Q: np.ndarray
    st_i: np.ndarray
    st_f: np.ndarray
    st_v: np.ndarray
    st_b: np.ndarray


class Wires(NamedTuple):
    """The messages on the way (velocities, versions) and which slots hold one."""
    net_v: np.ndarray
    net_i: np.ndarray
    h_ok: np.ndarray


class Rings(NamedTuple):
    """Each run's ring: neighbours, who is in it, who crashed, the vertex robots (of the ring
    now; of any run), the offsets ``r*``."""
    pred: np.ndarray
    succ: np.ndarray
    alive: np.ndarray
    crashed: np.ndarray
    verts: np.ndarray
    vlist: np.ndarray
    r_star: np.ndarray


class Settings(NamedTuple):
    """The mission kernel's float and integer constants (``fused_mission._params``) and the
    stopping rule's windows."""
    fp: np.ndarray
    ip: np.ndarray
    windows: np.ndarray


class Logs(NamedTuple):
    """What the mission kernel writes for the engine: the errors, the formed instants, the
    error's state, the rounds ended, the runs to leave alone, the instants that end a call,
    each run's closest pair so far (the safety filter's)."""
    errs: np.ndarray
    formed: np.ndarray
    last_bad: np.ndarray
    last_err: np.ndarray
    fin_i: np.ndarray
    fin_f: np.ndarray
    nfin: np.ndarray
    ignore: np.ndarray
    marks: np.ndarray
    closest: np.ndarray


class RingState(NamedTuple):
    """The phase engine's rings in the kernel's layout: positions, velocities, the velocities
    of the instant before."""
    q: np.ndarray
    v: np.ndarray
    vo: np.ndarray


class Stepping(NamedTuple):
    """How the estimation steps the rings: sigma, the gain, dt, the steps, and the special
    robots' places and kinds (``fused.estimation_specials``)."""
    sigma: int
    alpha: float
    dt: float
    steps: int
    loc: np.ndarray
    ent: np.ndarray
    kind: np.ndarray
    idx: np.ndarray
    exc: np.ndarray


class RuleConstants(NamedTuple):
    """The count's formula (strategy code, ``alpha dt`` and its constants) and the stopping
    rule's (band, shortest window, settling, whether the phase has ended)."""
    strategy: int
    delta: float
    r1: float
    r2: float
    fb1: float
    logc: float
    band: float
    min_window: int
    settle_until_stop: int
    ended: int


class RuleTables(NamedTuple):
    """The rule's windows, the ratios' regions (``fused_rule.region_table``) with the one
    below 0.5, the virtual robots' speeds, the truths (empty: none)."""
    windows: np.ndarray
    regions: np.ndarray
    r_low: float
    den: np.ndarray
    truth: np.ndarray


class RuleBooks(NamedTuple):
    """Each estimating robot's rule state, flat: its integer, run, whether it stopped, when,
    its estimate, its last wrong instant (empty: not kept), the count a window is needed for
    beyond the table (``-1``: none)."""
    nhat: np.ndarray
    run: np.ndarray
    done: np.ndarray
    stopped: np.ndarray
    estimate: np.ndarray
    last_wrong: np.ndarray
    need: np.ndarray
