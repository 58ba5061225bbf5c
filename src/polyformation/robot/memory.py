"""The robot program's memory and messages: the parameters every robot of a run is configured
with (``Params``), a robot's memory (``State``, one entry per robot along any leading axes) and
what robots send and receive at one instant (``Outbox``, ``Inbox``). ``robot.program`` is what
a robot does with them (and re-exports these names).

Examples
--------
>>> st = State.blank((2, 3))
>>> st.vu.shape, st.V.shape
((2, 3), (2, 3, 2))
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .. import defaults
from ..model.barrier import Safety
from ..model.estimators import EVENT_STRATEGIES, STRATEGIES, StopRule, strategy_sigma
from ..model.formation_laws import FORMATION_LAWS, FormationLaw

__all__ = ["Params", "State", "Inbox", "Outbox", "STALE_MESSAGES"]

#: What a robot of a chain being counted does with a message that is not from the current
#: instant (delayed, or the last one before some were lost): ``reuse`` it as it is, or
#: ``alternate`` it: a value ``a`` instants old is taken times ``(-1)^a``, since the counting
#: excitation alternates in sign at every instant.
STALE_MESSAGES = ("reuse", "alternate")


@dataclass(frozen=True)
class Params:
    """What every robot of a run is configured with (the same for all).

    A chain being counted runs on the formation's clock ``dt`` with the gain
    ``alpha_e = delta_e / dt`` and the excitation ``e dt_e / dt``, so that its motion per step
    is the estimation phase's (see ``make``).
    """

    dt: float
    alpha_e: float
    delta_e: float
    sigma_e: int
    strategy: str
    alpha_f: float
    sigma_f: int
    excitation: tuple
    rule: StopRule
    smoothing: int = 1
    est_cap: int = defaults.ESTIMATION_MAX_STEPS
    alternate: bool = False
    max_speed: float | None = None
    silence: int = defaults.SILENCE_TIMEOUT
    until_told: bool = False
    law_f: str = "paper"
    beta_f: float = 0.0
    #: The safety filter (``model.barrier.Safety``; beyond the paper), or none.
    safety: Safety | None = None

    @classmethod
    def make(cls, *, delta_e: float, dt: float, dt_e: float | None = None,
             strategy: str = defaults.ESTIMATION_STRATEGY, alpha_f: float = 0.0,
             sigma_f: int = 1, excitation=defaults.EXCITATION, rule: StopRule | None = None,
             smoothing: int = 1, est_cap: int = defaults.ESTIMATION_MAX_STEPS,
             stale_messages: str = "reuse", lossy: bool = False, max_speed=None,
             silence: int = defaults.SILENCE_TIMEOUT, until_told: bool = False,
             law_f: str = "paper", beta_f: float = 0.0,
             safety: Safety | None = None) -> "Params":
        """Parameters from the phases' settings.

        ``dt_e`` is the estimation's own sampling interval (the excitation is scaled by
        ``dt_e / dt``); ``lossy``: whether messages can be late or lost (the ``alternate``
        policy acts only then). With ``max_speed`` the excitation is at most half that speed,
        so that a settled counting response stays out of saturation. ``until_told``: a vertex
        robot whose estimate is final keeps its count but goes on counting until the phase is
        ended for all (the paper's phases; ``start_formation``). ``law_f``: the formation
        law, ``"paper"`` (22) or ``"fast"`` (``laws.fast_midpoint_law``, gain ``alpha_f`` and
        momentum ``beta_f``). ``safety``: every robot filters the velocity it is about to fly
        (``robot.safety.guard``).

        Examples
        --------
        >>> Params.make(delta_e=0.1, dt=0.2, dt_e=1.0).excitation
        (5.0, 0.0)
        """
        if stale_messages not in STALE_MESSAGES:
            raise ValueError(f"stale_messages must be one of {STALE_MESSAGES}, got "
                             f"{stale_messages!r}")
        if smoothing < 1:
            raise ValueError(f"smoothing must be >= 1, got {smoothing}")
        exc = np.broadcast_to(np.asarray(excitation, dtype=float), (2,))
        exc = exc * ((dt if dt_e is None else dt_e) / dt)
        if max_speed is not None:
            exc = exc * min(1.0, 0.5 * max_speed / max(float(np.linalg.norm(exc)), 1e-300))
        if float(np.linalg.norm(exc)) <= 0:
            raise ValueError("the excitation velocity must be non-zero")
        strategy = STRATEGIES.canonical(strategy)
        if strategy in EVENT_STRATEGIES:  # nothing alternates: a stale value is as it was
            stale_messages = "reuse"
        if law_f not in FORMATION_LAWS:
            raise ValueError(f"law_f must be one of {FORMATION_LAWS.names()}, got {law_f!r}")
        law_f = FORMATION_LAWS.canonical(law_f)
        return cls(dt=float(dt), alpha_e=delta_e / dt, delta_e=float(delta_e),
                   sigma_e=strategy_sigma(strategy), strategy=strategy, alpha_f=float(alpha_f),
                   sigma_f=int(sigma_f), excitation=(float(exc[0]), float(exc[1])),
                   rule=rule or StopRule(), smoothing=int(smoothing), est_cap=int(est_cap),
                   alternate=stale_messages == "alternate" and lossy, max_speed=max_speed,
                   silence=int(silence), until_told=bool(until_told), law_f=str(law_f),
                   beta_f=float(beta_f), safety=safety)

    @property
    def law(self) -> FormationLaw:
        """The formation law (``model.formation_laws``)."""
        return FORMATION_LAWS.get(self.law_f)

    @property
    def exc(self) -> np.ndarray:
        return np.asarray(self.excitation)

    @property
    def echo(self) -> bool:
        """Counting by an echo of motion (strategy ``echo``)."""
        return self.strategy == "echo"

    @property
    def token(self) -> bool:
        """Counting by a hop-count token (strategy ``token``)."""
        return self.strategy == "token"

    @property
    def virtual(self) -> np.ndarray:
        """The virtual velocity a vertex robot starts a count with: the excitation (in an
        echo round none: it calls, against the excitation, ``laws.ECHO_CALL_AFTER`` instants
        later)."""
        return 0.0 * self.exc if self.echo else self.exc

    @property
    def pulse(self) -> float:
        """How far [m] a robot steps in an echo round: one interval at the excitation."""
        return self.exc_norm * self.dt

    @property
    def exc_norm(self) -> float:
        x, y = self.excitation
        return math.sqrt(x * x + y * y)  # as np.linalg.norm computes it


_VECTORS = ("V", "virt", "lockin", "heard", "up_r_star", "raw_p", "raw_s", "rp_v", "rs_v",
            "rp_old", "rs_old")


@dataclass
class State:
    """The memory of robots, one entry per robot along the leading axes.

    Own: ``V`` velocity it reports, ``virt`` virtual velocity (while counting), ``vu`` / ``vd``
    versions of the chain that ends / starts at it (equal for a non-vertex robot), ``count``
    its chain count, ``is_vertex``, ``is_anchor``, ``up_r_star`` (the ``r*`` it tracks from its
    predecessor vertex). Counting: ``nhat``, ``run`` (stopping rule), ``started``, ``last_x``,
    ``lockin``, ``heard``, ``samples``, ``trigger``. Heard: ``raw_p``/``raw_s`` (last value
    from the predecessor/successor), ``age_p``/``age_s`` (instants since it was sent),
    ``rp_ver``/``rs_ver`` (their versions), ``rp_v``/``rs_v`` (what the laws hear now),
    ``rp_old``/``rs_old`` (the previous instant's, for sigma = 2), ``fresh_p``. Counting by
    events (beyond the paper): ``tok`` the token it sends, ``tok_p`` the last one heard from
    its predecessor (strategy ``token``); ``stage``, ``clock``, ``wave_ver`` (the round they
    belong to), ``base_p``/``base_s`` (relative positions at the round's start, averaged
    over ``n_base`` readings while all is still), ``hit_p``/``hit_s`` (the last reading said
    the neighbour is out) and ``out_p``/``out_s`` (confirmed by two), ``disp`` (its own
    displacement in pulses), ``t_first`` (a vertex robot's clock when its predecessor stepped
    out) and ``echo`` (the count it read, ``-1``: a broken echo) (strategy ``echo``). The
    safety filter (beyond the paper): ``stuck`` (instants it has been held up), ``acted`` and
    ``blocked`` (instants the filter changed its velocity, and found no velocity that met
    every constraint). A formation law that passes places on (``law.cascade``, beyond the
    paper): ``f_out`` and ``hop`` (its place relative to where it will be, and how many hops
    that place is from the anchor's, for its successor), ``s_out`` (its chain's step, for its
    predecessor).
    """

    V: np.ndarray
    virt: np.ndarray
    vu: np.ndarray
    vd: np.ndarray
    count: np.ndarray
    is_vertex: np.ndarray
    is_anchor: np.ndarray
    up_r_star: np.ndarray
    nhat: np.ndarray
    run: np.ndarray
    started: np.ndarray
    last_x: np.ndarray
    lockin: np.ndarray
    heard: np.ndarray
    samples: np.ndarray
    trigger: np.ndarray
    raw_p: np.ndarray
    raw_s: np.ndarray
    age_p: np.ndarray
    age_s: np.ndarray
    rp_ver: np.ndarray
    rs_ver: np.ndarray
    rp_v: np.ndarray
    rs_v: np.ndarray
    rp_old: np.ndarray
    rs_old: np.ndarray
    fresh_p: np.ndarray
    tok: np.ndarray
    tok_p: np.ndarray
    stage: np.ndarray
    clock: np.ndarray
    wave_ver: np.ndarray
    base_p: np.ndarray
    base_s: np.ndarray
    disp: np.ndarray
    t_first: np.ndarray
    echo: np.ndarray
    n_base: np.ndarray
    hit_p: np.ndarray
    hit_s: np.ndarray
    out_p: np.ndarray
    out_s: np.ndarray
    stuck: np.ndarray
    acted: np.ndarray
    blocked: np.ndarray
    f_out: np.ndarray = None
    s_out: np.ndarray = None
    hop: np.ndarray = None

    @classmethod
    def blank(cls, shape) -> "State":
        """Robots at rest that know nothing yet (version 0, no role)."""
        shape = tuple(shape)
        z2 = lambda: np.zeros(shape + (2,))  # noqa: E731
        zi = lambda: np.zeros(shape, dtype=np.int64)  # noqa: E731
        zb = lambda: np.zeros(shape, dtype=bool)  # noqa: E731
        return cls(V=z2(), virt=z2(), vu=zi(), vd=zi(), count=zi(), is_vertex=zb(),
                   is_anchor=zb(), up_r_star=z2(), nhat=np.full(shape, -1, dtype=np.int64),
                   run=zi(), started=zi(), last_x=np.full(shape, np.nan), lockin=z2(),
                   heard=z2(), samples=zi(), trigger=np.full(shape, "start", dtype=object),
                   raw_p=z2(), raw_s=z2(), age_p=zi(), age_s=zi(), rp_ver=zi(), rs_ver=zi(),
                   rp_v=z2(), rs_v=z2(), rp_old=z2(), rs_old=z2(), fresh_p=zb(), tok=zi(),
                   tok_p=zi(), stage=zi(), clock=zi(), wave_ver=zi(), base_p=z2(), base_s=z2(),
                   disp=np.zeros(shape), t_first=np.full(shape, -1, dtype=np.int64),
                   echo=zi(), n_base=zi(), hit_p=zb(), hit_s=zb(), out_p=zb(), out_s=zb(),
                   stuck=zi(), acted=zi(), blocked=zi(), f_out=z2(), s_out=z2(), hop=zi())

    def take(self, index) -> "State":
        """A copy of the robots at ``index`` (any NumPy index of the leading axes)."""
        return State(**{f.name: np.array(getattr(self, f.name)[index])
                        for f in dataclasses.fields(self)})

    def put(self, index, other: "State") -> None:
        """Write ``other`` into the robots at ``index``."""
        for f in dataclasses.fields(self):
            getattr(self, f.name)[index] = getattr(other, f.name)


@dataclass
class Outbox:
    """What robots send at one instant: a velocity and a chain version towards each side (a
    vertex robot that counts its chain sends its virtual velocity to its predecessor; in an
    echo round, also to its successor), and the hop-count token towards the successor
    (strategy ``token``; 0 otherwise). ``v`` is the velocity the robot flies now."""

    v_succ: np.ndarray
    v_pred: np.ndarray
    ver_succ: np.ndarray
    ver_pred: np.ndarray
    tok_succ: np.ndarray | None = None
    v: np.ndarray | None = None

    FIELDS = ("v_succ", "v_pred", "ver_succ", "ver_pred", "tok_succ", "v")


@dataclass
class Inbox:
    """What arrived at one instant, from each side: whether anything did (``ok_p``, ``ok_s``),
    the velocity, the chain version and the age of the message (instants since it was sent;
    ``age_s``, if given, is the successor's and ``age`` the predecessor's). ``None`` for an
    instant at which nothing can have arrived yet."""

    ok_p: np.ndarray
    ok_s: np.ndarray
    v_p: np.ndarray
    v_s: np.ndarray
    ver_p: np.ndarray
    ver_s: np.ndarray
    age: np.ndarray | int = 0
    age_s: np.ndarray | int | None = None
    tok_p: np.ndarray | int = 0

    @classmethod
    def one(cls, box_from_pred=None, box_from_succ=None, age: int = 0) -> "Inbox":
        """One robot's inbox: ``(velocity, version)`` (or ``(velocity, version, token)`` from
        the predecessor) from each side, or ``None`` where nothing arrived.

        Examples
        --------
        >>> Inbox.one((np.array([1.0, 0.0]), 3)).ok_p.tolist(), Inbox.one().ok_s.tolist()
        ([True], [False])
        """
        def side(box):
            if box is None:
                return np.zeros(1, dtype=bool), np.zeros((1, 2)), np.zeros(1, dtype=np.int64)
            v, ver = box[:2]
            return (np.ones(1, dtype=bool), np.asarray(v, dtype=float).reshape(1, 2),
                    np.full(1, int(ver), dtype=np.int64))

        okp, vp, verp = side(box_from_pred)
        oks, vs, vers = side(box_from_succ)
        tok = int(box_from_pred[2]) if box_from_pred is not None and len(box_from_pred) > 2 else 0
        return cls(okp, oks, vp, vs, verp, vers, age, tok_p=np.full(1, tok, dtype=np.int64))
