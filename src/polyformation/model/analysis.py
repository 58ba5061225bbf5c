"""Stability reports for one chain and stability checks for a whole ring.

``stability_report`` answers "is this chain stable with these parameters, how far is the paper's
sufficient bound from the truth, what is the largest stable and the best ``alpha * dt``, and how many
steps should convergence take". ``check_ring`` applies the exact test to every chain of a
scenario and ``require_stable`` refuses an unstable run with the chain and the limit named.

Examples
--------
>>> rep = stability_report("estimation", 20, 0.5, 0.01, sigma=1)
>>> rep.stable, rep.paper_bound_holds, rep.max_stable_delta
(True, True, 1.0)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from .. import defaults
from ..errors import UnstableError
from .estimators import steady_ratio
from . import body_model, lag
from .body_model import BodyResponse
from .formation_laws import FORMATION_LAWS, chain_checks_of
from .ring import Ring
from .stability import (
    best_delta,
    formation_modes,
    last_chain_modes,
    max_stable_delta,
    paper_bound,
    path_modes,
    predicted_steps,
    spectral_radius,
)

__all__ = ["StabilityReport", "stability_report", "ChainCheck", "check_ring", "require_stable",
           "require_stable_on_body"]

PHASES = ("estimation", "formation")


@dataclass
class StabilityReport:
    """Exact stability of one chain, beside the paper's bound.

    Attributes
    ----------
    phase : ``"estimation"`` or ``"formation"``.
    robots : int
        Estimation: the paper's ``n`` (``n' = n - 1`` robots move). Formation: robots in the chain
        including its vertex robot.
    sigma : 1 or 2.
    delta : ``alpha * dt``.
    spectral_radius : exact, from the per-mode polynomials.
    stable : ``spectral_radius < 1``.
    paper_bound : the paper's sufficient bound on ``delta`` (Theorem 1 or 3).
    paper_bound_holds : ``delta < paper_bound``.
    max_stable_delta : stable exactly for ``0 < delta < max_stable_delta``.
    best_delta, best_spectral_radius : the ``delta`` that minimizes the spectral radius.
    predicted_steps : steps for the slowest mode to shrink a unit transient to what the phase
        needs: the ratio precision that rounding needs (estimation) or the tolerance (formation);
        ``None`` if unstable. Ignores transient growth, so it is a lower estimate.
    """

    phase: str
    robots: int
    sigma: int
    alpha: float
    dt: float
    delta: float
    spectral_radius: float
    stable: bool
    paper_bound: float
    paper_bound_holds: bool
    max_stable_delta: float
    best_delta: float
    best_spectral_radius: float
    predicted_steps: int | None

    def to_dict(self) -> dict:
        """JSON-ready dictionary (infinite limits become ``None``)."""
        d = asdict(self)
        for k, val in d.items():
            if isinstance(val, float) and not math.isfinite(val):
                d[k] = None
        return d


def _modes(phase: str, robots: int):
    if phase == "estimation":
        return path_modes(robots - 1), paper_bound(robots - 1, 1), paper_bound(robots - 1, 2)
    if phase == "formation":
        return formation_modes(robots), paper_bound(robots, 1), paper_bound(robots, 2)
    raise ValueError(f"phase must be one of {PHASES}, got {phase!r}")


def estimation_margin(robots: int, delta: float, sigma: int, band: float = defaults.STOP_BAND):
    """Relative precision of the measured ratio needed to keep the estimate within ``band`` of
    ``robots`` (the smaller of the two sides).

    Examples
    --------
    >>> estimation_margin(20, 0.005, 2) < estimation_margin(5, 0.005, 2)
    True
    """
    strategy = "latest" if sigma == 1 else "two-instant"
    r0 = steady_ratio(robots, delta, strategy)
    if r0 == 0.0:
        return 1.0
    diffs = [abs(steady_ratio(robots + s * band, delta, strategy) - r0) for s in (-1, 1)]
    return min(diffs) / r0


def stability_report(
    phase: str,
    robots: int,
    alpha: float,
    dt: float,
    sigma: int,
    tolerance: float = defaults.FORMATION_TOLERANCE,
) -> StabilityReport:
    """Exact stability analysis of one chain.

    Examples
    --------
    >>> rep = stability_report("formation", 20, 0.5, 0.05, sigma=2)
    >>> rep.stable, round(rep.max_stable_delta, 6)
    (False, 0.003083)
    """
    if sigma not in (1, 2):
        raise ValueError(f"sigma must be 1 or 2, got {sigma!r}")
    min_robots = 2 if phase == "estimation" else 1
    if robots < min_robots:
        raise ValueError(f"robots must be >= {min_robots} for the {phase} phase, got {robots}")
    c, b1, b2 = _modes(phase, robots)
    delta = alpha * dt
    rho = spectral_radius(c, delta, sigma)
    bound = b1 if sigma == 1 else b2
    bd, br = best_delta(c, sigma)
    if phase == "estimation":
        reduction = estimation_margin(robots, delta, sigma)
    else:
        reduction = tolerance
    return StabilityReport(
        phase=phase,
        robots=int(robots),
        sigma=int(sigma),
        alpha=float(alpha),
        dt=float(dt),
        delta=float(delta),
        spectral_radius=float(rho),
        stable=bool(rho < 1.0),
        paper_bound=float(bound),
        paper_bound_holds=bool(delta < bound),
        max_stable_delta=float(max_stable_delta(c, sigma)),
        best_delta=float(bd),
        best_spectral_radius=float(br),
        predicted_steps=predicted_steps(rho, reduction),
    )


@dataclass
class ChainCheck:
    """Exact stability of one chain of a ring in one phase."""

    chain: int
    robots: int
    phase: str
    sigma: int
    delta: float
    spectral_radius: float
    max_stable_delta: float
    law: str = "paper"
    beta: float = 0.0

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def check_ring(
    ring: Ring,
    *,
    estimation_sigma: int | None,
    estimation_delta: float | None,
    formation_sigma: int,
    formation_delta: float,
    formation_law: str = "paper",
    formation_beta: float = 0.0,
) -> list[ChainCheck]:
    """Exact stability of every chain in both phases.

    Estimation: chain ``i`` has ``n^s_i - 1`` moving robots between two still vertex robots.
    Formation: the ring is a cascade of chains (block lower-triangular), so its spectrum is the
    union of the chains' spectra: ``A_f`` of ``n^s_i`` robots for ``i < m - 1``, and for the last
    chain (it ends at the anchor) the path of its ``n^s_{m-1} - 1`` non-vertex robots.

    Examples
    --------
    >>> ring = Ring(7, (0, 2, 5))
    >>> checks = check_ring(ring, estimation_sigma=1, estimation_delta=0.1,
    ...                     formation_sigma=1, formation_delta=0.06)
    >>> all(c.stable for c in checks), len(checks)
    (True, 6)
    """
    out: list[ChainCheck] = []
    sizes = ring.chain_sizes
    if estimation_sigma is not None:
        for i, size in enumerate(sizes):
            c = path_modes(int(size) - 1)
            out.append(ChainCheck(i, int(size), "estimation", estimation_sigma, estimation_delta,
                                  spectral_radius(c, estimation_delta, estimation_sigma),
                                  max_stable_delta(c, estimation_sigma)))
    law = FORMATION_LAWS.get(formation_law)
    sigma = int(formation_sigma) if law.uses_sigma else 1
    b = float(formation_beta) if law.momentum else 0.0
    for i, size in enumerate(sizes):
        c = formation_modes(int(size)) if i < ring.m - 1 else last_chain_modes(int(size))
        exact = chain_checks_of(law, c, formation_delta, sigma, b)
        if exact is None:  # a law without an exact analysis: nothing to check
            continue
        out.append(ChainCheck(i, int(size), "formation", sigma, formation_delta, *exact,
                              law=law.name, beta=b))
    return out


def require_stable(ring: Ring, checks: list[ChainCheck]) -> None:
    """Raise ``UnstableError`` naming the first unstable chain and its limit.

    Examples
    --------
    >>> ring = Ring(120, (1, 21, 41, 61, 81, 101))
    >>> checks = check_ring(ring, estimation_sigma=None, estimation_delta=None,
    ...                     formation_sigma=2, formation_delta=0.025)
    >>> try:
    ...     require_stable(ring, checks)
    ... except UnstableError as e:
    ...     print(str(e)[:60])
    unstable: chain 0 (robots 1..20, 20 robots) in the formation
    """
    for chk in checks:
        if not chk.stable:
            law = (FORMATION_LAWS.get(chk.law).label(chk.sigma, chk.beta)
                   if chk.phase == "formation" else f"sigma={chk.sigma}")
            raise UnstableError(
                f"unstable: {ring.describe_chain(chk.chain)} in the {chk.phase} phase "
                f"({law}) has spectral radius {chk.spectral_radius:.6f} at "
                f"alpha*dt={chk.delta:g}; it is stable only for alpha*dt < "
                f"{chk.max_stable_delta:.6g} (--force runs it anyway)"
            )


def require_stable_on_body(ring: Ring, checks: list[ChainCheck], dt: dict,
                           response: BodyResponse, body: str, *,
                           setpoints: bool = False) -> None:
    """``require_stable`` on a body with the closed loop ``response``: every chain of
    ``checks`` (each phase's interval in ``dt``) analysed with the body's fitted tracking
    loop (``model.body_model``) or, without one, a first-order lag of ``response.lag_s``
    (``model.lag``), and an ``UnstableError`` naming the first unstable one and its largest
    stable ``alpha*dt`` there. ``setpoints``: the formation law runs on the drones' setpoints
    (the body is outside its loop), so only the estimation is checked. Laws without an
    analysis on bodies are skipped.

    Examples
    --------
    >>> ring = Ring(7, (0, 2, 5))
    >>> checks = check_ring(ring, estimation_sigma=None, estimation_delta=None,
    ...                     formation_sigma=1, formation_delta=0.8)
    >>> require_stable(ring, checks)  # stable on the integrator
    >>> try:
    ...     require_stable_on_body(ring, checks, {"formation": 0.2},
    ...                            BodyResponse(0.2, 0.0, 5.0), "lagging")
    ... except UnstableError as e:
    ...     print(str(e)[:73])
    unstable on the lagging body (lag 0.2 s): chain 0 (robots 0..1, 2 robots)
    """
    track = response.tracking
    for chk in checks:
        law = chk.law if chk.phase == "formation" else "paper"
        if law not in lag.LAWS or (setpoints and chk.phase == "formation"):
            continue
        size = chk.robots
        if chk.phase == "estimation":
            c = path_modes(size - 1)
        else:
            c = formation_modes(size) if chk.chain < ring.m - 1 else last_chain_modes(size)
        h, how = dt[chk.phase], dict(beta=chk.beta, sigma=chk.sigma)
        if track is not None:
            r = body_model.spectral_radius(law, c, chk.delta, h, track, **how)
        else:
            r = lag.lag_spectral_radius(law, c, chk.delta, h, response.lag_s, **how)
        if r < 1.0:
            continue
        top = (body_model.max_stable_delta(law, c, h, track, **how) if track is not None
               else lag.max_stable_delta(law, c, h, response.lag_s, **how))
        name = (FORMATION_LAWS.get(law).label(chk.sigma, chk.beta)
                if chk.phase == "formation" else f"sigma={chk.sigma}")
        loop = (f"tracking loop {track.omega:.2f} rad/s, damping {track.zeta:.2f}, delay "
                f"{track.delay:.2f} s" if track is not None else f"lag {response.lag_s:g} s")
        raise UnstableError(
            f"unstable on the {body} body ({loop}): {ring.describe_chain(chk.chain)} in the "
            f"{chk.phase} phase ({name}) has spectral radius {r:.6f} at alpha*dt="
            f"{chk.delta:g}; on this body it is stable only for alpha*dt < {top:.6g} "
            f"(--force flies anyway)")


def check_one_chain(robots: int, strategy: str, alpha: float, dt: float, *,
                    max_steps: int = defaults.ESTIMATION_MAX_STEPS, force: bool = False):
    """The checks of ``polyform estimate`` (one chain of ``robots`` robots, Section III):
    valid inputs, then the exact stability of its estimation (``require_stable``). Returns the
    chain's spectral radius, or ``None`` for a strategy that counts by events (no dynamics to
    be unstable: robots step and step back).

    Examples
    --------
    >>> round(check_one_chain(5, "latest", 0.1, 1.0), 6)
    0.910008
    >>> try:
    ...     check_one_chain(5, "latest", 5.0, 1.0)
    ... except UnstableError as e:
    ...     print(str(e)[:58])
    unstable: chain 0 (robots 0..4, 5 robots) in the estimatio
    """
    from ..errors import InputError
    from .estimators import STRATEGIES

    if robots < 2:
        raise InputError(f"--robots must be >= 2, got {robots}")
    kind = STRATEGIES.get(strategy)
    for value, name in ((alpha, "--alpha"), (dt, "--dt")):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a finite number > 0, got {value:g}")
    if not 1 <= max_steps <= defaults.MAX_ESTIMATION_STEPS:
        raise InputError(f"--max-steps must be in 1..{defaults.MAX_ESTIMATION_STEPS:,}, got "
                         f"{max_steps}")
    if kind.events:
        return None
    ring = Ring.single_chain(robots)
    checks = check_ring(ring, estimation_sigma=kind.sigma, estimation_delta=alpha * dt,
                        formation_sigma=1, formation_delta=0.0)
    est = [c for c in checks if c.phase == "estimation" and c.chain == 0]
    if not force:
        require_stable(ring, est)
    return est[0].spectral_radius
