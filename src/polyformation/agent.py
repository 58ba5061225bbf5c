"""Per-robot agents: each robot is an object that sees only its own memory and the messages of
its two ring neighbours, and moves by the functions of ``laws``. This is the reference the
vectorized engine is tested against, and the shape of a loop that drives real robots.

Examples
--------
>>> import numpy as np
>>> from polyformation.ring import Ring
>>> ring = Ring(7, (0, 2, 5))
>>> q0 = np.random.default_rng(0).uniform(-1, 1, (7, 2))
>>> swarm = Swarm(ring, q0, strategy="latest", alpha=0.1, dt=1.0)
>>> for _ in range(100):
...     swarm.step_estimation()
>>> [round(float(x)) for x in swarm.estimates()]
[2, 3, 2]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import defaults, laws
from .engine import vertex_offsets
from .estimators import estimate_count, strategy_sigma
from .ring import Ring

__all__ = ["Message", "Robot", "Swarm"]


@dataclass
class Message:
    """What a robot broadcasts at one instant: its position and the velocity it reports to each
    side (a vertex robot that estimates reports its virtual velocity to its predecessor)."""

    q: np.ndarray
    v_to_prev: np.ndarray
    v_to_next: np.ndarray


@dataclass
class Robot:
    """One robot's memory."""

    index: int
    role: str  # "anchor", "vertex" or "robot"
    q: np.ndarray
    v: np.ndarray = field(default_factory=lambda: np.zeros(2))
    virtual: np.ndarray | None = None
    l_star: np.ndarray = field(default_factory=lambda: np.zeros(2))
    last_from_prev: np.ndarray = field(default_factory=lambda: np.zeros(2))
    last_from_next: np.ndarray = field(default_factory=lambda: np.zeros(2))
    estimate: float = float("nan")

    def message(self, estimating: bool) -> Message:
        to_prev = self.virtual if (estimating and self.role != "robot") else self.v
        return Message(self.q.copy(), np.array(to_prev, dtype=float), self.v.copy())

    def step(self, prev: Message, nxt: Message, *, estimating: bool, sigma: int, alpha: float,
             dt: float, strategy: str | None = None) -> None:
        """Advance one step from this robot's memory and its neighbours' messages."""
        v_prev_now, v_next_now = prev.v_to_next, nxt.v_to_prev
        if sigma == 1:
            v_prev, v_next = v_prev_now, v_next_now
        else:
            v_prev, v_next = self.last_from_prev, self.last_from_next
        if estimating and self.role != "robot":
            ratio = laws.velocity_ratio(v_prev_now, self.virtual)
            self.estimate = float(estimate_count(ratio, alpha * dt, strategy))
            v_new = laws.hold_law(self.q)
            self.virtual = laws.excitation_law(self.virtual)
        elif self.role == "robot":
            v_new = laws.midpoint_law(self.q, prev.q, nxt.q, v_prev, v_next, alpha)
        elif self.role == "vertex":
            v_new = laws.vertex_law(self.q, prev.q, v_prev, self.l_star, alpha)
        else:
            v_new = laws.hold_law(self.q)
        self.q = laws.move(self.q, self.v, dt)
        self.v = v_new
        self.last_from_prev, self.last_from_next = v_prev_now, v_next_now


class Swarm:
    """A ring of ``Robot`` objects stepped one by one (a plain Python loop over robots)."""

    def __init__(self, ring: Ring, q0, *, strategy: str = defaults.ESTIMATION_STRATEGY,
                 alpha: float = defaults.ESTIMATION_ALPHA, dt: float = defaults.ESTIMATION_DT,
                 excitation=defaults.EXCITATION) -> None:
        self.ring = ring
        self.strategy = strategy
        self.alpha, self.dt = alpha, dt
        q0 = np.asarray(q0, dtype=float)
        self.robots = []
        for i in range(ring.n):
            role = "anchor" if i == ring.anchor else ("vertex" if ring.is_vertex[i] else "robot")
            virt = np.array(excitation, dtype=float) if role != "robot" else None
            self.robots.append(Robot(i, role, q0[i].copy(), virtual=virt))

    def _step(self, estimating: bool, sigma: int, alpha: float, dt: float) -> None:
        msgs = [r.message(estimating) for r in self.robots]
        n = self.ring.n
        for i, r in enumerate(self.robots):
            r.step(msgs[(i - 1) % n], msgs[(i + 1) % n], estimating=estimating, sigma=sigma,
                   alpha=alpha, dt=dt, strategy=self.strategy)

    def step_estimation(self) -> None:
        """One step of the estimation phase."""
        self._step(True, strategy_sigma(self.strategy), self.alpha, self.dt)

    def start_formation(self, r_star, counts) -> None:
        """Switch to the formation phase with the given chain sizes."""
        ring = self.ring
        for s, ls in zip(ring.vertices[1:], vertex_offsets(ring, r_star, counts)):
            self.robots[s].l_star = ls
        # a vertex robot's true velocity was zero while it estimated: what its predecessor
        # remembers of it becomes that, not the virtual velocity
        n = ring.n
        for i, r in enumerate(self.robots):
            if self.robots[(i + 1) % n].role != "robot":
                r.last_from_next = np.zeros(2)

    def step_formation(self, sigma: int, alpha: float, dt: float) -> None:
        """One step of the formation phase."""
        self._step(False, sigma, alpha, dt)

    def positions(self) -> np.ndarray:
        return np.array([r.q for r in self.robots])

    def velocities(self) -> np.ndarray:
        return np.array([r.v for r in self.robots])

    def estimates(self) -> np.ndarray:
        """Latest real-valued estimate of each chain (chain i is estimated by s_{i+1})."""
        ring = self.ring
        return np.array([self.robots[ring.estimator_of(i)].estimate for i in range(ring.m)])
