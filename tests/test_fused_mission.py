"""The mission engine's compiled backend: the same result as the NumPy backend wherever no
random number is drawn, its own seeded random numbers otherwise (the right distributions, the
same statistics)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyformation.io.scenario import EstimationConfig, FormationConfig
from polyformation.model.estimators import estimate_count
from polyformation.model.perturb import Perturbations
from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.model.shapes import shape_polygon
from polyformation.sim import counter_rng as rng
from polyformation.sim import fused_mission as fm
from polyformation.sim import fused_rule
from polyformation.sim.mission import run_mission

SQUARE = [[0.0, -6.0], [6.0, 0.0], [0.0, 6.0], [-6.0, 0.0]]
EST = EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000)
FORM = FormationConfig(alpha=0.3, dt=0.2, max_steps=3000)


def both(**kw):
    return run_mission(backend="numpy", **kw), run_mission(backend="fused", **kw)


def assert_equal(a, b):
    assert a.steps == b.steps and a.formation_start == b.formation_start
    assert [(e["run"], e["chain"], e["estimate"], e["stopped"], e["started"], e["trigger"],
             e["forced"]) for e in a.estimates] == \
        [(e["run"], e["chain"], e["estimate"], e["stopped"], e["started"], e["trigger"],
          e["forced"]) for e in b.estimates]
    for x, y in zip(a.estimates, b.estimates):
        assert (x["value"] is None) == (y["value"] is None)
        if x["value"] is not None:
            assert abs(x["value"] - y["value"]) <= 1e-12 * max(1.0, abs(x["value"]))
    assert a.events == b.events
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(a.max_error, b.max_error, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.converged, b.converged)


@pytest.mark.parametrize("extra", [
    {},
    {"events": [{"step": 300, "leave": 8}, {"step": 600, "join": {"after": 14,
                                                                  "position": [5, 5]}}]},
    {"events": [{"step": 200, "leave": 6}, {"step": 400, "vertices": [0, 5, 12, 18]}]},
    {"perturbations": Perturbations(delay=2, crashes=({"robot": 3, "step": 200},),
                                    silence_timeout=10),
     "estimation": EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000,
                                    stale_messages="alternate")},
    {"perturbations": Perturbations(max_speed=0.5, crashes=({"robot": 6, "step": 500},))},
    {"estimation": EstimationConfig(alpha=0.02, dt=1.0, max_steps=3000,
                                    strategy="two-instant", smoothing=3),
     "formation": FormationConfig(alpha=0.05, dt=0.2, sigma=2, max_steps=2000)},
    {"formation": None},
    {"formation": FormationConfig(law="fast", alpha=2.0, beta=0.8, dt=0.2, max_steps=2000)},
    {"formation": FormationConfig(law="fast", alpha=2.0, beta=0.8, dt=0.2, max_steps=2000),
     "perturbations": Perturbations(max_speed=0.5, crashes=({"robot": 6, "step": 500},))},
    {"estimation": EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000, strategy="token"),
     "events": [{"step": 300, "leave": 8}, {"step": 600, "join": {"after": 14,
                                                                 "position": [5, 5]}}]},
    {"estimation": EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000, strategy="echo"),
     "events": [{"step": 300, "leave": 8}, {"step": 600, "join": {"after": 14,
                                                                 "position": [5, 5]}}]},
    {"estimation": EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000, strategy="echo"),
     "perturbations": Perturbations(delay=2, crashes=({"robot": 3, "step": 200},),
                                    silence_timeout=10)},
    {"estimation": EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000, strategy="token"),
     "formation": FormationConfig(law="fast", alpha=2.0, beta=0.8, dt=0.2, max_steps=2000),
     "perturbations": Perturbations(max_speed=0.5, crashes=({"robot": 6, "step": 500},))},
    {"estimation": EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000, strategy="echo"),
     "formation": None},
])
def test_fused_equals_numpy_without_randomness(extra):
    q0 = np.random.default_rng(0).uniform(-3, 3, (3, 24, 2))
    ring = Ring.from_chain_sizes([6, 6, 6, 6], min_vertices=3)
    kw = dict(ring=ring, r_star=SQUARE, q0=q0, estimation=EST, formation=FORM, record_every=7)
    kw.update(extra)
    assert_equal(*both(**kw))


@st.composite
def deterministic_missions(draw):
    m = draw(st.integers(3, 5))
    sizes = draw(st.lists(st.integers(1, 6), min_size=m, max_size=m))
    ring = Ring.from_chain_sizes(sizes, min_vertices=3)
    r_star = r_star_from_polygon(shape_polygon(f"regular:{ring.m}", 3.0))
    strategy = draw(st.sampled_from(["latest", "two-instant", "two-instant-as-printed",
                                     "token", "echo"]))
    est = EstimationConfig(alpha=0.1 if strategy == "latest" else 0.02, dt=1.0,
                           strategy=strategy, max_steps=draw(st.integers(50, 600)),
                           smoothing=draw(st.sampled_from([1, 2, 5])),
                           stale_messages=draw(st.sampled_from(["reuse", "alternate"])))
    sigma = draw(st.sampled_from([1, 2]))
    form = FormationConfig(alpha=0.3 if sigma == 1 else 0.05, dt=0.2, sigma=sigma,
                           max_steps=draw(st.integers(50, 800)))
    delay = draw(st.integers(0, 3))
    crashes = ({"robot": draw(st.integers(0, ring.n - 1)), "step": draw(st.integers(0, 400))},
               ) if draw(st.booleans()) else ()
    p = Perturbations(delay=delay, crashes=crashes, max_speed=draw(st.sampled_from([None, 1.0])),
                      silence_timeout=draw(st.sampled_from([0, delay + 3, 40])))
    events = []
    for _ in range(draw(st.integers(0, 3))):
        step = draw(st.integers(0, 200))
        if draw(st.booleans()):
            events.append({"step": step, "leave": draw(st.integers(0, ring.n - 1))})
        else:
            events.append({"step": step, "join": {"after": draw(st.integers(0, ring.n - 1)),
                                                  "position": [0.5, 0.5]}})
    B = draw(st.integers(1, 3))
    q0 = np.random.default_rng(draw(st.integers(0, 99))).uniform(-2, 2, (B, ring.n, 2))
    return dict(ring=ring, r_star=r_star, q0=q0, estimation=est,
                formation=form if draw(st.integers(0, 4)) else None, perturbations=p,
                events=events, counts=ring.chain_sizes if draw(st.booleans()) else None,
                record_every=draw(st.sampled_from([1, 5, 1000])),
                stop_when_formed=draw(st.booleans()))


@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(deterministic_missions())
def test_fused_equals_numpy_on_random_missions(kw):
    if kw["formation"] is None:
        kw["events"] = []
    try:
        a = run_mission(backend="numpy", **kw)
    except Exception as e:  # refused alike
        with pytest.raises(type(e)):
            run_mission(backend="fused", **kw)
        return
    assert_equal(a, run_mission(backend="fused", **kw))


def test_the_kernels_estimator_formula_is_the_models():
    for strategy in ("latest", "two-instant", "two-instant-as-printed"):
        for ratio in np.linspace(0.0, 0.999, 37):
            want = float(estimate_count(ratio, 0.005, strategy))
            got = fm.count_of(float(ratio), 0.005, strategy)
            assert (np.isnan(want) and np.isnan(got)) or abs(got - want) <= 1e-12 * abs(want)


def test_random_numbers_have_the_right_distributions():
    u = np.array([fm.uniform(7, k, 1, 2, 0) for k in range(20000)])
    assert abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.005
    x = np.array([fm.normal(7, k, 1, 2, 3) for k in range(40000)])
    assert abs(x.mean()) < 0.03 and abs(x.std() - 1.0) < 0.02
    assert abs(float(np.mean(x ** 4)) - 3.0) < 0.2  # Gaussian kurtosis
    assert abs((np.abs(x) > 2.0).mean() - 0.0455) < 0.006  # the ziggurat's tail is there
    assert fm.uniform(7, 5, 1, 2, 0) != fm.uniform(7, 5, 1, 3, 0)  # robots draw their own


@pytest.mark.slow
def test_perturbed_runs_are_seeded_and_agree_with_numpy_in_distribution():
    """10 % message loss, lost values taken with the excitation's sign: both backends count
    right in almost every run, as often as each other, and stop after the same number of steps
    in the median."""
    runs = 100
    ring = Ring.single_chain(12)
    q0 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-3, 3, (runs, 11, 2)))
    est = EstimationConfig(alpha=0.5, dt=0.01, max_steps=8000, stale_messages="alternate")
    p = Perturbations(loss=0.1, seed=3)
    kw = dict(ring=ring, r_star=[[1.0, 0.0], [-1.0, 0.0]], q0=q0, estimation=est,
              perturbations=p, history=False)
    a, b = both(**kw)
    again = run_mission(backend="fused", **kw)
    assert [e["stopped"] for e in again.estimates] == [e["stopped"] for e in b.estimates]
    other = run_mission(backend="fused", **{**kw, "perturbations": Perturbations(loss=0.1,
                                                                               seed=4)})
    assert [e["stopped"] for e in other.estimates] != [e["stopped"] for e in b.estimates]
    medians, right = [], []
    for res in (a, b):
        mine = [e for e in res.estimates if e["chain"] == [0, 12]]
        assert len(mine) == runs
        right.append(sum(e["estimate"] == 12 and not e["forced"] for e in mine))
        medians.append(np.median([e["stopped"] for e in mine]))
    assert min(right) >= 0.93 * runs and abs(right[0] - right[1]) <= 0.05 * runs, right
    assert abs(medians[0] - medians[1]) <= 0.05 * medians[0], medians


def test_auto_picks_the_kernel_for_large_batches_only():
    from polyformation.sim import mission

    assert mission._backend("auto", 10, 1500) == "numpy"
    assert mission._backend("auto", mission.AUTO_FUSED_ROBOTS) == "fused"
    assert mission._backend("auto", 120, 20_000) == "fused"
    with pytest.raises(ValueError):
        mission._backend("gpu", 10)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 2**16), st.sampled_from(["latest", "two-instant"]), st.booleans(),
       st.sampled_from([0.0, 0.02, 0.2]))
def test_the_compiled_stopping_rule_is_the_numpy_one(seed, strategy, settle, jitter):
    """Ratios that settle on the steady ratio of random chain sizes (some far beyond any table)
    with noise: the same estimates, stops, runs and settled instants, chunk by chunk."""
    from polyformation.model.estimators import StopRule, steady_ratio, strategy_sigma
    from polyformation.sim.engine import _Bookkeeping, _earliest_end

    rng = np.random.default_rng(seed)
    delta = 0.1 if strategy == "latest" else 0.02
    sizes = rng.choice([1, 2, 5, 9, 100], size=(3, 4))  # 100: past the first table
    steady = np.vectorize(lambda c: steady_ratio(c, delta, strategy))(sizes)
    K = 900
    decay = np.exp(-np.arange(K) / 60.0)[:, None, None]
    ratios = steady * (1 + decay * rng.normal(0, 0.5, (K, 3, 4))) + rng.normal(0, jitter, (K, 3, 4)) * steady
    kw = dict(m_shape=(3, 4), rule=StopRule(), delta=delta, sigma=strategy_sigma(strategy),
              strategy=strategy, history=True, truth=sizes, settle_until_stop=settle,
              max_steps=K - 1, continue_for=0.0)
    a = _Bookkeeping(**kw, compiled=False)
    b = _Bookkeeping(**kw, compiled=True)
    k = 0
    for size in rng.integers(1, 120, 60):
        if a.phase_end is None:  # as the engine does: never past the earliest possible end
            size = max(1, min(size, _earliest_end(a.rule, a.nhat, a.run, a.done, delta,
                                                  a.sigma)))
        rows = ratios[k:k + size]
        if rows.size == 0:
            break
        ea, eb = a.process(k, rows), b.process(k, rows)
        assert ea == eb
        k += rows.shape[0]
        if ea:
            break
    for name in ("nhat", "run", "done", "stopped", "estimate", "last_wrong"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_allclose(np.stack(a.values), np.stack(b.values), rtol=1e-12, atol=0,
                               equal_nan=True)
    assert a.phase_end == b.phase_end


def test_the_kernels_rows_of_random_numbers_are_its_numbers():
    """The kernel draws a whole row of lanes at once (``_uniform_rows``, ``_normal_rows``,
    the ziggurat's rare branch after the row): each number equals the one drawn alone."""
    n, seed, k = 300, 11, 5
    bases = np.array([rng._base(np.uint64(seed), np.uint64(k), np.uint64(b))
                      for b in range(fm._W)], dtype=np.uint64)
    rows, slow = np.zeros((4, n, fm._W)), np.zeros((n, fm._W), dtype=np.bool_)
    for j in range(4):
        fm._normal_rows(bases, n, 2 + j, rows, j, slow)
    uni = np.zeros((2, n, fm._W))
    fm._uniform_rows(bases, n, 1, uni, 1)
    want = np.array([[[fm.normal(seed, k, b, i, 2 + j) for b in range(fm._W)]
                      for i in range(n)] for j in range(4)])
    np.testing.assert_array_equal(rows, want)
    np.testing.assert_array_equal(
        uni[1], [[fm.uniform(seed, k, b, i, 1) for b in range(fm._W)] for i in range(n)])
    kn = rng._KN
    h = np.array([[int(rng._draw(bases[b], np.uint64(i * rng._STREAMS + 2)))
                   for b in range(fm._W)] for i in range(n)], dtype=np.uint64)
    hz = (h >> np.uint64(32)).astype(np.int64) - 2**31
    rare = ~(np.abs(hz) < kn[(h & np.uint64(127)).astype(np.int64)])
    assert rare.sum() >= 20  # the rare branch was taken, and agreed


@pytest.mark.parametrize("B", [1, 5, fm._W, 13])
def test_a_run_does_not_depend_on_its_batch(B):
    """The kernel steps runs side by side in lanes of ``_W`` (the last group padded with
    copies of the last run): under noise, loss, delay and a crash, with the counts given
    and no stop when formed (nothing couples the runs), run b of a batch of 13 is the same
    as run b of a smaller batch, to the last bit."""
    q0 = np.random.default_rng(3).uniform(-3, 3, (13, 24, 2))
    ring = Ring.from_chain_sizes([6, 6, 6, 6], min_vertices=3)
    p = Perturbations(noise_velocity=1e-3, noise_position=1e-3, loss=0.2, delay=1,
                      crashes=({"robot": 5, "step": 40},), seed=9)
    kw = dict(ring=ring, r_star=SQUARE, estimation=EST, perturbations=p, record_every=10,
              formation=FormationConfig(alpha=0.3, dt=0.2, max_steps=300),
              counts=ring.chain_sizes, stop_when_formed=False, backend="fused")
    full = run_mission(q0=q0, **kw)
    part = run_mission(q0=q0[:B], **kw)
    np.testing.assert_array_equal(part.positions, full.positions[:, :B])
    np.testing.assert_array_equal(part.max_error, full.max_error[:, :B])


def test_the_compiled_rule_gets_writable_truth():
    """A read-only view (``np.broadcast_to``) would make numba compile ``_rule_steps`` a
    second time, for read-only arrays."""
    from types import SimpleNamespace

    for given_truth in (np.array([[3, 4], [3, 4]]), np.array([[3, 4]]), np.array([3, 4])):
        truth, lw = fused_rule._truth_arrays(SimpleNamespace(truth=given_truth, last_wrong=None),
                                     (2, 2))
        assert truth.flags.writeable and truth.tolist() == [3, 4, 3, 4] and lw.size == 0


@pytest.mark.slow
def test_a_fused_mission_compiles_each_function_once(tmp_path):
    """On an empty numba cache (a fresh process), a perturbed fused mission compiles the
    mission kernel's functions once each: ``_group`` was compiled for ``prange``'s unsigned
    index and for the signed one, ``_uniform_rows`` for each literal row."""
    import os
    import subprocess
    import sys

    child = (
        "from polyformation.studies import bench\n"
        "from polyformation.sim import fused_mission as fm\n"
        "bench._runner('mission-fused', 'formation', 1, 120, 4, 20)()\n"
        "bench._runner('mission-fused', 'estimation', 1, 120, 4, 20)()\n"
        "print(len(fm._group.signatures), len(fm._uniform_rows.signatures),"
        " len(fm._normal_rows.signatures))\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    out = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1", "1"], out.stdout
