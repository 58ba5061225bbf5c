"""The phase engine's formation for any registered formation law, compiled (numba, optional
extra ``compiled``): the law's own two functions (``robot.jit.law_functions``, the ones the
compiled robot and the mission kernel call) stepped over a batch of rings, many instants per
call, in the order of the engine's NumPy stepper, so that the two agree to the last bit. The
paper's law has its own time-blocked kernels (``sim.fused``), for rings of a million robots.

Examples
--------
>>> from polyformation.model.ring import Ring
>>> from polyformation.sim.formation_phase import run_formation
>>> ring = Ring(7, (0, 2, 5))
>>> q0 = np.random.default_rng(0).uniform(-2, 2, (7, 2))
>>> r_star = [[1, -2], [2, 2], [-3, 0]]
>>> a, b = (run_formation(ring, r_star, [2, 3, 2], q0, law="fast", alpha=4.0, beta=0.3,
...                       dt=0.2, max_steps=200, engine=e) for e in ("numpy", "fused"))
>>> b.engine, bool((a.q == b.q).all()), bool(b.vertex_errors[-1].max() < 1e-9)  # doctest: +SKIP
('fused', True, True)
"""

from __future__ import annotations

import math

import numpy as np

from ..model import laws
from ..model.ring import vertex_steps
from . import fused

__all__ = ["LawFormation", "CascadeFormation"]


class LawFormation:
    """The compiled formation stepper of a law without a hand-fused kernel: the interface of
    the engine's NumPy stepper (``measure``, ``step``, ``state``), the batch's positions and
    velocities ``(B, n, 2)`` in C order.

    Examples
    --------
    >>> from polyformation.model.formation_laws import formation_law
    >>> from polyformation.model.ring import Ring
    >>> ring, z = Ring(6, (0, 2, 4)), np.zeros((6, 2))
    >>> st = LawFormation(ring, z, z, z, np.zeros((2, 2)), np.zeros((3, 2)), 0.5, 0.1, 1,
    ...                   formation_law("fast"), 0.3)  # doctest: +SKIP
    >>> [x.shape for x in st.step(4)]  # doctest: +SKIP
    [(4, 3), (4, 3), (4,)]
    """

    per_step = 3  # numbers kept per chain, run and step: vertex error, speed, largest speed

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law, beta=0.0):
        from ..robot.jit import law_functions

        self.batch = q.shape[:-2]
        n = ring.n

        def rows(x):
            return np.array(np.broadcast_to(x, q.shape), dtype=float).reshape(-1, n, 2)

        self.Q, self.V, self.VO = rows(q), rows(v), rows(v_old)
        s_idx = np.asarray(ring.vertices, dtype=np.int64)
        role = np.full(n, -1, dtype=np.int64)  # -1: the law's non-vertex function
        role[s_idx[1:]] = np.arange(s_idx.size - 1)  # a vertex robot that follows: its l*
        role[ring.anchor] = -2  # the anchor holds still
        self.ring = (s_idx, np.roll(s_idx, -1), role)
        self.new = np.empty_like(self.Q)
        self.ls = np.ascontiguousarray(np.asarray(ls, dtype=float).reshape(-1, 2))
        self.r_star = np.ascontiguousarray(np.asarray(r_star, dtype=float))
        self.gains = (float(alpha), float(dt), float(beta),
                      int(sigma == 2 and law.uses_sigma))
        self.law = law_functions(law)  # (CascadeFormation: its place function instead)

    def measure(self):
        err, vs, ms = self._outputs(1)
        _measure(self.Q, self.V, self.ring[0], self.ring[1], self.r_star, err[0], vs[0], ms[0])
        return tuple(x[0].reshape(self.batch + x.shape[2:]) for x in (err, vs, ms))

    def _outputs(self, steps: int):
        B, m = self.Q.shape[0], self.r_star.shape[0]
        return np.empty((steps, B, m)), np.empty((steps, B, m)), np.empty((steps, B))

    def step(self, steps: int):
        err, vs, ms = self._outputs(steps)
        _steps(self.Q, self.V, self.VO, *self.ring, self.ls, self.r_star, *self.gains, steps,
               *self.law, self.new, err, vs, ms)
        return tuple(x.reshape((steps,) + self.batch + x.shape[2:]) for x in (err, vs, ms))

    def state(self):
        shape = self.batch + self.Q.shape[1:]
        return self.Q.reshape(shape).copy(), self.V.reshape(shape).copy()


if fused.available():  # pragma: no branch
    njit, prange = fused.numba.njit, fused.numba.prange

    @njit(inline="always", cache=True, error_model="numpy")
    def _measure(Q, V, s_idx, s_next, r_star, err, vs, ms):
        """The vertex errors, the vertex robots' speeds and every run's largest speed, as the
        NumPy stepper's ``measure`` computes them."""
        for b in range(Q.shape[0]):
            _measure_run(Q, V, b, s_idx, s_next, r_star, err, vs, ms)

    @njit(inline="always", cache=True, error_model="numpy")
    def _measure_run(Q, V, b, s_idx, s_next, r_star, err, vs, ms):
        for j in range(s_idx.size):
            u, w = s_idx[j], s_next[j]
            dx = (Q[b, u, 0] - Q[b, w, 0]) - r_star[j, 0]
            dy = (Q[b, u, 1] - Q[b, w, 1]) - r_star[j, 1]
            err[b, j] = math.sqrt(dx * dx + dy * dy)
            vs[b, j] = math.sqrt(V[b, u, 0] * V[b, u, 0] + V[b, u, 1] * V[b, u, 1])
        top = -math.inf
        for i in range(Q.shape[1]):
            s = math.sqrt(V[b, i, 0] * V[b, i, 0] + V[b, i, 1] * V[b, i, 1])
            if math.isnan(s) or s > top:
                top = s
            if math.isnan(top):  # NaN propagates as NumPy's max does
                break
        ms[b] = top

    @njit(parallel=True, cache=True, error_model="numpy")
    def _steps(Q, V, VO, s_idx, s_next, role, ls, r_star, alpha, dt, beta, old, steps, nv, vx,
               new, err, vs, ms):
        """``steps`` instants of the formation law, each run on its own thread's turn
        (``role``: -1 runs ``nv``, -2 is the anchor and holds, ``j >= 0`` follows its
        predecessor by ``vx`` with offset ``ls[j]``); the measurements after each instant
        into ``err``, ``vs``, ``ms``."""
        B, n = Q.shape[0], Q.shape[1]
        for b in prange(B):
            for t in range(steps):
                for i in range(n):
                    p = i - 1 if i > 0 else n - 1
                    s = i + 1 if i < n - 1 else 0
                    j = role[i]
                    for c in range(2):
                        vp = VO[b, p, c] if old else V[b, p, c]
                        if j == -1:
                            vn = VO[b, s, c] if old else V[b, s, c]
                            new[b, i, c] = nv(Q[b, i, c], Q[b, p, c], Q[b, s, c], V[b, i, c],
                                              vp, vn, dt, alpha, beta)
                        elif j >= 0:
                            new[b, i, c] = vx(Q[b, i, c], Q[b, p, c], V[b, i, c], vp,
                                              ls[j, c], dt, alpha, beta)
                        else:
                            new[b, i, c] = 0.0
                for i in range(n):
                    for c in range(2):
                        Q[b, i, c] = Q[b, i, c] + dt * V[b, i, c]
                        VO[b, i, c], V[b, i, c] = V[b, i, c], new[b, i, c]
                _measure_run(Q, V, b, s_idx, s_next, r_star, err[t], vs[t], ms[t])


class CascadeFormation(LawFormation):
    """The compiled stepper of a law that passes places on (``law.cascade``): the NumPy
    stepper's instant (``formation_phase._NumpyCascade``, ``laws.cascade_law``) robot by robot,
    in its order of operations, so that the two agree to the last bit.

    Examples
    --------
    >>> from polyformation.model.formation_laws import formation_law
    >>> from polyformation.model.ring import Ring
    >>> ring, z = Ring(6, (0, 2, 4)), np.zeros((6, 2))
    >>> st = CascadeFormation(ring, z, z, z, np.ones((2, 2)), np.ones((3, 2)), 5.0, 0.2, 1,
    ...                       formation_law("cascade"), counts=[2, 2, 2])  # doctest: +SKIP
    >>> [x.shape for x in st.step(4)]  # doctest: +SKIP
    [(4, 3), (4, 3), (4,)]
    """

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law, beta=0.0,
                 counts=None):
        super().__init__(ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law, beta)
        n, B = ring.n, self.Q.shape[0]
        self.own = vertex_steps(ring, self.r_star, ring.chain_sizes if counts is None
                                else counts)  # -r*/n of the chain ending at a vertex robot
        self.vertex = np.zeros(n, dtype=np.bool_)
        self.vertex[self.ring[0]] = True
        self.anchor = int(ring.anchor)
        self.F, self.S = np.zeros((B, n, 2)), np.zeros((B, n, 2))
        self.H = np.zeros((B, n), dtype=np.int64)
        from ..robot.jit import place_function

        self.place = place_function(law)

    def step(self, steps: int):
        err, vs, ms = self._outputs(steps)
        _cascade_steps(self.Q, self.V, self.F, self.H, self.S, self.own, self.vertex,
                       self.anchor, self.ring[0], self.ring[1], self.r_star, self.gains[0],
                       self.gains[1], steps, err, vs, ms, self.place)
        return tuple(x.reshape((steps,) + self.batch + x.shape[2:]) for x in (err, vs, ms))


if fused.available():  # pragma: no branch
    from ..robot.jit import compile_step

    _knows = compile_step(laws.cascade_knows)

    @njit(parallel=True, cache=True, error_model="numpy")
    def _cascade_steps(Q, V, F, H, S, own, vertex, anchor, s_idx, s_next, r_star, alpha, dt,
                       steps, err, vs, ms, place):
        """``steps`` instants of the cascade, each run on its own thread's turn: what each
        robot sent at the last instant (``F``, ``H`` to its successor, ``S`` to its
        predecessor) is what its neighbours hear now; ``place``: the law's place function."""
        B, n = Q.shape[0], Q.shape[1]
        for b in prange(B):
            nV, nF = np.empty((n, 2)), np.empty((n, 2))
            nH, nS = np.empty(n, dtype=np.int64), np.empty((n, 2))
            for t in range(steps):
                for i in range(n):
                    p = i - 1 if i > 0 else n - 1
                    s = i + 1 if i < n - 1 else 0
                    sx, sy = (own[i, 0], own[i, 1]) if vertex[i] else (S[b, s, 0], S[b, s, 1])
                    ok = _knows(H[b, p], sx, sy)
                    for c in range(2):
                        rel = place(Q[b, i, c], Q[b, p, c], V[b, i, c], F[b, p, c],
                                    sx if c == 0 else sy, dt)
                        nF[i, c] = rel if ok else 0.0
                        nV[i, c] = alpha * nF[i, c]
                    nH[i] = H[b, p] + 1 if ok else 0
                    nS[i, 0], nS[i, 1] = sx, sy
                for c in range(2):
                    nV[anchor, c], nF[anchor, c] = 0.0, 0.0
                nH[anchor] = 1
                for i in range(n):
                    H[b, i] = nH[i]
                    for c in range(2):
                        Q[b, i, c] = Q[b, i, c] + dt * V[b, i, c]
                        V[b, i, c], F[b, i, c], S[b, i, c] = nV[i, c], nF[i, c], nS[i, c]
                _measure_run(Q, V, b, s_idx, s_next, r_star, err[t], vs[t], ms[t])
