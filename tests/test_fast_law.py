"""The fast formation law: the law against a direct computation, its exact analysis against
the assembled matrices, and every executor running the same law."""

import numpy as np
import pytest

from polyformation.cli import main
from polyformation.errors import InputError, UnstableError
from polyformation.io.scenario import BUILTIN, load_scenario
from polyformation.model import laws
from polyformation.model.analysis import check_ring, require_stable
from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.model.stability import (
    fast_best_gains,
    fast_formation_matrix,
    fast_max_stable_delta,
    fast_spectral_radius,
    formation_modes,
    last_chain_modes,
    ring_fast_matrix,
    transient_peak,
)
from polyformation.robot.agent import RobotRing
from polyformation.sim.formation_phase import run_formation
from polyformation.sim.simulation import run_scenario


def test_the_law_is_heavy_ball_on_predicted_positions():
    rng = np.random.default_rng(0)
    q, qp, qs, v, vp, vs = rng.normal(size=(6, 5, 2))
    dt, g, b = 0.05, 30.0, 0.8
    got = laws.fast_midpoint_law(q, qp, qs, v, vp, vs, dt, g, b)
    pred = lambda x, u: x + dt * u  # noqa: E731
    want = b * v + g * 0.5 * (pred(qp, vp) + pred(qs, vs) - 2 * pred(q, v))
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    ls = rng.normal(size=(5, 2))
    got = laws.fast_vertex_law(q, qp, v, vp, ls, dt, g, b)
    np.testing.assert_allclose(got, b * v + g * (pred(qp, vp) - pred(q, v) - ls), atol=1e-13)


@pytest.mark.parametrize("n_chain", [1, 2, 3, 7, 20])
@pytest.mark.parametrize("delta,beta", [(0.3, 0.0), (0.9, 0.5), (1.7, 0.93)])
def test_mode_radii_match_the_assembled_chain(n_chain, delta, beta):
    dt = 0.05
    M = fast_formation_matrix(n_chain, delta / dt, dt, beta)
    radius = float(np.abs(np.linalg.eigvals(M)).max())
    assert fast_spectral_radius(formation_modes(n_chain), delta, beta) == pytest.approx(
        radius, abs=1e-6)


def test_stable_range_is_exact():
    for n_chain in (2, 5, 20, 50):
        for beta in (0.0, 0.6, 0.9):
            c = formation_modes(n_chain)
            lim = fast_max_stable_delta(c, beta)
            dt = 0.1
            inside = np.abs(np.linalg.eigvals(fast_formation_matrix(n_chain, 0.999 * lim / dt,
                                                                     dt, beta))).max()
            outside = np.abs(np.linalg.eigvals(fast_formation_matrix(n_chain, 1.001 * lim / dt,
                                                                      dt, beta))).max()
            assert inside < 1.0 < outside


def test_polyak_gains_are_the_fastest_common_gains():
    for n_chain in (5, 20, 60):
        delta, beta, rho = fast_best_gains(n_chain)
        c = formation_modes(n_chain)
        assert fast_spectral_radius(c, delta, beta) == pytest.approx(rho, abs=1e-6)
        grid = [(d, b) for d in np.linspace(0.2, 3.5, 45) for b in np.linspace(0, 0.98, 50)]
        best = min(fast_spectral_radius(c, d, b) for d, b in grid)
        assert rho <= best + 1e-6
        # the distance to 1 shrinks like pi / (2 N) (the first-order law: like pi^2 / (8 N^2))
        assert 1 - rho > 1.3 / n_chain


def test_ring_spectrum_is_the_union_of_the_chains():
    ring = Ring(17, (0, 4, 9, 13))
    delta, beta, dt = 0.7, 0.6, 0.1
    M = ring_fast_matrix(ring.n, ring.vertices, delta / dt, dt, beta)
    got = np.sort(np.abs(np.linalg.eigvals(M)))
    want = []
    sizes = ring.chain_sizes
    for i, size in enumerate(sizes):
        c = formation_modes(int(size)) if i < ring.m - 1 else last_chain_modes(int(size))
        for cj in c:
            b = -(1 + beta - delta * (1 - cj))
            want.extend(np.abs(np.roots([1, b, beta])))
    # the ring is a cascade of chains: its 2 (n - 1) eigenvalues are the chains' modes' roots
    # (equal chains repeat them, and a repeated eigenvalue of a cascade is computed only to
    # about the cube root of the rounding error)
    assert got.size == 2 * (ring.n - 1) == len(want)
    np.testing.assert_allclose(got, np.sort(want), atol=1e-4)


def test_check_ring_refuses_gains_past_the_limit():
    ring = Ring(120, (1, 21, 41, 61, 81, 101))
    ok = check_ring(ring, estimation_sigma=None, estimation_delta=None, formation_sigma=1,
                    formation_delta=1.8, formation_law="fast", formation_beta=0.85)
    require_stable(ring, ok)
    bad = check_ring(ring, estimation_sigma=None, estimation_delta=None, formation_sigma=1,
                     formation_delta=1.9, formation_law="fast", formation_beta=0.85)
    with pytest.raises(UnstableError, match=r"fast law, beta=0\.85.*alpha\*dt < 1\.85286"):
        require_stable(ring, bad)


def _fast_scenario(**formation):
    d = dict(BUILTIN["hexagon-120"])
    f = {k: v for k, v in d["formation"].items() if k != "alpha"}
    d["formation"] = {**f, "law": "fast", **formation}
    return d


def test_scenario_gets_the_fastest_gains_unless_given():
    sc = load_scenario(_fast_scenario())
    delta, beta, _ = fast_best_gains(20)
    assert sc.formation.alpha * sc.formation.dt == pytest.approx(delta)
    assert sc.formation.beta == pytest.approx(beta)
    sc = load_scenario(_fast_scenario(alpha=10.0, beta=0.5))
    assert (sc.formation.alpha, sc.formation.beta) == (10.0, 0.5)
    with pytest.raises(InputError, match="beta goes with a law"):
        load_scenario({**BUILTIN["triangle-7"], "formation": {"beta": 0.5}})


def test_engine_and_per_robot_program_run_the_same_law():
    ring = Ring(11, (0, 3, 7))
    r_star = r_star_from_polygon([[0, 0], [3, 0], [1, 2]])
    q0 = np.random.default_rng(4).uniform(-2, 2, (ring.n, 2))
    counts = ring.chain_sizes
    delta, beta, _ = fast_best_gains(int(counts.max()))
    dt = 0.1
    form = run_formation(ring, r_star, counts, q0, law="fast", beta=beta, alpha=delta / dt,
                         dt=dt, max_steps=300, record_every=1)
    swarm = RobotRing(ring, q0, strategy="latest", alpha=0.5, dt=0.01)
    swarm.start_formation(r_star, counts)
    for k in range(301):
        np.testing.assert_allclose(swarm.positions(), form.positions[k], rtol=0, atol=1e-12)
        if k < 300:
            swarm.step_formation(1, delta / dt, dt, law="fast", beta=beta)
    assert form.max_error[-1] < 1e-9


def test_mission_engine_runs_it_under_a_speed_limit():
    sc = _fast_scenario(max_steps=3000)
    sc["perturbations"] = {"max_speed": 1.0}
    res = run_scenario(sc, skip_estimation=True)
    s = res.summary()
    assert s["formation_converged_step"] is not None and s["formation_converged_step"] < 900
    assert s["final_vertex_error"] < 1e-3


def test_hexagon_forms_fast_and_near():
    res = run_scenario(_fast_scenario(), skip_estimation=True)
    assert res.summary()["formation_converged_step"] < 500  # the paper's law: about 16,000


def test_transient_peak_bounds_the_trajectory():
    ring = Ring(12, (0, 4, 8))
    delta, beta, _ = fast_best_gains(4)
    M = ring_fast_matrix(ring.n, ring.vertices, delta / 0.1, 0.1, beta)
    peak, at = transient_peak(M, 400)
    x = np.random.default_rng(1).normal(size=M.shape[0])
    y, worst = x.copy(), 0.0
    for _ in range(400):
        y = M @ y
        worst = max(worst, np.linalg.norm(y) / np.linalg.norm(x))
    assert worst <= peak + 1e-9 and peak >= 1.0


def test_cli_law(capsys):
    assert main(["run", "triangle-7", "--law", "fast", "--json"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    paper = run_scenario("triangle-7").summary()["formation_converged_step"]
    assert s["formation_law"] == "fast" and s["formation_converged_step"] < paper / 3
    assert main(["run", "triangle-7", "--law", "slow"]) == 2
    assert "unknown formation law 'slow' (choose from paper, fast, cascade)" in capsys.readouterr().err


def test_json_text_and_figures_name_the_law_that_ran_and_its_gains(capsys):
    import json

    from polyformation.viz.plotting import plot_snapshots

    res = run_scenario(_fast_triangle())
    s = res.summary()
    g = s["formation_gains"]
    assert s["formation_law"] == "fast" and s["formation_sigma"] is None
    assert g["law"] == "fast" and g["beta"] == res.formation.beta and "sigma" not in g
    assert g["alpha_dt"] == pytest.approx(res.formation.alpha * res.formation.dt)
    title = plot_snapshots(res)._suptitle.get_text()
    assert "fast law" in title and "beta" in title and "sigma" not in title
    paper = run_scenario("triangle-7").summary()
    assert paper["formation_gains"] == {"law": "paper", "alpha": 0.3, "dt": 0.2,
                                        "alpha_dt": 0.06, "sigma": 1}
    assert main(["run", "triangle-7", "--law", "fast"]) == 0
    assert "fast law, alpha*dt = " in capsys.readouterr().out
    # a mission names its law too
    assert main(["run", "triangle-7", "--law", "fast", "--crash", "3@100", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["formation_law"] == "fast" and "beta" in m["formation_gains"]


def _fast_triangle():
    import copy

    d = copy.deepcopy(BUILTIN["triangle-7"])
    d["formation"] = {"law": "fast", "dt": 0.2, "max_steps": 300}
    return d


def test_a_flight_runs_the_fast_law_as_the_engine_does():
    from polyformation.runtime.flight import fly

    d = _fast_triangle()
    # the law as it is (its 6 m/s commands would bring robots within even 0.01 m of each
    # other, and the flight's safety filter would change them)
    d["flight"] = {"safety_radius": 0.01, "max_speed": 100.0, "safety_filter": False}
    res = fly(d)
    ref = run_scenario(d, record_every=1)
    form = res.run.formation
    # the flight ends once within tolerance and slower than the tolerance per second
    assert ref.formation.converged_step() <= form.steps <= ref.formation.converged_step() + 5
    np.testing.assert_allclose(form.positions, ref.formation.positions[:form.steps + 1],
                               rtol=0, atol=1e-12)


@pytest.mark.slow
def test_robot_processes_run_the_fast_law_as_the_engine_does():
    from polyformation.runtime.launcher import run_swarm

    d = _fast_triangle()
    res = run_swarm(d)
    ref = run_scenario(d, record_every=1)
    got = res.result.formation
    np.testing.assert_allclose(got.positions, ref.formation.positions[got.record_steps],
                               rtol=0, atol=1e-12)
    assert res.summary()["formation_converged_step"] == ref.summary()["formation_converged_step"]
