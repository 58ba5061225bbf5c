"""The fused (numba) engine equals the NumPy reference, phase by phase, sigma by sigma."""

import numpy as np
import pytest
from conftest import chains_ring

from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.sim import fused
from polyformation.sim.engine import run_estimation
from polyformation.sim.formation_phase import run_formation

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


@pytest.mark.parametrize("sigma", [1, 2])
@pytest.mark.parametrize("shape,history", [((), True), ((3,), False)])
def test_a_law_without_a_fused_kernel_runs_compiled_bit_equal_to_numpy(sigma, shape, history):
    """The fast law on the fused engine: its own functions compiled (``sim.fused_laws``),
    every output equal to the NumPy stepper's to the last bit."""
    ring = chains_ring([5, 3, 7])
    q0 = np.random.default_rng(2).uniform(-2, 2, shape + (ring.n, 2))
    r_star = r_star_from_polygon(np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]))
    kw = dict(law="fast", alpha=4.0, beta=0.3, dt=0.2, sigma=sigma, max_steps=300,
              record_every=7, history=history)
    a, b = (run_formation(ring, r_star, ring.chain_sizes, q0, engine=e, **kw)
            for e in ("numpy", "fused"))
    assert (a.engine, b.engine) == ("numpy", "fused")
    for f in ("q", "v", "vertex_errors", "vertex_speeds", "max_speed", "positions",
              "velocities", "converged"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert b.vertex_errors[-1].max() < 1e-6


@pytest.mark.parametrize("history", [True, False])
def test_long_ring_uses_several_chunks(history):
    """A ring long enough to be cut into chunks with halos: the chunk edges must not show,
    whether both coordinates share a chunk (every step's largest speed) or not."""
    n = 70_000
    ring = Ring(n, (0, 17_000, 40_001, 52_345))
    r_star = r_star_from_polygon([[0, 0], [10, 0], [10, 10], [0, 10]])
    q0 = np.random.default_rng(2).uniform(-5, 5, (n, 2))
    assert fused.layout(n, joint=history)[0] > 1
    kw = dict(sigma=1, alpha=0.5, dt=0.05, max_steps=150, record_every=None, history=history)
    a = run_formation(ring, r_star, ring.chain_sizes, q0, engine="numpy", **kw)
    b = run_formation(ring, r_star, ring.chain_sizes, q0, engine="fused", **kw)
    for name in ("q", "v", "vertex_errors", "vertex_speeds", "max_speed"):
        assert rel(getattr(a, name), getattr(b, name)) <= 1e-12, name


def _soa_state(rng, B, n):
    return {k: rng.normal(size=(B, 2, n)) for k in ("q", "v", "vo")}


def _copy(st):
    return {k: v.copy() for k, v in st.items()}


# vertex robots on chunk edges, next to each other and across the ring's wrap-around
EDGE_VERTICES = [0, 6, 7, 8, 14, 21, 22, 35, 48, 49]


@pytest.mark.parametrize("sigma", [1, 2])
@pytest.mark.parametrize("every_step", [True, False])
def test_blocked_formation_equals_whole_ring_bitwise(sigma, every_step):
    """Small chunks and blocks (7 chunks of 7-8 robots, blocks of 3 steps, 23 steps: a short
    last block) against the ring stepped whole: bitwise equal states and outputs."""
    n, B = 50, 2
    s_idx = np.array(EDGE_VERTICES[1:] + EDGE_VERTICES[:1])  # anchor 6, wrap-around inside
    m = s_idx.size
    rng = np.random.default_rng(7)
    r_star = rng.normal(size=(m, 2))
    c = {"s_idx": s_idx, "movers": s_idx[1:], "anchor": int(s_idx[0]),
         "lstar": np.ascontiguousarray(rng.normal(size=(m - 1, 2)).T), "r_star": r_star,
         "alpha": 0.4, "dt": 0.05, "sigma": sigma}
    st = _soa_state(rng, B, n)
    whole, blocked = _copy(st), _copy(st)
    assert fused.layout(n, block=(8, 3)) == (7, 3)
    for steps in (23, 1, 5):
        a = fused.formation_steps(whole, c, steps, every_step)
        b = fused.formation_steps(blocked, c, steps, every_step, block=(8, 3))
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    for k in st:
        np.testing.assert_array_equal(whole[k], blocked[k])


@pytest.mark.parametrize("sigma", [1, 2])
def test_blocked_estimation_equals_whole_ring_bitwise(sigma):
    """The estimation kernel the same way: holding vertex robots on chunk edges, chains of
    one robot (a vertex predecessor holds instead of hearing the excitation)."""
    n, B = 50, 3
    vidx = np.array(EDGE_VERTICES[1:] + EDGE_VERTICES[:1])
    pred = (vidx - 1) % n
    rng = np.random.default_rng(8)
    st = _soa_state(rng, B, n)
    st["virt"] = rng.normal(size=(B, 2, vidx.size))
    st["old_virt"] = rng.normal(size=(B, 2, vidx.size))
    c = {"vidx": vidx, "pred_idx": pred, "pred_pred": (pred - 1) % n, "alpha": 0.5,
         "dt": 0.01, "sigma": sigma}
    whole, blocked = _copy(st), _copy(st)
    for steps in (23, 4, 1):
        a = fused.estimation_steps(whole, c, steps)
        b = fused.estimation_steps(blocked, c, steps, block=(8, 3))
        np.testing.assert_array_equal(a, b)
    for k in st:
        np.testing.assert_array_equal(whole[k], blocked[k])


@pytest.mark.parametrize("every_step", [True, False])
def test_rings_back_to_back_equal_one_ring_per_thread(every_step):
    """A batch of small rings stepped 3 to a buffer (the last buffer holds one) against one
    ring per buffer: bitwise equal, for both phases."""
    n, B = 50, 7
    rng = np.random.default_rng(11)
    s_idx = np.array(EDGE_VERTICES[1:] + EDGE_VERTICES[:1])
    m = s_idx.size
    c = {"s_idx": s_idx, "movers": s_idx[1:], "anchor": int(s_idx[0]),
         "lstar": np.ascontiguousarray(rng.normal(size=(m - 1, 2)).T),
         "r_star": rng.normal(size=(m, 2)), "alpha": 0.4, "dt": 0.05, "sigma": 1}
    st = _soa_state(rng, B, n)
    one, three = _copy(st), _copy(st)
    a = fused.formation_steps(one, c, 17, every_step, group=1)
    b = fused.formation_steps(three, c, 17, every_step, group=3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    pred = (s_idx - 1) % n
    e = {"vidx": s_idx, "pred_idx": pred, "pred_pred": (pred - 1) % n, "alpha": 0.5,
         "dt": 0.01, "sigma": 2}
    for x in (one, three):
        x["virt"] = np.ones((B, 2, m))
        x["old_virt"] = -np.ones((B, 2, m))
    np.testing.assert_array_equal(fused.estimation_steps(one, e, 9, group=1),
                                  fused.estimation_steps(three, e, 9, group=3))
    for k in st:
        np.testing.assert_array_equal(one[k], three[k])


def test_kernel_tracks_the_last_step_off_tolerance():
    """The formation kernel's own record of the last step with a vertex error not below the
    tolerance equals the one found from every step's errors."""
    ring = chains_ring([6, 11, 3])
    r_star = r_star_from_polygon([[0, 0], [5, 0], [2, 4]])
    q0 = np.random.default_rng(3).uniform(-3, 3, (6, ring.n, 2))
    st = {"q": fused.to_soa(q0), "v": np.zeros((6, 2, ring.n)), "vo": np.zeros((6, 2, ring.n))}
    s_idx = np.asarray(ring.vertices)
    c = {"s_idx": s_idx, "movers": s_idx[1:], "anchor": int(s_idx[0]),
         "lstar": np.ascontiguousarray((r_star[:-1] / np.asarray(ring.chain_sizes)[:-1, None]).T),
         "r_star": r_star, "alpha": 0.5, "dt": 0.05, "sigma": 1}
    err, _, _, bad = fused.formation_steps(st, c, 2000, True, tolerance=0.05)
    off = ~(err.max(axis=-1) < 0.05)
    expect = np.where(off.any(axis=0), err.shape[0] - 1 - np.argmax(off[::-1], axis=0), -1)
    assert (expect > 0).all() and (expect < 1999).all()  # crossed within the call
    np.testing.assert_array_equal(bad, expect)


def test_blocking_needs_three_chunks_of_a_block():
    with pytest.raises(ValueError, match="cannot be blocked"):
        fused.layout(16, block=(8, 3))
    with pytest.raises(ValueError, match="cannot be blocked"):
        fused.layout(50, block=(8, 9))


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
