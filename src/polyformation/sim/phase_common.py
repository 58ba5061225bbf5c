"""What the ring engine's two phases share (``sim.engine``'s estimation phase and
``sim.formation_phase``): the recorder of states, the check of initial positions, the
wrap-around rows of the NumPy stepper, the choice of engine (``auto``, ``numpy``, ``fused``)
and the steps per kernel call.

Examples
--------
>>> _engine("numpy")
'numpy'
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import InputError
from ..model.ring import Ring

__all__ = ["first_ok_for_good", "ENGINES", "CHUNK", "AUTO_FUSED_ROBOTS"]

Progress = Callable[[int], None]


class _Recorder:
    """Keeps every ``every``-th state (and always the last one)."""

    def __init__(self, every: int | None, dt: float, t0: float = 0.0, progress=None,
                 phase: str = "") -> None:
        self.every = every
        self.dt = dt
        self.t0 = t0
        self.steps: list[int] = []
        self.q: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        # who watches the frames as they are kept (a live view): ``progress.frame``, if any
        self.observer = getattr(progress, "frame", None)
        self.phase = phase

    def add(self, k: int, q: np.ndarray, v: np.ndarray, force: bool = False) -> None:
        if self.every is None:
            return
        if force or k % self.every == 0:
            if self.steps and self.steps[-1] == k:
                return
            self.steps.append(k)
            self.q.append(q.copy())
            self.v.append(v.copy())
            if self.observer is not None:
                self.observer(self.phase, k, self.dt, self.q[-1])

    def arrays(self, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.steps:
            empty = np.zeros((0,) + tuple(shape))
            return np.zeros(0, dtype=np.int64), empty, empty.copy()
        return np.asarray(self.steps), np.stack(self.q), np.stack(self.v)


def first_ok_for_good(ok: np.ndarray) -> np.ndarray:
    """First index along axis 0 from which ``ok`` holds to the end; ``-1`` where it never does
    (including when the last entry is not ok).

    Examples
    --------
    >>> first_ok_for_good(np.array([True, False, True, True])).item()
    2
    >>> first_ok_for_good(np.array([True, False])).item()
    -1
    """
    ok = np.asarray(ok, dtype=bool)
    idx = np.arange(ok.shape[0]).reshape((-1,) + (1,) * (ok.ndim - 1))
    start = np.where(~ok, idx, -1).max(axis=0) + 1
    return np.where(start >= ok.shape[0], -1, start)


def _padded(x: np.ndarray) -> np.ndarray:
    """Copy ``(..., n, 2)`` into ``(..., n + 2, 2)`` with wrap-around rows: row 0 mirrors robot
    ``n - 1`` and row ``n + 1`` mirrors robot 0, so every robot's predecessor and successor are
    plain slices ``[..., :-2, :]`` and ``[..., 2:, :]`` (views, no gathering)."""
    out = np.empty(x.shape[:-2] + (x.shape[-2] + 2, x.shape[-1]))
    out[..., 1:-1, :] = x
    _wrap(out)
    return out


def _wrap(p: np.ndarray) -> None:
    p[..., 0, :] = p[..., -2, :]
    p[..., -1, :] = p[..., 1, :]


def _check_q0(ring: Ring, q0, copy: bool = True) -> np.ndarray:
    q0 = np.array(q0, dtype=float) if copy else np.asarray(q0, dtype=float)
    if q0.ndim < 2 or q0.shape[-2:] != (ring.n, 2):
        raise ValueError(f"initial positions must have shape (..., {ring.n}, 2), got {q0.shape}")
    if not np.all(np.isfinite(q0)):
        raise ValueError("initial positions must be finite")
    return q0


ENGINES = ("auto", "numpy", "fused")
#: Most steps per kernel call (fewer when the per-step outputs of a large batch would outgrow
#: the state: see ``_chunk``).
CHUNK = 256


def _chunk(batch_size: int, m: int, n: int, per_step: int) -> int:
    """Steps per kernel call such that what a call keeps per step (the stepper's
    ``per_step`` numbers per chain and run) stays within two thirds of the state's size
    (positions, velocities, previous velocities), or 64 Ki numbers for small rings."""
    room = max(4 * n * batch_size, 65536)
    return int(max(1, min(CHUNK, room // max(1, per_step * m * batch_size))))


#: ``auto`` takes the fused engine from this many robots (ring size times batch) on; below
#: it, loading the compiled kernels costs more than they save.
AUTO_FUSED_ROBOTS = 4096


def _engine(engine: str, robots: int = AUTO_FUSED_ROBOTS) -> str:
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    from . import fused

    if engine == "auto":
        return "fused" if fused.available() and robots >= AUTO_FUSED_ROBOTS else "numpy"
    if engine == "fused" and not fused.available():
        raise InputError("the fused engine needs numba: pip install 'polyformation[compiled]'")
    return engine
