"""The fused (numba) engine equals the NumPy reference, phase by phase, sigma by sigma."""

import numpy as np
import pytest

from polyformation import fused
from polyformation.engine import run_estimation, run_formation
from polyformation.ring import Ring, r_star_from_polygon

from conftest import chains_ring

assert fused.available(), "numba is part of the test extra"


def rel(a, b):
    scale = max(np.abs(a).max(), np.abs(b).max(), 1e-300)
    return np.abs(a - b).max() / scale


@pytest.mark.parametrize("strategy", ["latest", "two-instant", "two-instant-as-printed"])
@pytest.mark.parametrize("shape", [(), (3,), (2, 2)])
def test_estimation_fused_equals_numpy(strategy, shape):
    ring = chains_ring([5, 1, 9, 2, 14])
    q0 = np.random.default_rng(4).uniform(-6, 6, shape + (ring.n, 2))
    kw = dict(strategy=strategy, alpha=0.5, dt=0.01, continue_for=0.3, record_every=37,
              max_steps=6000)
    a = run_estimation(ring, q0, engine="numpy", **kw)
    b = run_estimation(ring, q0, engine="fused", **kw)
    assert a.steps == b.steps and a.horizon == b.horizon
    np.testing.assert_array_equal(a.estimate, b.estimate)
    np.testing.assert_array_equal(a.stopped_step, b.stopped_step)
    np.testing.assert_array_equal(a.record_steps, b.record_steps)
    for name in ("ratio", "value", "q", "v", "v_old", "positions", "velocities"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert rel(np.nan_to_num(x), np.nan_to_num(y)) <= 1e-12, name


@pytest.mark.parametrize("sigma,alpha,dt", [(1, 0.5, 0.05), (2, 0.25, 0.02)])
@pytest.mark.parametrize("shape", [(), (4,)])
def test_formation_fused_equals_numpy(sigma, alpha, dt, shape):
    ring = chains_ring([3, 7, 1, 10, 4])
    r_star = r_star_from_polygon([[0, 0], [6, -1], [8, 3], [5, 7], [-1, 5]])
    rng = np.random.default_rng(9)
    q0 = rng.uniform(-4, 4, shape + (ring.n, 2))
    v0 = rng.normal(size=q0.shape)
    vo = rng.normal(size=q0.shape)
    kw = dict(sigma=sigma, alpha=alpha, dt=dt, max_steps=1500, record_every=100)
    a = run_formation(ring, r_star, ring.chain_sizes, q0, v0, vo, engine="numpy", **kw)
    b = run_formation(ring, r_star, ring.chain_sizes, q0, v0, vo, engine="fused", **kw)
    for name in ("vertex_errors", "vertex_speeds", "max_speed", "q", "v", "positions",
                 "velocities"):
        assert rel(getattr(a, name), getattr(b, name)) <= 1e-12, name
    np.testing.assert_array_equal(a.converged_step(), b.converged_step())


def test_long_ring_uses_several_chunks():
    """A ring long enough to be split among threads: the chunk edges must not show."""
    n = 70_000
    ring = Ring(n, (0, 17_000, 40_001, 52_345))
    r_star = r_star_from_polygon([[0, 0], [10, 0], [10, 10], [0, 10]])
    q0 = np.random.default_rng(2).uniform(-5, 5, (n, 2))
    assert fused._chunks(1, n) > 1
    kw = dict(sigma=1, alpha=0.5, dt=0.05, max_steps=40, record_every=None)
    a = run_formation(ring, r_star, ring.chain_sizes, q0, engine="numpy", **kw)
    b = run_formation(ring, r_star, ring.chain_sizes, q0, engine="fused", **kw)
    assert rel(a.q, b.q) <= 1e-12 and rel(a.vertex_errors, b.vertex_errors) <= 1e-12


def test_batch_equals_loop_of_single_runs_fused():
    ring = chains_ring([6, 11, 3])
    r_star = r_star_from_polygon([[0, 0], [5, 0], [2, 4]])
    q0 = np.random.default_rng(3).uniform(-3, 3, (5, ring.n, 2))
    batch = run_formation(ring, r_star, ring.chain_sizes, q0, max_steps=800, engine="fused",
                          record_every=None)
    for b in range(5):
        one = run_formation(ring, r_star, ring.chain_sizes, q0[b], max_steps=800,
                            engine="fused", record_every=None)
        np.testing.assert_array_equal(one.q, batch.q[b])
        np.testing.assert_array_equal(one.vertex_errors, batch.vertex_errors[:, b])
        assert one.converged_step() == batch.converged_step()[b]


def test_no_history_keeps_memory_bounded_and_converged_exact():
    ring = chains_ring([8, 8, 8])
    r_star = r_star_from_polygon([[0, 0], [5, 0], [2, 4]])
    q0 = np.random.default_rng(1).uniform(-3, 3, (ring.n, 2))
    full = run_formation(ring, r_star, ring.chain_sizes, q0, max_steps=3000, record_every=None)
    lean = run_formation(ring, r_star, ring.chain_sizes, q0, max_steps=3000, record_every=None,
                         history=False)
    assert lean.vertex_errors.shape[0] == 1 and lean.positions.shape[0] == 0
    assert int(lean.converged_step()) == int(full.converged_step()) > 0
    np.testing.assert_array_equal(lean.vertex_errors[-1], full.vertex_errors[-1])
    np.testing.assert_array_equal(lean.max_speed[-1], full.max_speed[-1])


def test_unknown_engine():
    with pytest.raises(ValueError, match="engine"):
        run_estimation(Ring(7, (0, 2, 5)), np.zeros((7, 2)), engine="gpu")
