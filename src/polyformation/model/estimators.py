"""Chain-size estimators (Theorems 2 and 4) and the online stopping rule (Remark 2).

A vertex robot measures ``ratio = |v_{n'}(k)| / |v_n(k)|`` (its predecessor's velocity over its own
virtual velocity) and turns it into a real-valued estimate of its chain's size ``n = n' + 1``:

* ``latest`` (Theorem 2, sigma = 1): ``n' = ln(fbar(n')/fbar(1)) / ln(fbar(2)/fbar(1)) + 1`` with
  ``f(n') = 2 ratio`` and ``fbar(d) = (f(d) - rho_1) / (f(d) - rho_2)``;
* ``two-instant`` (Theorem 4 corrected, sigma = 2): ``n' = (1+beta) ratio / (1 - (1+beta) ratio)``;
* ``two-instant-as-printed`` (Theorem 4 as printed, sigma = 2 dynamics): ``(1-beta)`` in place of
  ``(1+beta)``. Biased; kept only for comparison.

Here ``beta = alpha dt / 2 = delta / 2``.

Beyond the paper, two strategies count by events instead of a steady ratio, so they have no
formula from a ratio and no stopping window: the vertex robot declares the exact integer at
the event itself.

* ``echo`` (an echo of motion, the paper's sensing only; formerly ``fast``): the vertex
  robot calls its
  predecessor; every robot of the chain steps one pulse out after its successor did, and
  back after its predecessor came back (``laws.relay_law``). The vertex robot times its
  predecessor's step out and back: ``echo_count``. About ``6 n`` steps.
* ``token`` (a hop-count token, one integer per message: a digital message the paper does
  not use): ``laws.token_law``. About ``n`` steps.

The stopping rule (``StopRule``) decides from the robot's own estimates alone when to stop
updating: the estimate must stay within ``band`` of one integer ``N`` for ``W(N)`` consecutive
steps, where ``W(N) = max(min_window, 4 N, ceil(window_factor * tau))`` and ``tau = 1/(1 - rho)`` is
the slowest time constant, in steps, of a chain of ``N - 1``, ``N`` or ``N + 1`` robots (the robot
knows ``alpha`` and ``dt``, so it can compute ``rho`` exactly; see ``stability``). Over ``W`` steps
the transient shrinks by ``exp(-window_factor)`` at least, so an estimate that is still drifting
towards another integer leaves the band before the window closes. The final estimate is ``N``.

Examples
--------
>>> r = steady_ratio(20, 0.005, "two-instant")
>>> round(float(estimate_count(r, 0.005, "two-instant")), 9)
20.0
>>> round(float(estimate_count(r, 0.005, "two-instant-as-printed")), 2)
18.27
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .. import defaults
from .registry import Registry, Variant
from .stability import estimation_spectral_radius

__all__ = [
    "STRATEGY_SIGMA",
    "strategy_sigma",
    "latest_roots",
    "latest_f",
    "latest_nprime",
    "two_instant_nprime",
    "two_instant_as_printed_nprime",
    "estimate_count",
    "steady_ratio",
    "StopRule",
    "stop_update",
    "EVENT_STRATEGIES",
    "EVENT_LABELS",
    "STRATEGIES",
    "CountingStrategy",
    "ECHO_STEPS_PER_ROBOT",
    "echo_count",
]

@dataclass(frozen=True)
class CountingStrategy(Variant):
    """A counting strategy: ``sigma``, the estimation dynamics it runs (1: latest
    measurements, 2: last two instants; the event strategies move no robot by the midpoint
    law while counting, and 1 keeps every stability check of the phase trivial); ``events``:
    whether it counts by events (exact at the event, beyond the paper), and what it is in a
    few words (``label``, for reports).

    Examples
    --------
    >>> STRATEGIES.get("two-instant").sigma, STRATEGIES.get("token").events
    (2, True)
    """

    sigma: int = 1
    events: bool = False
    label: str = ""


#: Every counting strategy, by name (the scenario's ``[estimation] strategy``).
STRATEGIES: Registry[CountingStrategy] = Registry("strategy")
STRATEGIES.register(CountingStrategy(
    "latest", "Theorem 2: the latest measurements", sigma=1, label="Theorem 2"))
STRATEGIES.register(CountingStrategy(
    "two-instant", "Theorem 4 (corrected): the last two instants", sigma=2,
    label="Theorem 4, corrected"))
STRATEGIES.register(CountingStrategy(
    "two-instant-as-printed", "Theorem 4 as printed in the paper (biased; kept for comparison)",
    sigma=2, label="Theorem 4 as printed"))
STRATEGIES.register(CountingStrategy(
    "echo", "an echo of motion (beyond the paper; the paper's sensing only)", events=True,
    aliases=("fast",),
    label="an echo of motion (beyond the paper; the paper's sensing only)"))
STRATEGIES.register(CountingStrategy(
    "token", "a hop-count token (beyond the paper; one integer a message)", events=True,
    label="a hop-count token (beyond the paper; one integer per message, a digital message "
          "the paper does not use)"))

#: Which estimation dynamics (sigma) each strategy runs (``STRATEGIES``).
STRATEGY_SIGMA = {s.name: s.sigma for s in STRATEGIES}
#: Strategies that count by events (exact at the event), beyond the paper.
EVENT_STRATEGIES = tuple(s.name for s in STRATEGIES if s.events)
#: What each event strategy is, in a few words (for reports).
EVENT_LABELS = {s.name: s.label for s in STRATEGIES if s.events}
#: Instants the echo of an ``echo`` round takes per robot of the chain beyond the first: three
#: for the step out to be flown and confirmed by two readings, three for the step back.
ECHO_STEPS_PER_ROBOT = 6


def strategy_sigma(strategy: str) -> int:
    """The sigma of a strategy's estimation law (1: latest measurements, 2: last two instants).

    Examples
    --------
    >>> strategy_sigma("two-instant")
    2
    """
    return STRATEGIES.get(strategy).sigma


def latest_roots(delta: float) -> tuple[float, float]:
    """``rho_{1,2} = (2(1+beta) +- 4 sqrt(beta)) / (1-beta)^2``, the fixed points of (3.30).

    Examples
    --------
    >>> [round(x, 4) for x in latest_roots(0.005)]
    [2.2161, 1.8141]
    """
    b = delta / 2.0
    s = 4.0 * math.sqrt(b)
    d = (1.0 - b) ** 2
    return (2.0 * (1.0 + b) + s) / d, (2.0 * (1.0 + b) - s) / d


def latest_f(d: int, delta: float) -> float:
    """``f(d)``: last entry of ``M(d)^{-1}`` by the recurrence (3.30), ``f(0) = 0``.

    Examples
    --------
    >>> round(latest_f(1, 0.005), 6)  # 1 / (1 + beta)
    0.997506
    """
    b = delta / 2.0
    k = (1.0 - b) ** 2 / 4.0
    f = 0.0
    for _ in range(int(d)):
        f = 1.0 / (1.0 + b - k * f)
    return f


def _fbar(f, delta: float):
    r1, r2 = latest_roots(delta)
    return (f - r1) / (f - r2)


def latest_nprime(ratio, delta: float):
    """Theorem 2: ``n'`` from the measured ratio (NaN where the logarithm is undefined).

    Examples
    --------
    >>> round(float(latest_nprime(latest_f(7, 0.005) / 2, 0.005)), 9)
    7.0
    """
    ratio = np.asarray(ratio, dtype=float)
    fb1 = _fbar(latest_f(1, delta), delta)
    fb2 = _fbar(latest_f(2, delta), delta)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = _fbar(2.0 * ratio, delta) / fb1
        out = np.where(q > 0.0, np.log(np.where(q > 0.0, q, 1.0)) / math.log(fb2 / fb1) + 1.0,
                       np.nan)
    return out


def two_instant_nprime(ratio, delta: float):
    """Theorem 4, corrected: ``n' = (1+beta) rho / (1 - (1+beta) rho)`` (NaN where undefined).

    Examples
    --------
    >>> round(float(two_instant_nprime(19 / (20 * 1.0025), 0.005)), 9)
    19.0
    """
    return _rational(np.asarray(ratio, dtype=float) * (1.0 + delta / 2.0))


def two_instant_as_printed_nprime(ratio, delta: float):
    """Theorem 4 as printed: ``n' = (1-beta) rho / (1 - (1-beta) rho)`` (biased).

    Examples
    --------
    >>> round(float(two_instant_as_printed_nprime(19 / (20 * 1.0025), 0.005)), 2)
    17.27
    """
    return _rational(np.asarray(ratio, dtype=float) * (1.0 - delta / 2.0))


def _rational(x):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((x >= 0.0) & (x < 1.0), x / (1.0 - x), np.nan)


_NPRIME = {
    "latest": latest_nprime,
    "two-instant": two_instant_nprime,
    "two-instant-as-printed": two_instant_as_printed_nprime,
}


def echo_count(out_to_back):
    """The chain size from the echo of an ``echo`` round: the instants between the vertex
    robot sensing its predecessor step out and sensing it back, ``6 (n - 1)``. ``-1`` where
    that time is not a whole echo (the round is then counted again).

    Examples
    --------
    >>> echo_count(np.array([6, 114, 5])).tolist()
    [2, 20, -1]
    """
    t = np.asarray(out_to_back)
    ok = (t > 0) & (t % ECHO_STEPS_PER_ROBOT == 0)
    return np.where(ok, t // ECHO_STEPS_PER_ROBOT + 1, -1)


def estimate_count(ratio, delta: float, strategy: str):
    """Real-valued estimate of the chain size ``n = n' + 1`` from the measured ratio.

    Examples
    --------
    >>> round(float(estimate_count(0.0, 0.005, "latest")), 12)  # predecessor is a vertex robot
    1.0
    """
    strategy = STRATEGIES.canonical(strategy)
    if strategy in EVENT_STRATEGIES:
        raise ValueError(f"strategy {strategy!r} counts by events, not from a ratio")
    return _NPRIME[strategy](ratio, delta) + 1.0


def steady_ratio(count: float, delta: float, strategy: str) -> float:
    """The steady ratio ``|v_{n'}|/|v_n|`` that a chain of ``count`` robots produces under the
    strategy's dynamics (``count`` may be fractional: the formulas' continuous extension).

    Examples
    --------
    >>> round(steady_ratio(2, 0.005, "latest"), 6)  # f(1) / 2
    0.498753
    """
    nprime = float(count) - 1.0
    strategy = STRATEGIES.canonical(strategy)
    if strategy in EVENT_STRATEGIES:
        raise ValueError(f"strategy {strategy!r} counts by events, it has no steady ratio")
    if strategy_sigma(strategy) == 2:
        return nprime / ((nprime + 1.0) * (1.0 + delta / 2.0))
    r1, r2 = latest_roots(delta)
    fb1 = _fbar(latest_f(1, delta), delta)
    fb2 = _fbar(latest_f(2, delta), delta)
    fb = fb1 * (fb2 / fb1) ** (nprime - 1.0)
    return 0.5 * (r1 - fb * r2) / (1.0 - fb)


@dataclass(frozen=True)
class StopRule:
    """Remark 2 made concrete: when a vertex robot stops updating its estimate.

    Parameters
    ----------
    band : float
        The estimate must stay within ``band`` of one integer (``< 0.5``).
    window_factor : float
        Window length in slowest time constants of the chain the estimate points to.
    min_window : int
        Shortest window, in steps.

    Examples
    --------
    >>> StopRule().window(1, 0.1, 1)
    50
    >>> StopRule().window(20, 0.005, 1)
    599
    """

    band: float = defaults.STOP_BAND
    window_factor: float = defaults.STOP_WINDOW_FACTOR
    min_window: int = defaults.STOP_MIN_WINDOW

    def __post_init__(self) -> None:
        if not (0.0 < self.band < 0.5):
            raise ValueError(f"stop band must be in (0, 0.5), got {self.band}")
        if not (self.window_factor > 0.0 and math.isfinite(self.window_factor)):
            raise ValueError(f"stop window factor must be positive, got {self.window_factor}")
        if self.min_window < 1:
            raise ValueError(f"stop min window must be >= 1, got {self.min_window}")

    def window(self, count: int, delta: float, sigma: int) -> int:
        """Consecutive in-band steps needed before an estimate ``count`` is declared final."""
        return _window(int(count), float(delta), int(sigma), self.window_factor, self.min_window)

    def windows(self, counts: np.ndarray, delta: float, sigma: int) -> np.ndarray:
        """``window`` for an array of integer estimates (``-1`` means no estimate)."""
        counts = np.asarray(counts)
        out = np.full(counts.shape, sys.maxsize, dtype=np.int64)
        for c in np.unique(counts):
            if c >= 1:
                out[counts == c] = self.window(int(c), delta, sigma)
        return out

    def remaining(self, nhat, run, delta: float, sigma: int, lag: int = 0) -> np.ndarray:
        """In-band steps each estimating robot still needs before its estimate ``nhat`` may
        be declared final, having stayed in band ``run`` steps (``min_window`` where it has no
        estimate; ``lag`` more steps on every window, as smoothing asks); at most ``2**40``.

        Examples
        --------
        >>> StopRule().remaining(np.array([1, -1]), np.array([10, 0]), 0.1, 1).tolist()
        [40, 50]
        """
        nhat, run = np.asarray(nhat), np.asarray(run)
        need = np.full(nhat.shape, self.min_window, dtype=np.int64)
        inband = nhat >= 1
        if inband.any():
            win = np.minimum(self.windows(nhat[inband], delta, sigma), 2**40) + lag
            need[inband] = np.minimum(win, 2**40) - run[inband]
        return need

    def shortest_window(self, delta: float, sigma: int) -> int:
        """The shortest window of any count: no estimate can be declared final after fewer
        in-band steps (every window is at least ``max(min_window, 4 c)``, so the search ends;
        so does it at the first count with no stable chain near it).

        Examples
        --------
        >>> StopRule().shortest_window(0.1, 1)
        50
        """
        best, c = sys.maxsize, 1
        while best > max(self.min_window, 4 * c):
            w = self.window(c, delta, sigma)
            if w == sys.maxsize:  # no chain of c - 1 robots or more is stable
                break
            best = min(best, w)
            c += 1
        return best

    def earliest(self, nhat, run, delta: float, sigma: int, lag: int = 0) -> np.ndarray:
        """The fewest steps before each estimating robot may stop, on any count: its
        ``remaining`` steps if its estimate stays where it is, and at most the shortest window
        of any count (plus ``lag``), since its estimate may move to another count at the next
        step. A caller that steps no further than the largest of these over the robots still
        counting never steps past the instant the last of them stops.

        Examples
        --------
        >>> StopRule().earliest(np.array([30, -1]), np.array([0, 0]), 0.1, 1).tolist()
        [50, 50]
        """
        need = self.remaining(nhat, run, delta, sigma, lag)
        return np.minimum(need, self.shortest_window(delta, sigma) + lag)


@lru_cache(maxsize=4096)
def _window(count: int, delta: float, sigma: int, factor: float, min_window: int) -> int:
    taus = []
    for size in (count - 1, count, count + 1):
        if size < 1:
            continue
        rho = estimation_spectral_radius(size - 1, delta, sigma)
        if rho < 1.0:
            taus.append(1.0 / (1.0 - rho) if rho > 0.0 else 0.0)
    if not taus:
        return sys.maxsize
    return int(max(min_window, 4 * count, math.ceil(factor * max(taus))))


def stop_update(rule: StopRule, x, nhat, run, delta: float, sigma: int):
    """One step of the stopping rule, for any array of estimating robots.

    Parameters
    ----------
    x : array
        This step's real-valued estimates (NaN where undefined).
    nhat, run : int arrays
        The rule's memory: the integer the estimate sits near (``-1``: none) and for how many
        consecutive steps it has stayed within the band.

    Returns
    -------
    nhat, run : int arrays
        Updated memory.
    final : bool array
        Where the estimate ``nhat`` may now be declared final.

    Examples
    --------
    >>> import numpy as np
    >>> nh, run = np.array([-1]), np.array([0])
    >>> for _ in range(50):
    ...     nh, run, final = stop_update(StopRule(), np.array([1.0]), nh, run, 0.1, 1)
    >>> bool(final[0]), int(nh[0])
    (True, 1)
    """
    x = np.asarray(x, dtype=float)
    finite = np.isfinite(x)
    near = np.where(finite, np.rint(np.where(finite, x, 0.0)), -1).astype(np.int64)
    inband = finite & (near >= 1) & (np.abs(x - near) <= rule.band)
    near = np.where(inband, near, -1)
    run = np.where(inband, np.where(near == nhat, run + 1, 1), 0)
    # every window is at least max(min_window, 4 N): look the exact one up only past that
    due = inband & (run >= np.maximum(rule.min_window, 4 * near))
    final = np.zeros(run.shape, dtype=bool)
    if due.any():
        final[due] = run[due] >= rule.windows(near[due], delta, sigma)
    return near, run, final
