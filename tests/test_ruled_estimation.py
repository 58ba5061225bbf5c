"""The stopping rule run inside the stepping kernel (small rings, no history) equals the
NumPy engine's bookkeeping: the same counts, stops, settled steps and final state; and its
intervals of ratios classify every ratio inside them as the estimate itself does."""

import math

import numpy as np
import pytest
from conftest import chains_ring

from polyformation.model.estimators import StopRule
from polyformation.sim import fused, fused_rule
from polyformation.sim.engine import run_estimation
from polyformation.sim.fused_rule import count_of, region_of, region_table

assert fused.available(), "numba is part of the test extra"

STRATEGIES = ["latest", "two-instant", "two-instant-as-printed"]


@pytest.fixture
def ruled_calls(monkeypatch):
    """Counts the calls of the in-kernel rule, so a test knows the path it took."""
    calls = []
    real = fused_rule.ruled_estimation_steps

    def counted(*a, **k):
        calls.append(a[3])
        return real(*a, **k)

    monkeypatch.setattr(fused_rule, "ruled_estimation_steps", counted)
    return calls


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("settle_until_stop", [False, True])
def test_rule_in_kernel_equals_numpy(strategy, settle_until_stop, ruled_calls):
    ring = chains_ring([5, 1, 9, 2, 14])
    q0 = np.random.default_rng(11).uniform(-6, 6, (4, ring.n, 2))
    kw = dict(strategy=strategy, alpha=0.5, dt=0.01, continue_for=0.3, record_every=None,
              history=False, max_steps=3000, truth=ring.chain_sizes,
              settle_until_stop=settle_until_stop)
    a = run_estimation(ring, q0, engine="numpy", **kw)
    b = run_estimation(ring, q0, engine="fused", **kw)
    assert ruled_calls, "the fused engine took the in-kernel rule"
    assert (a.stopped_step >= 0).sum() >= 10, "most robots stop: the rule's stops are compared"
    assert a.steps == b.steps and a.horizon == b.horizon
    np.testing.assert_array_equal(a.estimate, b.estimate)
    np.testing.assert_array_equal(a.stopped_step, b.stopped_step)
    assert a.settled is not None
    np.testing.assert_array_equal(a.settled, b.settled)
    for name in ("ratio", "value", "q", "v", "v_old"):
        x, y = np.nan_to_num(getattr(a, name)), np.nan_to_num(getattr(b, name))
        assert x.shape == y.shape, name
        assert np.abs(x - y).max() <= 1e-12 * max(np.abs(x).max(), 1e-300), name


def test_rule_in_kernel_never_steps_past_the_phase_end(ruled_calls):
    """A short window ends the phase early; the kernel's calls stop exactly there, and the
    state at the end is the one the NumPy engine has."""
    ring = chains_ring([3, 4, 6])
    q0 = np.random.default_rng(2).uniform(-2, 2, (5, ring.n, 2))
    kw = dict(strategy="two-instant", alpha=0.5, dt=0.05, record_every=None, history=False,
              max_steps=20000, rule=StopRule(min_window=10, window_factor=1.0))
    a = run_estimation(ring, q0, engine="numpy", **kw)
    b = run_estimation(ring, q0, engine="fused", **kw)
    assert ruled_calls and sum(ruled_calls) == b.steps == a.steps
    np.testing.assert_array_equal(a.stopped_step, b.stopped_step)
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)


def test_max_steps_ends_the_phase_as_numpy_does(ruled_calls):
    ring = chains_ring([8, 8])
    q0 = np.random.default_rng(5).uniform(-2, 2, (3, ring.n, 2))
    kw = dict(strategy="latest", alpha=0.5, dt=0.01, record_every=None, history=False,
              max_steps=150)
    a = run_estimation(ring, q0, engine="numpy", **kw)
    b = run_estimation(ring, q0, engine="fused", **kw)
    assert ruled_calls and a.steps == b.steps == 150
    np.testing.assert_array_equal(a.stopped_step, b.stopped_step)
    np.testing.assert_array_equal(a.estimate, b.estimate)


def _seen(ratio, delta, strategy, band, truth):
    """What the rule sees of the estimate at ``ratio``: the integer it is in band of (-1:
    none) and whether it is wrong against ``truth`` (-1: none)."""
    x = count_of(ratio, delta, strategy)
    wrong = truth >= 0 and not (math.isfinite(x) and np.rint(x) == truth)
    if not math.isfinite(x):
        return -1, wrong
    c = int(np.rint(x))
    return (c if c >= 1 and abs(x - c) <= band else -1), wrong


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("delta", [0.005, 0.05, 0.25])
def test_every_squared_speed_of_an_interval_looks_alike_to_the_rule(strategy, delta):
    """At the interval's edges (a few units in the last place inside) and at random points
    inside, the estimate computed from the squared speed is in band of the interval's
    integer (or of none) and is wrong exactly where the interval says, with and without a
    truth (one next to the estimate, so that the gaps split)."""
    band = 0.25
    rng = np.random.default_rng(int(delta * 1000) + len(strategy))
    regions, r_low = region_table(strategy, delta, band, 64)
    ratios = list(rng.uniform(0, 2 * min(r_low, 2.0), 300))
    ratios += [r for r in regions[1:40].ravel() if math.isfinite(r)]
    checked = 0
    for r in ratios:
        den = float(rng.uniform(0.2, 3.0))
        x = count_of(float(np.sqrt((r * den) ** 2) / den), delta, strategy)
        c = int(np.rint(x)) if math.isfinite(x) else 5
        for truth in (-1, max(c, 1), max(c + 1, 1), max(c - 1, 1), 40):  # chains: >= 1
            lo, hi, near, wrong = region_of(x, den, strategy, delta, band, truth)
            if not lo < hi:
                continue
            inside = [lo, np.nextafter(lo, np.inf), np.nextafter(hi, 0), hi * (1 - 1e-15)]
            if math.isfinite(hi):
                inside += list(rng.uniform(lo, hi, 3))
            for s2 in inside:
                if not lo <= s2 < hi:
                    continue
                ratio = float(np.sqrt(s2) / den)
                assert _seen(ratio, delta, strategy, band, truth) == (near, wrong), (r, s2)
                checked += 1
    assert checked > 2000


def test_intervals_reach_the_band_edges():
    """Each count's in-band interval spans its band to within the margin, and the gap above
    it reaches the next band: the estimates at the ends are c - band, c + band and
    c + 1 - band, up to 1e-6."""
    regions, _ = region_table("two-instant", 0.005, 0.25, 64)
    for c in (2, 7, 20, 50):
        lo, hi = regions[c, 0], regions[c, 1]
        assert abs(count_of(lo, 0.005, "two-instant") - (c - 0.25)) < 1e-6
        assert abs(count_of(np.nextafter(hi, 0), 0.005, "two-instant") - (c + 0.25)) < 1e-6
        top = np.nextafter(regions[c, 5], 0)
        assert abs(count_of(top, 0.005, "two-instant") - (c + 0.75)) < 1e-6


def test_past_the_rule_tables_reach_the_engine_steps_as_before(monkeypatch, ruled_calls):
    """Beyond ``4 * RULED_TABLE_MAX`` instants the rule leaves the kernel: the kernel's calls
    end exactly there, the calls after it are no longer than the memory bound allows, and
    the run equals the NumPy engine's."""
    from polyformation.sim import engine

    monkeypatch.setattr(fused_rule, "RULED_TABLE_MAX", 64)  # the rule leaves at 256
    sizes = []
    real = engine._FusedEstimation.step

    def step(self, size):
        sizes.append(size)
        return real(self, size)

    monkeypatch.setattr(engine._FusedEstimation, "step", step)
    ring = chains_ring([4, 6])
    q0 = np.random.default_rng(3).uniform(-2, 2, (3, ring.n, 2))
    kw = dict(strategy="latest", alpha=0.5, dt=0.01, record_every=None, history=False,
              max_steps=700, rule=StopRule(min_window=2**40))
    a = run_estimation(ring, q0, engine="numpy", **kw)
    b = run_estimation(ring, q0, engine="fused", **kw)
    assert sum(ruled_calls) == 256 and sum(sizes) == 700 - 256
    assert max(sizes) <= engine._chunk(3, ring.m, ring.n, 2)
    assert a.steps == b.steps == 700
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.stopped_step, b.stopped_step)
