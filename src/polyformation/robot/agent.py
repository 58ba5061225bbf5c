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
>>> swarm = RobotRing(ring, q0, strategy="latest", alpha=0.1, dt=1.0)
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
from .safety import guard

__all__ = ["RobotRing"]


class RobotRing:
    """A ring of ``program.Robot`` objects stepped one by one.

    The robots know nothing of each other but what the network hands them: at each instant
    every robot's outbox goes to its two neighbours, and each robot senses its neighbours'
    positions. Positions belong to the bodies (``laws.move``), not to the robots' memory.
    """

    def __init__(self, ring: Ring, q0, *, strategy: str = defaults.ESTIMATION_STRATEGY,
                 alpha: float = defaults.ESTIMATION_ALPHA, dt: float = defaults.ESTIMATION_DT,
                 excitation=defaults.EXCITATION, safety=None, max_speed=None) -> None:
        self.ring = ring
        # the formation phase's safety filter (model.barrier.Safety) and the speed limit
        # that it and the law keep
        self.safety, self.max_speed = safety, max_speed
        self.strategy = strategy
        self.alpha, self.dt = alpha, dt
        self.q = np.array(q0, dtype=float)
        self.params = Params.make(delta_e=alpha * dt, dt=dt, strategy=strategy,
                                  excitation=excitation, silence=0, until_told=True)
        self.robots = [Robot(self.params, vertex=bool(ring.is_vertex[i]),
                             anchor=i == ring.anchor, counting=True) for i in range(ring.n)]
        self.k = 0

    def instant(self, q, sensed=None) -> np.ndarray:
        """One instant of every robot's program at the sensed positions ``q`` ``(n, 2)``.
        ``sensed``: ``(rel, count)``, the robots each one senses for its safety filter
        (``robot.safety``; ``rel`` ``(n, K, 2)``), which then filters the velocity it flies.

        Returns the velocities the bodies fly over the coming interval (each robot's command
        decided at the instant before, the paper's ``v(k)``); the robots decide ``v(k + 1)``
        from what they sense and hear now. A loop that drives bodies calls this and moves the
        bodies; ``step_estimation`` and ``step_formation`` move ideal ones (``laws.move``).
        """
        n = self.ring.n
        q = np.asarray(q, dtype=float)
        self.filtered = np.zeros(n, dtype=bool)  # whose velocity the filter changed now
        if sensed is not None:
            rel, count = sensed
            for i, r in enumerate(self.robots):
                before = int(r.state.acted[0])
                guard(r.state, q[i:i + 1], rel[i:i + 1], count[i:i + 1], r.p)
                self.filtered[i] = int(r.state.acted[0]) > before
        boxes = [r.outbox() for r in self.robots]
        v_fly = np.array([r.state.V[0] for r in self.robots])
        for i, r in enumerate(self.robots):
            p, s = boxes[(i - 1) % n], boxes[(i + 1) % n]
            inbox = Inbox.one((p.v_succ[0], p.ver_succ[0], p.tok_succ[0]),
                              (s.v_pred[0], s.ver_pred[0]))
            r.step(self.k, inbox, q=q[i], q_pred=q[(i - 1) % n], q_succ=q[(i + 1) % n])
        self.k += 1
        return v_fly

    def _step(self, dt: float) -> None:
        v = self.instant(self.q)
        self.q = np.array([laws.move(self.q[i], v[i], dt) for i in range(self.ring.n)])

    def snapshot(self):
        """Every robot's memory and the clock, to take an instant back (``restore``)."""
        return self.k, [(r.state.take(slice(None)), list(r.finals)) for r in self.robots]

    def restore(self, snap) -> None:
        """Put back what ``snapshot`` took (positions belong to the bodies and stay)."""
        self.k, memories = snap
        for r, (st, finals) in zip(self.robots, memories):
            r.state, r.finals = st.take(slice(None)), list(finals)

    def counted(self) -> bool:
        """Whether every vertex robot has declared its first count final (the paper's ground
        station ends the estimation phase then)."""
        return all(self.robots[s].finals for s in self.ring.vertices)

    def finals(self) -> list[dict | None]:
        """The first final count of each chain (chain ``i`` is counted by ``s_{i+1}``), or
        ``None`` where its vertex robot has not declared one."""
        ring = self.ring
        out = []
        for i in range(ring.m):
            f = self.robots[ring.estimator_of(i)].finals
            out.append(f[0] if f else None)
        return out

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
            if r.p.echo and ring.is_vertex[(i - 1) % ring.n]:  # its call to me, likewise
                st.raw_p[:] = st.rp_v[:] = 0.0
        self._formation = None

    def _use_formation(self, sigma: int, alpha: float, dt: float, law: str = "paper",
                       beta: float = 0.0) -> None:
        key = (sigma, alpha, dt, law, beta)
        if getattr(self, "_formation", None) != key:
            self._formation = key
            fp = Params.make(delta_e=self.params.delta_e, dt=dt, strategy=self.strategy,
                             alpha_f=alpha, sigma_f=sigma, silence=0,
                             excitation=self.params.exc, law_f=law, beta_f=beta,
                             safety=self.safety, max_speed=self.max_speed)
            for r in self.robots:
                r.p = fp

    def formation_instant(self, q, sigma: int, alpha: float, dt: float, law: str = "paper",
                          beta: float = 0.0, sensed=None) -> np.ndarray:
        """``instant`` in the formation phase (after ``start_formation``); ``sensed``: what
        the robots' safety filter senses (with ``safety`` given)."""
        self._use_formation(sigma, alpha, dt, law, beta)
        return self.instant(q, sensed if self.safety is not None else None)

    def step_formation(self, sigma: int, alpha: float, dt: float, law: str = "paper",
                       beta: float = 0.0) -> None:
        """One step of the formation phase (``law``: any registered formation law)."""
        self._use_formation(sigma, alpha, dt, law, beta)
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


def __getattr__(name: str):
    """``Swarm``, the former name of ``RobotRing``, still works, with a one-line notice."""
    if name == "Swarm":
        import warnings

        warnings.warn("polyformation.robot.agent.Swarm is now RobotRing (the swarm of robot "
                      "processes is runtime.launcher)", DeprecationWarning, stacklevel=2)
        return RobotRing
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
