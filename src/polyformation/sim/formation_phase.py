"""The vectorized ring engine's formation phase: every robot by the registered formation law
(the paper's law (22) by default) from where the estimation phase left the ring, with NumPy or
compiled (``sim.fused`` for the paper's law, ``sim.fused_laws`` for any other), and the
summary of a law and its gains (``law_gains``, ``law_text``). ``sim.engine`` runs the
estimation phase before it (and re-exports these names).

Examples
--------
A square of four robots, all vertex robots, under the fast law (momentum 0.5):

>>> import numpy as np
>>> from polyformation.model.ring import Ring
>>> square = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]
>>> f = run_formation(Ring(4, (0, 1, 2, 3)), square, [1, 1, 1, 1], np.zeros((4, 2)),
...                   alpha=0.5, dt=1.0, law="fast", beta=0.5)
>>> f.law_text(), bool(f.max_error[-1] < 1e-6)
('fast law, alpha*dt = 0.5, beta = 0.5', True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import defaults
from ..model import laws
from ..model.formation_laws import FORMATION_LAWS
from ..model.ring import Ring, vertex_offsets, vertex_steps
from .phase_common import (Progress, _check_q0, _chunk, _engine, _padded, _Recorder, _wrap,
                           first_ok_for_good)

__all__ = ["FormationPhase", "run_formation", "law_gains", "law_text"]

def law_gains(law: str, alpha: float, dt: float, sigma: int = 1, beta: float = 0.0) -> dict:
    """A formation law and its gains as summaries report them: ``law``, ``alpha``, ``dt``,
    ``alpha_dt`` and ``sigma`` (the paper's law, 22) or ``beta`` (the fast law's momentum).

    Examples
    --------
    >>> law_gains("fast", 0.9, 1.0, beta=0.85)
    {'law': 'fast', 'alpha': 0.9, 'dt': 1.0, 'alpha_dt': 0.9, 'beta': 0.85}
    """
    the_law = FORMATION_LAWS.get(law)
    out = {"law": the_law.name, "alpha": float(alpha), "dt": float(dt),
           "alpha_dt": round(float(alpha) * float(dt), 12)}
    if the_law.momentum:
        out["beta"] = float(beta)
    if the_law.uses_sigma:
        out["sigma"] = int(sigma)
    return out


def law_text(gains: dict) -> str:
    """``law_gains`` in words, for figures and printed reports.

    Examples
    --------
    >>> law_text(law_gains("paper", 0.3, 0.2))
    "paper's law, sigma = 1, alpha*dt = 0.06"
    >>> law_text(law_gains("fast", 0.9, 1.0, beta=0.85))
    'fast law, alpha*dt = 0.9, beta = 0.85'
    """
    name = "paper's law" if gains["law"] == "paper" else f"{gains['law']} law"
    parts = [name] + ([f"sigma = {gains['sigma']}"] if "sigma" in gains else [])
    parts.append(f"alpha*dt = {gains['alpha_dt']:.4g}")
    if "beta" in gains:
        parts.append(f"beta = {gains['beta']:.4g}")
    return ", ".join(parts)


@dataclass
class FormationPhase:
    """What the formation phase produced.

    Attributes
    ----------
    sigma, alpha, dt, tolerance : the phase's parameters (``law``: ``paper`` or ``fast``,
        with its momentum ``beta``).
    counts : int array ``(m,)``
        Chain sizes the vertex robots used (estimated or true).
    steps : int
        Steps simulated.
    vertex_errors : array ``(steps + 1, ..., m)``
        ``||r_i - r*_i||`` per instant and vertex pair.
    vertex_speeds : array ``(steps + 1, ..., m)``
        Speed of each vertex robot per instant.
    max_speed : array ``(steps + 1, ...)``
        Largest robot speed per instant.
    q, v : final state.
    record_steps, positions, velocities : recorded trajectory.
    converged : int array ``(...)`` or None
        The formation's ``converged_step``, tracked as the run went.
    """

    sigma: int
    alpha: float
    dt: float
    tolerance: float
    counts: np.ndarray
    steps: int
    vertex_errors: np.ndarray
    vertex_speeds: np.ndarray
    max_speed: np.ndarray
    q: np.ndarray
    v: np.ndarray
    record_steps: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    converged: np.ndarray | None = None
    law: str = "paper"
    beta: float = 0.0
    #: The executor that ran the phase: ``numpy`` or ``fused``.
    engine: str = "numpy"

    def gains(self) -> dict:
        """The law that ran and its gains (``law_gains``).

        Examples
        --------
        >>> from polyformation.sim.simulation import run_scenario
        >>> run_scenario("triangle-7").formation.gains()
        {'law': 'paper', 'alpha': 0.3, 'dt': 0.2, 'alpha_dt': 0.06, 'sigma': 1}
        """
        return law_gains(self.law, self.alpha, self.dt, self.sigma, self.beta)

    def law_text(self) -> str:
        """The law and its gains in words, for figures and reports (``law_text``)."""
        return law_text(self.gains())

    @property
    def max_error(self) -> np.ndarray:
        """``max_i ||r_i - r*_i||`` per instant."""
        return self.vertex_errors.max(axis=-1)

    def converged_step(self) -> np.ndarray:
        """First instant after which the max vertex error stays below ``tolerance`` for the rest
        of the run; ``-1`` where it never does."""
        if self.converged is not None:
            return self.converged
        return first_ok_for_good(self.max_error < self.tolerance)


class _NumpyFormation:
    """The reference formation stepper: whole-ring NumPy expressions, one step at a time."""

    per_step = 3  # numbers kept per chain, run and step: vertex error, speed, largest speed

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law=None, beta=0.0):
        self.law = FORMATION_LAWS.get("paper") if law is None else law
        self.sigma = sigma if self.law.uses_sigma else 1
        self.alpha, self.dt, self.ls, self.r_star, self.beta = alpha, dt, ls, r_star, beta
        self.s_idx = np.asarray(ring.vertices)
        self.s_next = np.roll(self.s_idx, -1)
        self.movers = self.s_idx[1:]  # vertex robots that follow their predecessor
        self.pm = (self.movers - 1) % ring.n
        self.anchor = ring.anchor
        self.Q, self.V, self.VO = _padded(q), _padded(v), _padded(v_old)

    def measure(self):
        qc, vc = self.Q[..., 1:-1, :], self.V[..., 1:-1, :]
        r = qc[..., self.s_idx, :] - qc[..., self.s_next, :]
        speed = np.linalg.norm(vc, axis=-1)
        return (np.linalg.norm(r - self.r_star, axis=-1), speed[..., self.s_idx],
                speed.max(axis=-1))

    def step(self, steps: int):
        outs = []
        law, a, dt, b, mv = self.law, self.alpha, self.dt, self.beta, self.movers
        for _ in range(steps):
            Q, V = self.Q, self.V
            qc, vc = Q[..., 1:-1, :], V[..., 1:-1, :]
            VM = V if self.sigma == 1 else self.VO
            vp = VM[..., :-2, :]
            new = law.non_vertex(qc, Q[..., :-2, :], Q[..., 2:, :], vc, vp, VM[..., 2:, :],
                                 dt, a, b)
            new[..., mv, :] = law.vertex(qc[..., mv, :], qc[..., self.pm, :], vc[..., mv, :],
                                         vp[..., mv, :], self.ls, dt, a, b)
            new[..., self.anchor, :] = laws.hold_law(qc[..., self.anchor, :])
            Q[..., 1:-1, :] = laws.move(qc, vc, self.dt)
            _wrap(Q)
            self.VO, self.V = V, _padded(new)
            outs.append(self.measure())
        return tuple(np.stack(x) for x in zip(*outs))

    def state(self):
        return self.Q[..., 1:-1, :].copy(), self.V[..., 1:-1, :].copy()


class _NumpyCascade(_NumpyFormation):
    """The reference stepper of a law that passes places along the ring (``law.cascade``):
    what each robot sent at the last instant (its place and hop count to its successor, its
    chain's step to its predecessor) is what its neighbours hear now; nobody has sent
    anything at the start."""

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law, beta=0.0,
                 counts=None):
        super().__init__(ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law, beta)
        n, shape = ring.n, q.shape[:-2]
        self.F, self.S = np.zeros(shape + (n, 2)), np.zeros(shape + (n, 2))
        self.H = np.zeros(shape + (n,), dtype=np.int64)
        self.vertex = np.zeros(n, dtype=bool)
        self.vertex[self.s_idx] = True
        self.own = vertex_steps(ring, self.r_star, ring.chain_sizes if counts is None
                                else counts)  # -r*/n of the chain ending at a vertex robot
        self.prev, self.next = np.roll(np.arange(n), 1), np.roll(np.arange(n), -1)

    def step(self, steps: int):
        outs = []
        for _ in range(steps):
            qc, vc = self.Q[..., 1:-1, :], self.V[..., 1:-1, :]
            step = np.where(self.vertex[:, None], self.own, self.S[..., self.next, :])
            new, f, h = laws.cascade_law(qc, qc[..., self.prev, :], vc,
                                         self.F[..., self.prev, :], self.H[..., self.prev],
                                         step, self.dt, self.alpha, place=self.law.cascade)
            new[..., self.anchor, :] = laws.hold_law(qc[..., self.anchor, :])
            f[..., self.anchor, :], h[..., self.anchor] = 0.0, 1
            self.Q[..., 1:-1, :] = laws.move(qc, vc, self.dt)
            _wrap(self.Q)
            self.VO, self.V = self.V, _padded(new)
            self.F, self.H, self.S = f, h, step
            outs.append(self.measure())
        return tuple(np.stack(x) for x in zip(*outs))


class _FusedFormation:
    """The numba formation stepper (``fused``)."""

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, every_step=True,
                 tolerance=0.0):
        from . import fused

        self.fused = fused
        self.every_step, self.tolerance = every_step, tolerance
        self.batch = q.shape[:-2]
        n = ring.n
        B = int(np.prod(self.batch, dtype=np.int64)) if self.batch else 1
        s_idx = np.asarray(ring.vertices, dtype=np.int64)
        movers = s_idx[1:]
        self.consts = {"s_idx": s_idx, "s_next": np.roll(s_idx, -1), "movers": movers,
                       "anchor": int(ring.anchor), "lstar": np.ascontiguousarray(ls.T),
                       "r_star": np.asarray(r_star, dtype=float), "alpha": float(alpha),
                       "dt": float(dt), "sigma": int(sigma)}
        def soa(x):
            return np.zeros((B, 2, n)) if x is None else fused.to_soa(x.reshape(B, n, 2))

        self.st = {"q": soa(q), "v": soa(v), "vo": soa(v_old)}
        self.n, self.m = n, ring.m
        # numbers kept per chain, run and step: the outputs with history, and the records of
        # long rings
        self.per_step = (3 if every_step else 0) + (4 if fused.records_needed(n) else 0)

    def measure(self):
        """Instant 0's vertex errors, vertex speeds and largest speed (as the reference),
        without copying the whole state."""
        c, q, v = self.consts, self.st["q"], self.st["v"]
        f = self.fused.from_soa
        r = f(q[..., c["s_idx"]]) - f(q[..., c["s_next"]])
        speed = np.hypot(v[:, 0], v[:, 1])
        shape = self.batch
        return (np.linalg.norm(r - c["r_star"], axis=-1).reshape(shape + (self.m,)),
                np.linalg.norm(f(v[..., c["s_idx"]]), axis=-1).reshape(shape + (self.m,)),
                speed.max(axis=-1).reshape(shape))

    def step(self, steps: int):
        """Every step's outputs with ``every_step``, else the last step's; and, per run, the
        last of these steps whose vertex errors were not all below the tolerance (the kernel
        tracks it, so no per-step arrays are needed)."""
        err, vs, ms, bad = self.fused.formation_steps(self.st, self.consts, steps,
                                                      self.every_step,
                                                      tolerance=self.tolerance)
        shape = (err.shape[0],) + self.batch
        return (err.reshape(shape + (self.m,)), vs.reshape(shape + (self.m,)),
                ms.reshape(shape), bad.reshape(self.batch))

    def state(self):
        shape = self.batch + (self.n, 2)
        f = self.fused.from_soa
        return f(self.st["q"]).reshape(shape), f(self.st["v"]).reshape(shape)

    def release(self):
        """The final state, freeing the previous velocities first (keeps the peak memory
        low)."""
        self.st.pop("vo")
        shape = self.batch + (self.n, 2)
        q = self.fused.from_soa(self.st.pop("q")).reshape(shape)
        return q, self.fused.from_soa(self.st.pop("v")).reshape(shape)


def run_formation(
    ring: Ring,
    r_star,
    counts,
    q0,
    v0=None,
    v_old0=None,
    *,
    sigma: int = defaults.FORMATION_SIGMA,
    alpha: float = defaults.FORMATION_ALPHA,
    dt: float = defaults.FORMATION_DT,
    max_steps: int = defaults.FORMATION_MAX_STEPS,
    tolerance: float = defaults.FORMATION_TOLERANCE,
    record_every: int | None = defaults.RECORD_EVERY,
    history: bool = True,
    engine: str = "auto",
    progress: Progress | None = None,
    law: str = "paper",
    beta: float = 0.0,
) -> FormationPhase:
    """Run a formation law (the paper's (22) unless ``law`` names another registered one,
    ``model.formation_laws``) for ``max_steps`` steps.

    Non-vertex robots run the law's ``non_vertex`` function (the paper's: ``laws.midpoint_law``),
    vertex robots ``s_1..s_{m-1}`` its ``vertex`` function with ``l* = r*_{j-1} / counts[j-1]``
    (``laws.vertex_law``), the anchor holds still; ``alpha`` is the gain, ``beta`` the momentum
    of a law that has one. On the fused engine a law with a hand-fused kernel (the paper's)
    runs it; any other runs its own functions compiled (``sim.fused_laws``, bit-equal).

    Parameters
    ----------
    record_every : int or None
        Keep every k-th state (``None``: none; memory stays bounded by the state).
    history : bool
        Keep the vertex errors and speeds of every instant (``False``: the last one only;
        ``converged_step`` is still exact). ``engine``: as for ``run_estimation``.

    Examples
    --------
    >>> ring = Ring(7, (0, 2, 5))
    >>> q0 = np.random.default_rng(1).uniform(-2, 2, (7, 2))
    >>> f = run_formation(ring, [[1, -2], [2, 2], [-3, 0]], [2, 3, 2], q0, alpha=0.3, dt=0.2,
    ...                   max_steps=2000)
    >>> bool(f.max_error[-1] < 1e-9)
    True
    """
    if sigma not in (1, 2) or law not in FORMATION_LAWS:
        raise ValueError(f"sigma must be 1 or 2 and law one of {FORMATION_LAWS.names()}, got "
                         f"{sigma!r}, {law!r}")
    the_law = FORMATION_LAWS.get(law)
    q = _check_q0(ring, q0, copy=False)
    v = None if v0 is None else np.asarray(v0, dtype=float)
    v_old = None if v_old0 is None else np.asarray(v_old0, dtype=float)
    r_star = np.asarray(r_star, dtype=float)
    ls = vertex_offsets(ring, r_star, counts)
    kind = _engine(engine, int(np.prod(q.shape[:-1], dtype=np.int64)))
    stepper = _formation_stepper(kind, ring, q, v, v_old, ls, r_star, alpha, dt, sigma,
                                 history, tolerance, beta, the_law, counts)
    del v, v_old  # the stepper holds its own copies
    out = _FormationRecord(q.shape[:-2], ring.m, max_steps, history, tolerance)
    rec = _Recorder(record_every, dt, progress=progress, phase="formation")
    k = _formation_loop(stepper, out, rec, ring, max_steps, record_every, progress)
    q, v = stepper.release() if hasattr(stepper, "release") else stepper.state()
    rec.add(k, q, v, force=True)
    steps, pos, vel = rec.arrays(q.shape)
    return FormationPhase(
        sigma=int(sigma), alpha=float(alpha), dt=float(dt), tolerance=float(tolerance),
        counts=np.asarray(counts), steps=int(max_steps), vertex_errors=out.errors,
        vertex_speeds=out.vspeeds, max_speed=out.maxspeed, q=q, v=v, record_steps=steps,
        positions=pos, velocities=vel,
        converged=np.where(out.last_bad + 1 > max_steps, -1, out.last_bad + 1),
        law=the_law.name, beta=float(beta), engine=kind)


def _formation_loop(stepper, out, rec, ring, max_steps, every, progress) -> int:
    """Step in chunks to ``max_steps``, keeping the outputs and every ``every``-th state."""
    e0, s0, m0 = stepper.measure()
    out.keep(0, e0[None], s0[None], np.asarray(m0)[None])
    chunk = _chunk(int(np.prod(out.batch, dtype=np.int64)), ring.m, ring.n, stepper.per_step)
    k = 0
    while True:
        if every is not None and k % every == 0:
            rec.add(k, *stepper.state())
        if k >= max_steps:
            return k
        size = min(chunk, max_steps - k)
        if every is not None:
            size = min(size, every - k % every)
        out.keep(k + 1, *stepper.step(size))
        k += size
        if progress is not None:
            progress(size)


def _formation_stepper(kind, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, history,
                       tolerance, beta=0.0, law=None, counts=None):
    zero = np.zeros_like(q)
    if law is not None and law.cascade is not None:  # places passed on
        from .fused_laws import CascadeFormation

        make = CascadeFormation if kind == "fused" else _NumpyCascade
        return make(ring, q, zero if v is None else v, zero if v_old is None else v_old, ls,
                    r_star, alpha, dt, sigma, law, float(beta), counts)
    if kind == "fused" and law is not None and law.kernel != "fused":  # the law's own
        from .fused_laws import LawFormation  # functions, compiled

        return LawFormation(ring, q, zero if v is None else v,
                            zero if v_old is None else v_old, ls, r_star, alpha, dt, sigma,
                            law, float(beta))
    if kind == "fused":  # without history only the last instant's largest speed is kept
        return _FusedFormation(ring, q, v, v_old, ls, r_star, alpha, dt, sigma, history,
                               tolerance)
    return _NumpyFormation(ring, q, zero if v is None else v, zero if v_old is None else v_old,
                           ls, r_star, alpha, dt, sigma, law, float(beta))


class _FormationRecord:
    """The formation phase's per-instant outputs (every instant, or the last one without
    history) and the last instant off tolerance of each run."""

    def __init__(self, batch, m, max_steps, history, tolerance):
        self.batch, self.history, self.tolerance = batch, history, tolerance
        rows = max_steps + 1 if history else 1
        self.errors = np.empty((rows,) + batch + (m,))
        self.vspeeds = np.empty_like(self.errors)
        self.maxspeed = np.empty((rows,) + batch)
        self.last_bad = np.full(batch, -1, dtype=np.int64)

    def keep(self, k0, err, vs, ms, bad=None):
        """Store a chunk's outputs (instants ``k0 ..``) and track the last instant with a
        vertex error not below the tolerance; ``bad``: that instant's offset in the chunk
        per run, -1 for none (the fused stepper tracks it itself)."""
        if bad is None:
            out = ~(err.max(axis=-1) < self.tolerance)
            steps_ = np.arange(err.shape[0]).reshape((-1,) + (1,) * len(self.batch))
            bad = np.where(out, steps_, -1).max(axis=0)
        self.last_bad[...] = np.maximum(self.last_bad, np.where(bad >= 0, k0 + bad, -1))
        if self.history:
            self.errors[k0:k0 + err.shape[0]] = err
            self.vspeeds[k0:k0 + err.shape[0]] = vs
            self.maxspeed[k0:k0 + err.shape[0]] = ms
        else:
            self.errors[0], self.vspeeds[0], self.maxspeed[0] = err[-1], vs[-1], ms[-1]
