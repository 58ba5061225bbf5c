"""The stopping rule and the count's formulas compiled (numba), for the mission kernel and the
phase engine's estimation: ``count_of`` is ``estimators.estimate_count`` for one robot, the
rule's step (``_rule_next``, ``robot.compiled``'s: the compiled robot, the mission kernel and
the phase engine's rule run the one compiled step) is ``estimators.stop_update`` on numbers, and
``ruled_estimation_steps`` / ``stop_rule_steps`` run the whole rule of a chunk of instants
in a kernel (the phase engine calls them; its bookkeeping is the engine's ``_Bookkeeping``).

Examples
--------
>>> from polyformation.model.estimators import estimate_count
>>> abs(count_of(0.3, 0.005, "latest") - float(estimate_count(0.3, 0.005, "latest"))) < 1e-12
True
"""

from __future__ import annotations

import math

import numpy as np

from ..model.estimators import latest_f, latest_roots
from . import fused
from .kernel_records import RingState, RuleBooks, RuleConstants, RuleTables, Stepping

__all__ = ["count_of", "stop_rule_steps", "ruled_estimation_steps", "region_table",
           "region_of", "STRATEGY_CODES", "RULED_TABLE_MAX"]

numba = fused.numba
STRATEGY_CODES = {"latest": 0, "two-instant": 1, "two-instant-as-printed": 2}

def _latest_constants(delta: float) -> tuple[float, float, float, float]:
    r1, r2 = latest_roots(delta)
    fb1 = (latest_f(1, delta) - r1) / (latest_f(1, delta) - r2)
    fb2 = (latest_f(2, delta) - r1) / (latest_f(2, delta) - r2)
    return r1, r2, fb1, math.log(fb2 / fb1)


def _count_of(ratio, strategy, delta, r1, r2, fb1, logc):
    """The real-valued count from a ratio, for one robot: ``estimators.estimate_count``."""
    if strategy == 0:
        f = 2.0 * ratio
        q = ((f - r1) / (f - r2)) / fb1
        if q > 0.0:
            return math.log(q) / logc + 1.0 + 1.0
        return math.nan
    y = ratio * (1.0 + delta / 2.0) if strategy == 1 else ratio * (1.0 - delta / 2.0)
    if 0.0 <= y < 1.0:
        return y / (1.0 - y) + 1.0
    return math.nan


def count_of(ratio: float, delta: float, strategy: str) -> float:
    """``estimators.estimate_count`` for one robot, as the kernel computes it.

    Examples
    --------
    >>> from polyformation.model.estimators import estimate_count
    >>> x = count_of(0.3, 0.005, "latest")
    >>> abs(x - float(estimate_count(0.3, 0.005, "latest"))) < 1e-12
    True
    """
    r1, r2, fb1, logc = _latest_constants(delta)
    f = _count_scalar if fused.available() else _count_of
    return float(f(float(ratio), STRATEGY_CODES[strategy], float(delta), r1, r2, fb1, logc))


#: Instants whose probe speeds the in-kernel rule takes at once, chain by chain.
_T = 16


if fused.available():  # pragma: no branch
    from ..robot import steps
    from ..robot.jit import compile_step

    _in_band = compile_step(steps.in_band)  # the rule's step, as every executor runs it
    _rule_next = compile_step(steps.rule_next)

    njit, prange = numba.njit, numba.prange
    _count_scalar = njit(cache=True, error_model="numpy")(_count_of)
    _count_in = njit(inline="always", cache=True, error_model="numpy")(_count_of)

    @njit(inline="always", cache=True, error_model="numpy")
    def _window(windows, c):
        if c < 0 or c >= windows.size:
            return np.int64(9223372036854775807)
        return windows[c]

    @njit(inline="always", cache=True, error_model="numpy")
    def _wrong(x, has_truth, t):
        """Whether estimate ``x`` rounds to another count than the truth ``t`` (never, where
        no truth is given)."""
        return has_truth and not (math.isfinite(x) and np.rint(x) == t)

    @njit(parallel=True, cache=True, error_model="numpy")
    def _rule_steps(k0, ratios, strategy, delta, r1, r2, fb1, logc, band, min_window,
                    windows, nhat, run, done, stopped, estimate, truth, last_wrong,
                    settle_until_stop, ended, max_steps, values, need):
        """The stopping rule over a chunk of instants, every estimating robot on its own
        (they are independent; the engine never steps past the phase's earliest possible
        end, so the phase can end only at the chunk's last row). Returns the row at which the
        phase ended (-1: none), or -2 when some robot needed a window beyond the table (its
        ``need`` says which; nothing is kept then and the caller calls again)."""
        K, M = ratios.shape
        keep_all = values.shape[0] == K  # else only the last row is kept
        keep_wrong, has_truth, nw = last_wrong.size > 0, truth.size > 0, windows.size
        for e in prange(M):
            xs = np.empty(K)
            for j in range(K):  # independent of each other: they overlap in the pipeline
                xs[j] = _count_in(ratios[j, e], strategy, delta, r1, r2, fb1, logc)
            if keep_all:
                for j in range(K):
                    values[j, e] = xs[j]
            else:
                values[0, e] = xs[K - 1]
            t = truth[e] if has_truth else -1
            nh, rn, dn = nhat[e], run[e], done[e]
            lw = last_wrong[e] if keep_wrong else -1
            for j in range(K):
                near = _in_band(xs[j], band)
                nh, rn, dn, lw, stop, nd = _rule_next(
                    k0 + j, near, _wrong(xs[j], has_truth, t), nh, rn, dn, lw,
                    _window(windows, near), nw, min_window, keep_wrong, settle_until_stop,
                    ended)
                if stop:
                    stopped[e], estimate[e] = k0 + j, near
                if nd >= 0:
                    need[e] = nd
                    break
            nhat[e], run[e], done[e] = nh, rn, dn
            if keep_wrong:
                last_wrong[e] = lw
        if need.max() >= 0:
            return -2
        if ended == 0 and (done.all() or k0 + K - 1 >= max_steps):
            return K - 1
        return -1

    @njit(inline="always", cache=True, error_model="numpy")
    def _chains(S, nt, kf, b0, W, m, P, M, k0, consts, tables, intervals, books):
        """The rule for the chains of a group over the ``nt`` instants from ``kf`` (of the
        call) whose squared probe speeds ``S`` holds, chain by chain: each chain is on its
        own, so its instants run back to back (its branches then follow the chain, which
        the processor predicts far better than a step's chains one after another)."""
        strategy, delta, r1, r2, fb1, logc, band, min_window, settle_until_stop, ended = consts
        windows, regions, r_low, den, truth = tables
        lo, hi, near_r, wrong_r = intervals
        nhat, run, done, stopped, estimate, last_wrong, need = books
        keep_wrong, has_truth, nw = last_wrong.size > 0, truth.size > 0, windows.size
        for j in range(m):
            for r in range(W):
                e = (b0 + r) * m + j
                col = j * W + r
                nh, rn, dn = nhat[e], run[e], done[e]
                t = truth[e] if has_truth else -1
                lw = last_wrong[e] if keep_wrong else -1
                ph = kf % P
                for tt in range(nt):
                    h = ph * M + col
                    ph = ph + 1 if ph + 1 < P else 0
                    s2 = S[col, tt]
                    if lo[h] <= s2 < hi[h]:
                        near, wrong = near_r[h], wrong_r[h]
                    else:
                        x = _count_in(np.sqrt(s2) / den[e], strategy, delta, r1, r2, fb1, logc)
                        near, wrong = _in_band(x, band), _wrong(x, has_truth, t)
                        lo[h], hi[h], near_r[h], wrong_r[h] = _region(x, t, band, regions,
                                                                      r_low, den[e])
                    nh, rn, dn, lw, stop, nd = _rule_next(
                        k0 + kf + tt, near, wrong, nh, rn, dn, lw, _window(windows, near),
                        nw, min_window, keep_wrong, settle_until_stop, ended)
                    if stop:
                        stopped[e], estimate[e] = k0 + kf + tt, near
                    if nd >= 0:
                        need[e] = nd
                nhat[e], run[e], done[e] = nh, rn, dn
                if keep_wrong:
                    last_wrong[e] = lw

    @njit(parallel=True, cache=True, error_model="numpy")
    def _whole_rule(rings, stepping, probe, G, k0, consts, tables, books, last_ratio, last_x):
        """The estimation phase of small rings with the stopping rule in the kernel, over the
        records of ``sim.kernel_records`` (``RingState``, ``Stepping``, ``RuleConstants``,
        ``RuleTables``, ``RuleBooks``):
        ``fused._whole``'s stepping (``G`` rings back to back per thread), and after each
        step, for each chain of each ring, the ratio its estimator measures (speed of the
        predecessor at ``probe[j]`` over the virtual robot's, ``den``), its estimate
        (``_count_in``) and the rule (``_rule_next``), as ``_rule_steps`` does from the
        ratios. The squared speeds of ``_T`` steps are kept and the rule then runs over them
        chain by chain (``_chains``). Nothing per step leaves the kernel: the last step's
        ratios and estimates go to ``last_ratio``, ``last_x`` (runs times chains, flat).

        The estimate is a monotone function of the ratio, so each robot keeps the interval of
        ratios over which the rule's view of its estimate (the integer it is in band of, if
        any, and whether it rounds to a wrong count) cannot change (``_region``, from
        ``regions``), one for each instant modulo 2 (sigma = 1) or 4 (sigma = 2); while the
        ratio stays inside, the estimate itself is not needed."""
        q, v, vo = rings
        sigma, alpha, dt, steps, loc, ent, kind, idx, exc = stepping
        strategy, delta, r1, r2 = consts.strategy, consts.delta, consts.r1, consts.r2
        fb1, logc = consts.fb1, consts.logc
        den = tables.den
        B, n = q.shape[0], q.shape[2]
        m = probe.shape[0]
        par = np.zeros((2, 1))
        for g in prange((B + G - 1) // G):
            b0 = g * G
            W = min(G, B - b0)
            buf = np.empty((2, 5, W * n))
            fused._load(buf, q, v, vo, b0, W, n)
            # one interval per robot and instant modulo P: while a chain settles its ratio
            # alternates with the excitation (sigma = 1), or cycles over 4 instants (sigma = 2)
            M = W * m
            P = 2 if sigma == 1 else 4
            lo, hi = np.full(P * M, np.inf), np.full(P * M, -np.inf)
            near_r, wrong_r = np.full(P * M, -1, np.int64), np.zeros(P * M, np.bool_)
            S = np.empty((M, _T))
            iq, iv, iw, iqn, ivn = 0, 1, 2, 3, 4
            for k in range(steps):
                fused._sweep(buf, iq, iv, iw, iqn, ivn, W, n, sigma, alpha, dt, loc, ent,
                             kind, idx, par, exc, k, b0)
                iq, iv, iw, iqn, ivn = iqn, ivn, iv, iq, iw
                vx, vy = buf[0, iv], buf[1, iv]
                t = k % _T
                for j in range(m):
                    for r in range(W):  # the row of robot probe[j]: adjacent numbers
                        a_ = probe[j] * W + r
                        S[j * W + r, t] = vx[a_] ** 2 + vy[a_] ** 2
                if t == _T - 1 or k == steps - 1:
                    _chains(S, t + 1, k - t, b0, W, m, P, M, k0, consts, tables,
                            (lo, hi, near_r, wrong_r), books)
            vx, vy = buf[0, iv], buf[1, iv]
            for r in range(W):  # the last step's ratios and estimates
                for j in range(m):
                    a_ = probe[j] * W + r
                    e = (b0 + r) * m + j
                    last_ratio[e] = np.sqrt(vx[a_] ** 2 + vy[a_] ** 2) / den[e]
                    last_x[e] = _count_in(last_ratio[e], strategy, delta, r1, r2, fb1, logc)
            fused._store(buf, q, v, vo, b0, W, n, iq, iv, iw)

    @njit(inline="always", cache=True, error_model="numpy")
    def _region(x, t, band, regions, r_low, den):
        """The interval ``[lo, hi)`` of squared speeds of the predecessor around an estimate
        ``x`` over which what the rule sees stays as it is (empty where unknown), with what
        it sees there: ``(lo, hi, near, wrong)``, the integer the estimate is in band of (or
        -1), and, against the truth ``t`` (``-1``: none), whether it rounds to another count.
        From the ratios of ``regions`` (``region_table``): a count's band, or the gap between
        two bands (split at the half-integer only where it rounds to the truth on one side);
        from ``r_low`` on where the estimate is undefined or below 0.5. The bounds are the
        ratio's times ``den`` (the virtual robot's speed), squared, and moved inwards by 8
        units in the last place: then every squared speed inside gives a ratio (``sqrt(s2) /
        den``, rounded) inside the ratios' interval."""
        a, z, near, wrong = np.inf, -np.inf, np.int64(-1), t >= 0
        if not (math.isfinite(x) and x >= 0.5):
            a, z = r_low, np.inf
        else:
            c = np.int64(np.rint(x))
            g = c if x > c else c - 1  # the gap above count g
            if abs(x - c) <= band:
                if 1 <= c < regions.shape[0]:
                    a, z, near, wrong = regions[c, 0], regions[c, 1], c, t >= 0 and c != t
            elif 1 <= g < regions.shape[0]:
                if t == g or t == g + 1:
                    if x < g + 0.5:
                        a, z, wrong = regions[g, 2], regions[g, 3], t != g
                    else:
                        a, z, wrong = regions[g, 4], regions[g, 5], t != g + 1
                else:
                    a, z = regions[g, 2], regions[g, 5]
        eps = 8.0 * 2.220446049250313e-16
        return (a * den) ** 2 * (1.0 + eps), (z * den) ** 2 * (1.0 - eps), near, wrong

    @njit(cache=True, error_model="numpy")
    def _first_at_least(t, a, z, strategy, delta, r1, r2, fb1, logc):
        """The smallest ratio in ``[a, z)`` whose estimate is at least ``t`` (bisection over
        the estimate as the kernel computes it, which grows with the ratio there); ``z`` if
        none."""
        if _count_in(a, strategy, delta, r1, r2, fb1, logc) >= t:
            return a
        for _ in range(2100):
            mid = 0.5 * (a + z)
            if mid <= a or mid >= z:
                break
            if _count_in(mid, strategy, delta, r1, r2, fb1, logc) >= t:
                z = mid
            else:
                a = mid
        return z

    @njit(cache=True, error_model="numpy")
    def _branch_end(strategy, delta, r1, r2, fb1, logc):
        """The ratio where the estimate, growing from 1 at ratio 0, stops being defined (it
        tends to infinity there)."""
        a, z = 0.0, 1e300
        for _ in range(2100):
            mid = 0.5 * (a + z)
            if mid <= a or mid >= z:
                break
            x = _count_in(mid, strategy, delta, r1, r2, fb1, logc)
            if math.isfinite(x) and x >= 0.5:
                a = mid
            else:
                z = mid
        return z

    @njit(cache=True, error_model="numpy")
    def _region_bounds(top, band, eta, r_low, strategy, delta, r1, r2, fb1, logc):
        out = np.full((top, 6), np.inf)
        for c in range(1, top):
            ts = (c - band + eta, c + band - eta, c + band + eta, c + 0.5 - eta,
                  c + 0.5 + eta, c + 1 - band - eta)
            for i in range(6):
                out[c, i] = _first_at_least(ts[i], 0.0, r_low, strategy, delta, r1, r2, fb1,
                                            logc)
        return out


def region_of(x: float, den: float, strategy: str, delta: float, band: float,
              truth: int = -1, top: int = 64) -> tuple[float, float, int, bool]:
    """The in-kernel rule's interval ``[lo, hi)`` of squared predecessor speeds around an
    estimate ``x`` (virtual robot's speed ``den``), with the integer the estimate is in band
    of there (``-1``: none) and whether it rounds to another count than ``truth`` (``-1``:
    none given, then ``False``). Every squared speed inside gives an estimate that the rule
    sees alike; ``lo = inf`` where there is no such interval.

    Examples
    --------
    >>> lo, hi, near, wrong = region_of(20.1, 1.0, "two-instant", 0.005, 0.25, truth=20)
    >>> near, wrong, lo < hi
    (20, False, True)
    """
    regions, r_low = region_table(strategy, delta, band, top)
    lo, hi, near, wrong = _region(float(x), int(truth), float(band), regions, float(r_low),
                                  float(den))
    return float(lo), float(hi), int(near), bool(wrong)


#: How far inside its band edges (in counts) a region of ``region_table`` stays: far more
#: than the rounding of the estimate's formula (about 1e-13 for counts in the hundreds).
REGION_MARGIN = 1e-7


def region_table(strategy: str, delta: float, band: float, top: int):
    """For the in-kernel rule: ``(regions, r_low)``. ``regions[c]`` holds, for each count
    ``c`` from 1 to ``top - 1``, the ratios where the estimate reaches ``c - band``,
    ``c + band``, ``c + band``, ``c + 0.5``, ``c + 0.5`` and ``c + 1 - band``, each moved
    ``REGION_MARGIN`` inwards (up from a lower end, down from an upper end); so the ratios
    in ``[regions[c, 0], regions[c, 1])`` are in ``c``'s band, those in ``[regions[c, 2],
    regions[c, 5])`` in the gap above it, the first half of which (``[regions[c, 2],
    regions[c, 3])``) rounds to ``c`` and the second (``[regions[c, 4], regions[c, 5])``)
    to ``c + 1``. From ``r_low`` on, every estimate is undefined or below 0.5.

    Examples
    --------
    >>> regions, r_low = region_table("two-instant", 0.005, 0.25, 64)
    >>> lo, hi = regions[20, 0], regions[20, 1]
    >>> [round(count_of(r, 0.005, "two-instant"), 3) for r in (lo, hi)]
    [19.75, 20.25]
    >>> count_of(r_low, 0.005, "two-instant")
    nan
    """
    code = STRATEGY_CODES[strategy]
    key = (code, float(delta), float(band), int(top))
    cache = region_table.__dict__.setdefault("cache", {})
    if key not in cache:
        consts = _latest_constants(delta)
        r_end = _branch_end(code, float(delta), *consts)
        # beyond the branch the estimate is undefined, then (latest) grows again towards its
        # limit at infinite ratio, which must stay below 0.5 for the region to hold
        beyond = count_of(1e300, delta, strategy)
        low = (_count_scalar(0.0, code, float(delta), *consts) >= 0.5
               and not (beyond >= 0.5 - REGION_MARGIN))
        cache[key] = (_region_bounds(int(top), float(band), REGION_MARGIN, r_end, code,
                                     float(delta), *consts), r_end if low else np.inf)
    return cache[key]


#: The largest window table the in-kernel rule takes (``ruled_estimation_steps``): a count
#: ``c`` can reach its window only after ``4 c`` instants in band, so the table covers every
#: run up to ``4 * RULED_TABLE_MAX`` instants.
RULED_TABLE_MAX = 2048


def ruled_table_size(k_end: int) -> int:
    """The window table that the in-kernel rule needs up to instant ``k_end``: every count
    that could have been in band for ``4 c`` instants by then, and at least 64.

    Examples
    --------
    >>> ruled_table_size(100), ruled_table_size(2500)
    (64, 627)
    """
    return max(64, k_end // 4 + 2)


def ruled_estimation_steps(state: dict, consts: dict, k0: int, steps: int, books,
                           group=None) -> bool:
    """``fused.estimation_steps`` and ``stop_rule_steps`` in one compiled call, for small
    rings (``fused.records_needed`` false) whose history is not kept, up to instant
    ``4 * RULED_TABLE_MAX``: the state advances ``steps`` steps from instant ``k0`` and the
    stopping rule with it, and ``books`` (the engine's ``_Bookkeeping``) ends as
    ``stop_rule_steps`` leaves it on the ratios of instants ``k0 + 1 .. k0 + steps``, with
    the last one's ratios and estimates kept. Returns whether the phase ended at that one
    (the engine never steps past the phase's earliest possible end).

    Examples
    --------
    The ring of ``fused.estimation_steps``'s example, two steps: the first chain's estimator
    measures half the excitation and sits near 2 for both steps; the second's predecessor is
    a vertex robot, still, and its estimate is 1.

    >>> from types import SimpleNamespace
    >>> from polyformation.model.estimators import StopRule
    >>> z = np.zeros((1, 2, 4))
    >>> st = {"q": z.copy(), "v": z.copy(), "vo": z.copy(),
    ...       "virt": np.array([[[1.0, 1.0], [0.0, 0.0]]]), "old_virt": np.zeros((1, 2, 2))}
    >>> c = {"vidx": np.array([3, 0]), "pred_idx": np.array([2, 3]),
    ...      "pred_pred": np.array([1, 2]), "alpha": 0.5, "dt": 0.01, "sigma": 1}
    >>> m = (1, 2)
    >>> books = SimpleNamespace(rule=StopRule(), delta=0.005, sigma=1, strategy="latest",
    ...     history=False, nhat=np.full(m, -1), run=np.zeros(m, int), done=np.zeros(m, bool),
    ...     stopped=np.full(m, -1), estimate=np.zeros(m, int), truth=None, last_wrong=None,
    ...     settle_until_stop=False, phase_end=None, max_steps=1000, ratios=[], values=[],
    ...     end_at=lambda k, x: None)
    >>> ruled_estimation_steps(st, c, 0, 2, books)
    False
    >>> books.ratios[0].tolist(), books.nhat.tolist(), books.run.tolist()
    ([[0.5, 0.0]], [[2, 1]], [[2, 2]])
    """
    B, n = state["q"].shape[0], state["q"].shape[2]
    special, kind, idx, exc = fused.estimation_specials(state, consts)
    pred = fused._i64(consts["pred_idx"])
    m = pred.size
    shape = books.nhat.shape
    virt = state["virt"]
    den = np.ascontiguousarray(np.sqrt(virt[:, 0, :] ** 2 + virt[:, 1, :] ** 2).reshape(-1))
    r1, r2, fb1, logc = _latest_constants(books.delta)
    flat = [np.ascontiguousarray(a.reshape(-1)) for a in
            (books.nhat, books.run, books.done, books.stopped, books.estimate)]
    truth, lw = _truth_arrays(books, shape)
    top = ruled_table_size(k0 + steps)
    windows = _window_table(books, top)
    regions, r_low = region_table(books.strategy, books.delta, books.rule.band,
                                  1 << (top - 1).bit_length())
    if truth.size and truth.min() < 1:  # the region below 0.5 counts as wrong for truths >= 1
        r_low = np.inf
    last_ratio, last_x = np.empty(B * m), np.empty(B * m)
    need = np.full(B * m, -1, dtype=np.int64)
    _whole_rule(
        RingState(state["q"], state["v"], state["vo"]),
        Stepping(int(consts["sigma"]), float(consts["alpha"]), float(consts["dt"]), steps,
                 special, np.arange(special.size, dtype=np.int64), kind, idx, exc),
        pred, fused.batch_group(n, B) if group is None else group, k0 + 1,
        RuleConstants(STRATEGY_CODES[books.strategy], float(books.delta), r1, r2, fb1, logc,
                      float(books.rule.band), int(books.rule.min_window),
                      int(books.settle_until_stop), int(books.phase_end is not None)),
        RuleTables(windows, regions, float(r_low), den, truth),
        RuleBooks(*flat, lw, need), last_ratio, last_x)
    assert need.max() < 0, "the window table is sized so that no count can outgrow it"
    fused.alternate(state, steps)
    for name, a in zip(("nhat", "run", "done", "stopped", "estimate"), flat):
        getattr(books, name)[...] = a.reshape(shape)
    if books.last_wrong is not None:
        books.last_wrong[...] = lw.reshape(shape)
    ratio, x = last_ratio.reshape(shape), last_x.reshape(shape)
    books.ratios[:], books.values[:] = [ratio], [x]
    k = k0 + steps
    if books.phase_end is None and (books.done.all() or k >= books.max_steps):
        books.end_at(k, x)
        return True
    return False


def _truth_arrays(books, shape):
    """The truth per estimating robot (empty if none) and a copy of the last wrong instants,
    flat, for the compiled rule (copies, never read-only views: numba compiles anew for a
    read-only array)."""
    truth = (np.zeros(0, dtype=np.int64) if books.truth is None else
             np.array(np.broadcast_to(books.truth, shape).reshape(-1), dtype=np.int64))
    lw = (np.zeros(0, dtype=np.int64) if books.last_wrong is None
          else books.last_wrong.reshape(-1).copy())
    return truth, lw


def stop_rule_steps(books, k0: int, ratios) -> tuple[np.ndarray, bool]:
    """``estimators.stop_update`` and ``estimate_count`` for a whole chunk of instants of the
    estimation phase, compiled: the same integers, runs and stops as the NumPy bookkeeping
    (the tests compare them). ``books`` is the engine's ``_Bookkeeping``; returns the
    real-valued estimates of each instant (of the last one only when ``books.history`` is
    false) and whether the phase ended at the last one.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> from polyformation.model.estimators import StopRule
    >>> m = (1,)
    >>> books = SimpleNamespace(rule=StopRule(), delta=0.1, sigma=1, strategy="latest",
    ...     history=True,
    ...     nhat=np.full(m, -1), run=np.zeros(m, int), done=np.zeros(m, bool),
    ...     stopped=np.full(m, -1), estimate=np.zeros(m, int), truth=None, last_wrong=None,
    ...     settle_until_stop=False, phase_end=None, max_steps=1000,
    ...     end_at=lambda k, x: None)
    >>> values, end = stop_rule_steps(books, 1, np.zeros((50, 1)))
    >>> end, int(books.estimate[0]), int(books.stopped[0])
    (True, 1, 50)
    """
    K = ratios.shape[0]
    shape = ratios.shape[1:]
    flat = np.ascontiguousarray(ratios.reshape(K, -1), dtype=float)
    r1, r2, fb1, logc = _latest_constants(books.delta)
    state = [np.ascontiguousarray(a.reshape(-1)).copy() for a in
             (books.nhat, books.run, books.done, books.stopped, books.estimate)]
    truth, lw0 = _truth_arrays(books, shape)
    top = getattr(books, "_window_top", 64)
    while True:
        windows = _window_table(books, top)
        nhat, run, done, stopped, estimate = (a.copy() for a in state)
        lw = lw0.copy()
        values = np.empty((K if books.history else 1, flat.shape[1]))
        need = np.full(flat.shape[1], -1, dtype=np.int64)
        j = _rule_steps(k0, flat, STRATEGY_CODES[books.strategy], float(books.delta), r1, r2,
                        fb1, logc, float(books.rule.band), int(books.rule.min_window),
                        windows, nhat, run, done, stopped, estimate, truth, lw,
                        int(books.settle_until_stop), int(books.phase_end is not None),
                        int(books.max_steps), values, need)
        if j > -2:
            break
        top = max(2 * top, int(need.max()) + 1)
    books._window_top = top
    for name, a in zip(("nhat", "run", "done", "stopped", "estimate"),
                       (nhat, run, done, stopped, estimate)):
        getattr(books, name)[...] = a.reshape(shape)
    if books.last_wrong is not None:
        books.last_wrong[...] = lw.reshape(shape)
    values = values.reshape((values.shape[0],) + shape)  # every row, or the last one only
    if j >= 0:
        assert j == K - 1
        books.end_at(k0 + j, values[-1])
        return values, True
    return values, False


def _window_table(books, top: int) -> np.ndarray:
    """``StopRule.window`` for the integers ``0 .. top - 1`` (0: never)."""
    key = (books.rule, books.delta, books.sigma, top)
    cache = _window_table.__dict__.setdefault("cache", {})
    if key not in cache:
        cache[key] = np.array([books.rule.window(c, books.delta, books.sigma) if c >= 1
                               else np.iinfo(np.int64).max for c in range(top)],
                              dtype=np.int64)
    return cache[key]
