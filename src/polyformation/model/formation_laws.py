"""The formation laws, each one registered object (``FORMATION_LAWS``): its two per-robot
functions, the gains it reads, its exact analysis where it has one, and its description. Every
executor (the phase engine, the mission backends, the per-robot and compiled robot, robot
processes and flights) takes the law from here; none names a law.

A law is two functions of one coordinate's numbers, written with arithmetic only, so that the
same function runs on NumPy arrays of any shape and, compiled by numba, on one robot's
scalars (``robot.jit`` compiles it; the compiled executors call it once per coordinate):

- ``non_vertex(q, q_prev, q_next, v, v_prev, v_next, dt, gain, beta)``: a non-vertex robot's
  next velocity from its position ``q``, its own command ``v``, its neighbours' sensed
  positions and the velocities they reported (at ``k - 1`` for ``sigma = 2`` when the law
  ``uses_sigma``);
- ``vertex(q, q_prev, v, v_prev, l_star, dt, gain, beta)``: a vertex robot's, tracking the
  offset ``l* = r*/n`` from its predecessor.

A new law is one file that builds a ``FormationLaw`` and calls ``FORMATION_LAWS.register``;
loaded as a plugin (``$POLYFORMATION_PLUGINS``) it runs in robot processes too.

Examples
--------
>>> import numpy as np
>>> law = FORMATION_LAWS.get("paper")
>>> law.non_vertex(np.zeros(2), np.array([-1.0, 0.0]), np.array([3.0, 0.0]), np.zeros(2),
...                np.zeros(2), np.zeros(2), 1.0, 0.5, 0.0)
array([0.5, 0. ])
>>> FORMATION_LAWS.names()
('paper', 'fast', 'cascade')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import laws
from .laws import midpoint_law, vertex_law
from .registry import Registry, Variant
from .stability import (
    fast_best_gains,
    fast_max_stable_delta,
    fast_spectral_radius,
    max_stable_delta,
    spectral_radius,
)

__all__ = ["FormationLaw", "FORMATION_LAWS", "ESTIMATION_LAW", "formation_law"]


@dataclass(frozen=True)
class FormationLaw(Variant):
    """A formation law. ``uses_sigma``: whether it reads the neighbours' velocities of
    ``k - 1`` for ``sigma = 2`` (else always the latest); ``momentum``: whether it reads
    ``beta``. ``radius(modes, delta, sigma, beta)`` and ``limit(modes, sigma, beta)``: the exact
    spectral radius of a chain with these path-graph modes and the largest stable
    ``delta = gain * dt`` (``None``: no exact analysis; runs are not checked).
    ``best_gains(n_chain)``: the ``(delta, beta)`` it gets when the scenario leaves its gains
    unset. ``knows`` and ``sends``: what a robot must know and send (the comparison's table).
    ``kernel``: the name of a hand-fused phase-engine kernel for it (``sim.fused``), if any
    (without one the phase engine's compiled backend steps its functions, ``sim.fused_laws``).

    Examples
    --------
    >>> FORMATION_LAWS.get("fast").momentum, FORMATION_LAWS.get("paper").uses_sigma
    (True, True)
    """

    non_vertex: Callable = None
    vertex: Callable = None
    uses_sigma: bool = True
    momentum: bool = False
    radius: Optional[Callable] = None
    limit: Optional[Callable] = None
    best_gains: Optional[Callable] = None
    knows: str = ("neighbours' relative positions and velocities; vertex robots r* and the chain "
                  "count")
    sends: str = "its velocity"
    kernel: Optional[str] = None
    #: Flying, whether the law runs on the drones' setpoints: each robot adds to what it
    #: senses of a neighbour the tracking error (setpoint minus position) that neighbour
    #: reports, so the body's lag is outside the law's loop (on the integrator the two are
    #: the same). Otherwise it runs on sensed positions and a body's lag is analysed.
    on_setpoints: bool = False
    #: ``(dt, alpha, beta)`` it flies with when a flight picks it over the scenario's law
    #: (``polyform fly --law``; ``beta`` ``None`` for a law without momentum); ``None``: the
    #: scenario's gains.
    flight_gains: Optional[tuple] = None
    #: A law that passes places along the ring instead of velocities: its place function
    #: ``(q, q_prev, v, f_prev, step, dt) -> place`` (``laws.cascade_place``; arithmetic only,
    #: each coordinate alike, like the two functions above), which every executor runs in place
    #: of ``non_vertex`` and ``vertex`` for every robot of a counted chain through
    #: ``laws.cascade_law`` (the hop counts, who knows a place); a robot sends its place and
    #: hop count to its successor and its chain's step to its predecessor.
    cascade: Optional[Callable] = None

    def label(self, sigma: int, beta: float) -> str:
        """The law and its gains in words (refusals, figures).

        Examples
        --------
        >>> FORMATION_LAWS.get("paper").label(1, 0.0), FORMATION_LAWS.get("fast").label(1, 0.8)
        ('sigma=1', 'fast law, beta=0.8')
        """
        if self.momentum:
            return f"{self.name} law, beta={beta:g}"
        if self.name == "paper" or self.uses_sigma:
            return f"sigma={sigma}" if self.name == "paper" else f"{self.name} law, sigma={sigma}"
        return f"{self.name} law"


def paper_non_vertex(q, q_prev, q_next, v, v_prev, v_next, dt, gain, beta):
    """The paper's law (22) for a non-vertex robot: ``laws.midpoint_law``.

    Examples
    --------
    >>> float(paper_non_vertex(0.0, -1.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0))
    0.5
    """
    return midpoint_law(q, q_prev, q_next, v_prev, v_next, gain)


def paper_vertex(q, q_prev, v, v_prev, l_star, dt, gain, beta):
    """The paper's law (22) for a vertex robot: ``laws.vertex_law``.

    Examples
    --------
    >>> float(paper_vertex(0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.5, 0.0))
    0.0
    """
    return vertex_law(q, q_prev, v_prev, l_star, gain)


def _paper_radius(c, delta, sigma, beta):
    return spectral_radius(c, delta, sigma)


def _paper_limit(c, sigma, beta):
    return max_stable_delta(c, sigma)


def _fast_radius(c, delta, sigma, beta):
    return fast_spectral_radius(c, delta, beta)


def _fast_limit(c, sigma, beta):
    return fast_max_stable_delta(c, beta)


def _cascade_radius(c, delta, sigma, beta):
    # once every place is passed on, each robot's (q, v) follows its own place alone:
    # eigenvalues 0 and 1 - delta, whatever the chain (tests/test_cascade_law.py)
    return abs(1.0 - delta)


def _cascade_limit(c, sigma, beta):
    return 2.0


def _cascade_gains(n_chain: int) -> tuple[float, float]:
    return 1.0, 0.0


def _fast_gains(n_chain: int) -> tuple[float, float]:
    delta, beta, _ = fast_best_gains(n_chain)
    return delta, beta


#: The cascade law's gains in flight ``(dt, alpha, beta)``: ``alpha*dt = 1`` at 10 Hz (a place
#: reaches a drone one hop every 0.1 s; measured on crazyflie-7 in crazyflow, docs/safety.md).
CASCADE_FLIGHT_GAINS = (0.1, 10.0, None)
#: The fast law's gains in flight ``(dt, alpha, beta)``: measured best on crazyflie-7 in
#: crazyflow with its commands held under the flight's speed limit over ``1 + 2 x`` the body's
#: overshoot (docs/safety.md).
FAST_FLIGHT_GAINS = (0.08, 8.0, 0.35)

#: Every formation law, by name.
FORMATION_LAWS: Registry[FormationLaw] = Registry("formation law")

FORMATION_LAWS.register(FormationLaw(
    "paper", "the law (22): midpoint of the neighbours, vertex robots track r*/n",
    params=("sigma", "alpha", "dt"), non_vertex=paper_non_vertex, vertex=paper_vertex,
    uses_sigma=True, radius=_paper_radius, limit=_paper_limit, kernel="fused"))
FORMATION_LAWS.register(FormationLaw(
    "fast", "heavy-ball steps on predicted positions (beyond the paper; "
            "docs/beyond-the-paper.md)",
    params=("alpha", "dt", "beta"), non_vertex=laws.fast_midpoint_law, vertex=laws.fast_vertex_law,
    uses_sigma=False, momentum=True, radius=_fast_radius, limit=_fast_limit,
    best_gains=_fast_gains, knows="the same as the paper's law",
    sends="its velocity (flying: and its tracking error)", on_setpoints=True,
    flight_gains=FAST_FLIGHT_GAINS))

FORMATION_LAWS.register(FormationLaw(
    "cascade", "places passed down the ring from the anchor, one hop an instant (beyond the "
               "paper; docs/beyond-the-paper.md)",
    params=("alpha", "dt"), cascade=laws.cascade_place, uses_sigma=False,
    radius=_cascade_radius, limit=_cascade_limit, best_gains=_cascade_gains,
    knows="the paper's, and how many hops its place is from the anchor's",
    sends="its place relative to itself and its hop count (to its successor), its chain's "
          "step -r*/n (to its predecessor)", on_setpoints=True,
    flight_gains=CASCADE_FLIGHT_GAINS))


#: The estimation phase's law (3)/(16) in a law's form: every robot of a chain being counted
#: runs the midpoint law, whatever the formation law (not registered: it is no formation law).
ESTIMATION_LAW = FormationLaw("estimation", "the midpoint law of the estimation (3)/(16)",
                              non_vertex=paper_non_vertex, vertex=paper_vertex)


def formation_law(name: str) -> FormationLaw:
    """The registered law called ``name`` (an ``InputError`` naming the choices otherwise).

    Examples
    --------
    >>> formation_law("fast").about.split(" (")[0]
    'heavy-ball steps on predicted positions'
    """
    return FORMATION_LAWS.get(name)


def chain_checks_of(law: FormationLaw, modes, delta: float, sigma: int, beta: float):
    """``(spectral radius, largest stable delta)`` of one chain under ``law``, or ``None``
    for a law without an exact analysis.

    Examples
    --------
    >>> from polyformation.model.stability import formation_modes
    >>> r, lim = chain_checks_of(formation_law("paper"), formation_modes(3), 0.1, 1, 0.0)
    >>> bool(r < 1.0), round(lim, 4)
    (True, 1.0)
    """
    if law.radius is None or law.limit is None:
        return None
    c = np.asarray(modes, dtype=float)
    return float(law.radius(c, delta, sigma, beta)), float(law.limit(c, sigma, beta))
