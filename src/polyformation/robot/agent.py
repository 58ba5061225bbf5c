"""A ring of robots, each a ``program.Robot`` with its own memory, stepped one by one in a plain
Python loop over an ideal network (every message arrives at once). It runs the paper's two
phases as the phase engine does: every chain counts until the last vertex robot's estimate is
final, then all robots switch to the formation. It is the reference the vectorized engine is
tested against, and the shape of a loop that drives real robots.

Examples
--------
>>> import numpy as np
>>> from polyformation.model.ring import Ring
>>> ring = Ring(7, (0, 2, 5))
>>> q0 = np.random.default_rng(0).uniform(-1, 1, (7, 2))
>>> swarm = Swarm(ring, q0, strategy="latest", alpha=0.1, dt=1.0)
>>> for _ in range(100):
...     swarm.step_estimation()
>>> [round(float(x)) for x in swarm.estimates()]
[2, 3, 2]
"""

from __future__ import annotations

import numpy as np

from .. import defaults
from ..model import laws
from ..model.ring import Ring
from .program import Inbox, Params, Robot, counted

__all__ = ["Swarm"]


class Swarm:
    """A ring of ``program.Robot`` objects stepped one by one.

    The robots know nothing of each other but what the network hands them: at each instant
    every robot's outbox goes to its two neighbours, and each robot senses its neighbours'
    positions. Positions belong to the bodies (``laws.move``), not to the robots' memory.
    """

    def __init__(self, ring: Ring, q0, *, strategy: str = defaults.ESTIMATION_STRATEGY,
                 alpha: float = defaults.ESTIMATION_ALPHA, dt: float = defaults.ESTIMATION_DT,
                 excitation=defaults.EXCITATION) -> None:
        self.ring = ring
        self.strategy = strategy
        self.alpha, self.dt = alpha, dt
        self.q = np.array(q0, dtype=float)
        self.params = Params.make(delta_e=alpha * dt, dt=dt, strategy=strategy,
                                  excitation=excitation, silence=0, until_told=True)
        self.robots = [Robot(self.params, vertex=bool(ring.is_vertex[i]),
                             anchor=i == ring.anchor, counting=True) for i in range(ring.n)]
        self.k = 0

    def _step(self, dt: float) -> None:
        n = self.ring.n
        boxes = [r.outbox() for r in self.robots]
        v_old = [r.state.V[0].copy() for r in self.robots]
        for i, r in enumerate(self.robots):
            p, s = boxes[(i - 1) % n], boxes[(i + 1) % n]
            inbox = Inbox.one((p.v_succ[0], p.ver_succ[0]), (s.v_pred[0], s.ver_pred[0]))
            r.step(self.k, inbox, q=self.q[i], q_pred=self.q[(i - 1) % n],
                   q_succ=self.q[(i + 1) % n])
        self.q = np.array([laws.move(self.q[i], v_old[i], dt) for i in range(n)])
        self.k += 1

    def step_estimation(self) -> None:
        """One step of the estimation phase."""
        self._step(self.dt)

    def start_formation(self, r_star, counts) -> None:
        """End the estimation for all and switch to the formation with the given chain
        sizes."""
        ring = self.ring
        r_star = np.asarray(r_star, dtype=float)
        counts = np.asarray(counts)
        for j, s in enumerate(ring.vertices):
            st = self.robots[s].state
            st.count[:] = counts[j - 1]
            st.up_r_star[:] = r_star[j - 1]
        for i, r in enumerate(self.robots):
            st = r.state
            st.vu[:] = st.vd[:] = counted(st.vu)  # every chain counted
            st.virt[:] = 0.0
            # a vertex robot's true velocity was zero while it estimated: what its
            # predecessor remembers of it becomes that, not the virtual velocity
            if ring.is_vertex[(i + 1) % ring.n]:
                st.raw_s[:] = st.rs_v[:] = 0.0
        self._formation = None

    def step_formation(self, sigma: int, alpha: float, dt: float) -> None:
        """One step of the formation phase."""
        key = (sigma, alpha, dt)
        if getattr(self, "_formation", None) != key:
            self._formation = key
            fp = Params.make(delta_e=self.params.delta_e, dt=dt, strategy=self.strategy,
                             alpha_f=alpha, sigma_f=sigma, silence=0)
            for r in self.robots:
                r.p = fp
        self._step(dt)

    def positions(self) -> np.ndarray:
        return self.q.copy()

    def velocities(self) -> np.ndarray:
        return np.array([r.state.V[0] for r in self.robots])

    def estimates(self) -> np.ndarray:
        """Latest real-valued estimate of each chain (chain i is estimated by s_{i+1})."""
        ring = self.ring
        return np.array([self.robots[ring.estimator_of(i)].state.last_x[0]
                         for i in range(ring.m)])
