"""The vectorized engine against the paper's matrices, the per-robot agents, and the truth."""

import numpy as np
import pytest
from conftest import chains_ring

from polyformation.model import stability as S
from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.robot.agent import RobotRing
from polyformation.sim.engine import l_star, run_estimation
from polyformation.sim.formation_phase import run_formation


def batch_positions(n, seeds, spread=10.0):
    return np.stack([np.random.default_rng(s).uniform(-spread, spread, (n, 2)) for s in seeds])


def exact_estimation(strategy, sizes, seeds, spread=10.0):
    ring = chains_ring(sizes)
    q0 = batch_positions(ring.n, seeds, spread)
    est = run_estimation(ring, q0, strategy=strategy, alpha=0.5, dt=0.01, record_every=None,
                         history=False)
    assert est.complete
    np.testing.assert_array_equal(est.estimate, np.broadcast_to(sizes, est.estimate.shape))
    return est


def test_latest_exact_for_every_chain_2_to_40():
    exact_estimation("latest", np.arange(2, 41), seeds=[1, 2, 3])


def test_two_instant_exact_for_chains_2_to_26():
    exact_estimation("two-instant", np.arange(2, 27), seeds=[1, 2, 3])


@pytest.mark.slow
def test_two_instant_exact_up_to_the_stability_limit():
    """Stable at alpha*dt = 0.005 up to 31 robots; the last ones converge very slowly."""
    assert S.estimation_spectral_radius(30, 0.005, 2) < 1 < S.estimation_spectral_radius(31, 0.005, 2)
    exact_estimation("two-instant", np.arange(27, 32), seeds=[4, 5])


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_exact_over_many_seeds_and_spreads(strategy):
    top = 41 if strategy == "latest" else 25
    for spread in (0.5, 10.0, 100.0):
        exact_estimation(strategy, np.arange(2, top), seeds=range(10, 18), spread=spread)


@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_exact_from_collinear_even_start(strategy):
    """No transient from the positions: the vertex robot first sees a semi-infinite chain."""
    sizes = np.arange(2, 26)
    ring = chains_ring(sizes)
    q0 = np.zeros((ring.n, 2))
    q0[:, 0] = np.arange(ring.n)
    est = run_estimation(ring, q0, strategy=strategy, alpha=0.5, dt=0.01, record_every=None)
    np.testing.assert_array_equal(est.estimate, sizes)


@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_seven_robot_experiment(strategy):
    """Section V-C: S = {0, 2, 5}, chains of 2, 3, 2, dt = 1, alpha = 0.1."""
    ring = Ring(7, (0, 2, 5))
    q0 = batch_positions(7, range(20), spread=2.0)
    est = run_estimation(ring, q0, strategy=strategy, alpha=0.1, dt=1.0, record_every=None)
    np.testing.assert_array_equal(est.estimate, np.broadcast_to([2, 3, 2], (20, 3)))
    assert (est.stopped_step > 0).all() and est.steps < 500


def test_printed_theorem_4_misestimates_a_chain_of_20():
    ring = chains_ring([20, 5, 7])
    q0 = batch_positions(ring.n, [0])[0]
    est = run_estimation(ring, q0, strategy="two-instant-as-printed", alpha=0.5, dt=0.01,
                         max_steps=20000, record_every=None)
    assert abs(est.value[-1, 0] - 18.2688) < 1e-3  # 19 moving robots read as 17.27
    assert est.stopped_step[0] == -1  # 18.27 is not within the band of any integer
    assert est.estimate[0] == 18


def test_settled_step_semantics():
    ring = chains_ring([12, 3, 7])
    q0 = batch_positions(ring.n, [3])[0]
    est = run_estimation(ring, q0, strategy="latest", alpha=0.5, dt=0.01, continue_for=1.0,
                         record_every=None)
    settled = est.settled_step(ring.chain_sizes)
    for i, size in enumerate(ring.chain_sizes):
        k = settled[i]
        assert 0 <= k <= est.stopped_step[i]
        assert np.all(np.rint(est.value[k:, i]) == size)
        if k > 0:
            assert np.rint(np.nan_to_num(est.value[k - 1, i], nan=-1)) != size


def matrix_chain_run(nprime, q_moving, alpha, dt, sigma, steps, excitation):
    """Iterate the paper's compact form for one chain with both ends at the origin."""
    A = S.estimation_matrix(nprime, alpha, dt, sigma)
    dim = A.shape[0]
    s = np.zeros((dim, 2))
    s[:nprime] = q_moving
    b = np.zeros((dim, 1))
    b[-1] = 0.5
    virt = np.array(excitation, float)
    prev_virt = np.zeros(2)  # nothing was sent before instant 0
    out = [s[-nprime:].copy()]
    for _ in range(steps):
        u = virt if sigma == 1 else prev_virt
        s = A @ s + b @ u[None, :]
        prev_virt, virt = virt, -virt
        out.append(s[-nprime:].copy())
    return np.array(out)


@pytest.mark.parametrize("sigma,strategy", [(1, "latest"), (2, "two-instant")])
def test_engine_matches_the_papers_matrix_form(sigma, strategy):
    n = 12
    ring = Ring(n + 1, (0, n), min_vertices=2)
    q0 = np.zeros((n + 1, 2))
    q0[1:n] = np.random.default_rng(7).uniform(-5, 5, (n - 1, 2))
    est = run_estimation(ring, q0, strategy=strategy, alpha=0.5, dt=0.01, max_steps=300,
                         record_every=1)
    steps = est.record_steps[-1]
    ref = matrix_chain_run(n - 1, q0[1:n], 0.5, 0.01, sigma, steps, (1.0, 0.0))
    got = est.velocities[:, 1:n]
    scale = np.abs(ref).max()
    np.testing.assert_allclose(got, ref[: got.shape[0]], rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("strategy,fsigma,fdelta", [("latest", 1, (0.5, 0.05)),
                                                    ("two-instant", 2, (0.1, 0.02))])
def test_engine_equals_per_robot_agents(strategy, fsigma, fdelta):
    ring = chains_ring([4, 1, 6, 3])
    q0 = np.random.default_rng(11).uniform(-3, 3, (ring.n, 2))
    k_est, k_form = 150, 400
    est = run_estimation(ring, q0, strategy=strategy, alpha=0.5, dt=0.01, max_steps=k_est,
                         record_every=1)
    swarm = RobotRing(ring, q0, strategy=strategy, alpha=0.5, dt=0.01)
    for k in range(est.steps):
        np.testing.assert_allclose(swarm.positions(), est.positions[k], atol=1e-12)
        swarm.step_estimation()
    np.testing.assert_allclose(swarm.positions(), est.q, atol=1e-12)
    np.testing.assert_allclose(swarm.velocities(), est.v, atol=1e-12)
    r_star = r_star_from_polygon([[0, 0], [4, 0], [5, 3], [1, 4]])
    counts = ring.chain_sizes
    alpha, dt = fdelta
    form = run_formation(ring, r_star, counts, est.q, est.v, est.v_old, sigma=fsigma,
                         alpha=alpha, dt=dt, max_steps=k_form, record_every=1)
    swarm.start_formation(r_star, counts)
    for k in range(k_form + 1):
        np.testing.assert_allclose(swarm.positions(), form.positions[k], atol=1e-10)
        if k < k_form:
            swarm.step_formation(fsigma, alpha, dt)


def test_batch_equals_single_runs():
    ring = chains_ring([5, 9, 3])
    q0 = batch_positions(ring.n, [1, 2, 3])
    batch = run_estimation(ring, q0, strategy="latest", alpha=0.5, dt=0.01, record_every=None)
    for b in range(3):
        one = run_estimation(ring, q0[b], strategy="latest", alpha=0.5, dt=0.01,
                             record_every=None)
        np.testing.assert_array_equal(one.estimate, batch.estimate[b])
        np.testing.assert_array_equal(one.stopped_step, batch.stopped_step[b])
        np.testing.assert_array_equal(one.ratio[: one.steps + 1], batch.ratio[: one.steps + 1, b])


def check_polygon(ring, r_star, q, tol):
    """Vertex robots at r*, the others evenly spaced on each edge."""
    counts = ring.chain_sizes
    for i in range(ring.m):
        robots = ring.chain_robots(i)
        start = q[ring.vertices[i]]
        step = r_star[i] / counts[i]
        for k, r in enumerate(robots):
            assert np.linalg.norm(q[r] - (start - k * step)) < tol
        end = q[ring.vertices[(i + 1) % ring.m]]
        assert np.linalg.norm((start - end) - r_star[i]) < tol


@pytest.mark.parametrize("sigma,alpha,dt,steps", [(1, 0.5, 0.05, 12000), (2, 0.25, 0.02, 40000),
                                                  (1, 0.3, 0.2, 4000)])
def test_formation_converges_for_unequal_chains(sigma, alpha, dt, steps):
    sizes = [3, 7, 1, 10, 4]
    ring = chains_ring(sizes)
    assert max(c for c in sizes) == 10
    polygon = [[0, 0], [6, -1], [8, 3], [5, 7], [-1, 5]]
    r_star = r_star_from_polygon(polygon)
    q0 = np.random.default_rng(5).uniform(-4, 4, (ring.n, 2))
    form = run_formation(ring, r_star, ring.chain_sizes, q0, sigma=sigma, alpha=alpha, dt=dt,
                         max_steps=steps, record_every=None)
    assert form.max_error[-1] < 1e-6
    check_polygon(ring, r_star, form.q, 1e-6)
    np.testing.assert_allclose(form.q[ring.anchor], q0[ring.anchor])  # the anchor never moves
    k = int(form.converged_step())
    assert k > 0 and np.all(form.max_error[k:] < form.tolerance)
    assert form.max_error[k - 1] >= form.tolerance


def test_formation_never_converged_is_reported():
    ring = chains_ring([20, 20, 20])
    r_star = r_star_from_polygon([[0, 0], [10, 0], [5, 8]])
    q0 = np.random.default_rng(0).uniform(-4, 4, (ring.n, 2))
    form = run_formation(ring, r_star, ring.chain_sizes, q0, sigma=1, alpha=0.5, dt=0.05,
                         max_steps=200, record_every=None)
    assert form.converged_step() == -1


def test_l_star_uses_the_estimated_count():
    ring = Ring(7, (0, 2, 5))
    ls = l_star(ring, [[1, -2], [2, 2], [-3, 0]], [2, 3, 2])
    np.testing.assert_allclose(ls[2], [0.5, -1.0])
    np.testing.assert_allclose(ls[5], [2 / 3, 2 / 3])
    assert np.all(ls[[0, 1, 3, 4, 6]] == 0)


def test_bad_initial_positions_rejected():
    ring = Ring(7, (0, 2, 5))
    with pytest.raises(ValueError, match="shape"):
        run_estimation(ring, np.zeros((6, 2)))
    with pytest.raises(ValueError, match="finite"):
        run_formation(ring, [[1, -2], [2, 2], [-3, 0]], [2, 3, 2], np.full((7, 2), np.nan))


def test_without_history_same_outcome_and_online_settling():
    ring = chains_ring([6, 2, 11, 4])
    q0 = batch_positions(ring.n, [8, 9])
    full = run_estimation(ring, q0, strategy="latest", alpha=0.5, dt=0.01, continue_for=0.5,
                          record_every=None)
    lean = run_estimation(ring, q0, strategy="latest", alpha=0.5, dt=0.01, continue_for=0.5,
                          record_every=None, history=False, truth=ring.chain_sizes)
    assert lean.value.shape[0] == 1 and full.value.shape[0] == full.horizon + 1
    np.testing.assert_array_equal(lean.estimate, full.estimate)
    np.testing.assert_array_equal(lean.stopped_step, full.stopped_step)
    np.testing.assert_array_equal(lean.settled, full.settled_step(ring.chain_sizes))
    np.testing.assert_array_equal(lean.ratio[-1], full.ratio[-1])
