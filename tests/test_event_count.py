"""The counting strategies beyond the paper: ``echo`` (an echo of motion) and ``token`` (a
hop-count token). Each is checked against a direct computation: the echo's law step by step,
the count of every chain size, the vectorized program against the per-robot swarm, the
mission engine against the engine, and the counts under noise, loss and delay."""

import numpy as np
import pytest

from polyformation.cli import main
from polyformation.io.scenario import load_scenario
from polyformation.model import laws
from polyformation.model.estimators import echo_count, estimate_count
from polyformation.model.perturb import Perturbations
from polyformation.model.ring import Ring
from polyformation.robot.agent import RobotRing
from polyformation.sim.engine import run_estimation
from polyformation.studies.counting import perturbed, settling


def _chain_by_hand(n: int, steps: int):
    """The echo on one chain of ``n`` robots written out directly from the rules of the
    docs (no program, no law function): robot 0 and the caller ``n`` still; the caller's call
    is first heard at instant 7; robot j steps out three instants after robot j+1 did (its step
    is flown, then read twice), robot 1 turns six instants after its own step out, and robot j
    steps back three instants after robot j-1 did. Returns each robot's displacement (in
    pulses) per instant."""
    out_at = {n - 1: 7}  # robot n-1 decides when it hears the call
    for j in range(n - 2, 0, -1):
        out_at[j] = out_at[j + 1] + 3
    back_at = {1: out_at[1] + 6}
    for j in range(2, n):
        back_at[j] = back_at[j - 1] + 3
    disp = np.zeros((steps, n + 1))
    for j in range(1, n):
        disp[out_at[j] + 2:, j] += 1  # flown over [decision + 1, decision + 2]
        disp[back_at[j] + 2:, j] -= 1
    return disp


@pytest.mark.parametrize("n", [2, 3, 7, 20])
def test_the_echo_moves_as_written_by_hand(n):
    ring = Ring.single_chain(n)
    q0 = np.zeros((n + 1, 2))
    q0[:, 1] = np.arange(n + 1)  # along y: the pulse (along x) never brings two robots closer
    swarm = RobotRing(ring, q0, strategy="echo", alpha=0.5, dt=0.01)
    steps = 6 * n + 12
    disp = []
    for _ in range(steps):
        disp.append((swarm.positions() - q0)[:, 0] / 0.01)
        swarm.step_estimation()
    np.testing.assert_allclose(np.array(disp), _chain_by_hand(n, steps), atol=1e-9)


def test_relay_law_cases():
    t, f = np.array([True]), np.array([False])
    idle, out, wait = (np.array([s]) for s in (laws.RELAY_IDLE, laws.RELAY_OUT, laws.RELAY_WAIT))
    assert [a.tolist() for a in laws.relay_law(idle, [0], f, f, f)] == [[0], [1], [0]]
    assert [a.tolist() for a in laws.relay_law(idle, [0], f, f, t)] == [[1], [2], [0]]
    # the predecessor followed: wait for it
    assert [a.tolist() for a in laws.relay_law(out, [5], t, f, f)] == [[0], [3], [6]]
    assert [a.tolist() for a in laws.relay_law(out, [4], f, f, f)] == [[0], [2], [5]]
    assert [a.tolist() for a in laws.relay_law(out, [5], f, f, f)] == [[-1], [4], [6]]
    assert [a.tolist() for a in laws.relay_law(wait, [9], t, f, f)] == [[0], [3], [9]]
    assert [a.tolist() for a in laws.relay_law(wait, [9], f, f, f)] == [[-1], [4], [9]]
    assert echo_count(np.array([0, 6, 12, 294, 7])).tolist() == [-1, 2, 3, 50, -1]
    t_ = np.array([True, True, False, False])
    assert laws.level(t_, np.array([True, False, True, False]),
                      np.array([False, False, True, True])).tolist() == [True, False, True, False]
    with pytest.raises(ValueError, match="events"):
        estimate_count(0.5, 0.005, "echo")


@pytest.mark.parametrize("strategy, steps", [("echo", lambda n: 6 * n + 5),
                                             ("token", lambda n: n)])
def test_every_chain_size_up_to_50_is_exact_within_10n_steps(strategy, steps):
    rows = settling(strategy, range(2, 51), runs=2)
    for r in rows:
        n = r["robots"]
        assert (r["correct"], r["wrong"], r["no_stop"]) == (2, 0, 0), r
        assert r["max_settled_step"] == r["max_stopped_step"] == steps(n), r
        assert r["max_settled_step"] <= 10 * n


def test_echo_leaves_every_robot_where_it_started():
    ring = Ring(30, (0, 1, 5, 17))  # chains of 1, 4, 12 and 13
    q0 = np.random.default_rng(3).uniform(-5, 5, (4, 30, 2))
    est = run_estimation(ring, q0, strategy="echo", dt=0.01, record_every=1)
    assert est.estimate.tolist() == [[1, 4, 12, 13]] * 4
    np.testing.assert_allclose(est.q, q0, atol=1e-12)
    np.testing.assert_allclose(est.v, 0.0, atol=1e-12)
    # the largest step is one pulse along the excitation, and nothing moves across it
    assert np.abs(est.positions - q0[None]).max() == pytest.approx(0.01)
    np.testing.assert_allclose(est.positions[..., 1], np.broadcast_to(q0[..., 1],
                                                                      est.positions[..., 1].shape))


@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_the_vectorized_program_equals_the_per_robot_swarm(strategy):
    rng = np.random.default_rng(11)
    for _ in range(3):
        n = int(rng.integers(8, 30))
        verts = tuple(sorted(set([0] + rng.choice(np.arange(1, n), 3, replace=False).tolist())))
        ring = Ring(n, verts)
        q0 = rng.uniform(-3, 3, (n, 2))
        est = run_estimation(ring, q0, strategy=strategy, alpha=0.1, dt=1.0, record_every=1)
        swarm = RobotRing(ring, q0, strategy=strategy, alpha=0.1, dt=1.0)
        np.testing.assert_allclose(est.positions[est.steps], est.q, atol=0)
        for k in range(est.steps + 1):  # the last count is declared at instant est.steps
            np.testing.assert_allclose(swarm.positions(), est.positions[k], atol=1e-12)
            swarm.step_estimation()
        finals = swarm.finals()
        assert [f["estimate"] for f in finals] == est.estimate.tolist() == list(ring.chain_sizes)
        assert [f["instant"] for f in finals] == est.stopped_step.tolist()


@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_the_mission_engine_counts_as_the_engine(strategy):
    from polyformation.io.scenario import EstimationConfig
    from polyformation.sim.mission import run_mission

    ring = Ring(24, (0, 3, 11, 12))
    q0 = np.random.default_rng(2).uniform(-2, 2, (24, 2))
    est = run_estimation(ring, q0, strategy=strategy, dt=0.01)
    res = run_mission(ring, [[1, 0], [0, 1], [-1, 0], [0, -1]], q0,
                      estimation=EstimationConfig(strategy=strategy))
    by_chain = {tuple(e["chain"]): (e["estimate"], e["stopped"]) for e in res.estimates}
    ends = np.roll(ring.vertices, -1)
    assert [by_chain[(int(u), int(w))] for u, w in zip(ring.vertices, ends)] == list(
        zip(est.estimate.tolist(), est.stopped_step.tolist()))


@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_counts_stay_exact_under_noise_loss_and_delay(strategy):
    """5 % velocity noise, 30 % loss and 3 steps of delay, alone and together (the study's
    grid); a few runs here, 1,000 per point in benchmarks/bench_counting.py."""
    for row in perturbed(strategy, 12, runs=8):
        assert (row["correct"], row["wrong"], row["no_stop"]) == (8, 0, 0), row


@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_the_compiled_engine_counts_by_events_bit_equal_to_the_program(strategy):
    """The engine's estimation by events on the compiled robot (``robot.compiled.RobotRows``):
    every field of the phase equal to the NumPy program's, to the last bit."""
    from polyformation.robot.compiled import FastRobot, make_robot
    from polyformation.robot.program import Params

    ring = Ring.from_chain_sizes([9, 1, 4, 2], min_vertices=3)
    q0 = np.random.default_rng(1).uniform(-1, 1, (3, ring.n, 2))
    for kw in ({"continue_for": 0.5, "record_every": 3},
               {"truth": ring.chain_sizes, "history": False}):
        a, b = (run_estimation(ring, q0, strategy=strategy, dt=0.01, engine=e, **kw)
                for e in ("numpy", "fused"))
        assert (a.engine, b.engine) == ("numpy", "fused")
        assert a.steps == b.steps and a.horizon == b.horizon
        assert b.estimate[0].tolist() == [9, 1, 4, 2]
        for f in ("estimate", "stopped_step", "q", "v", "v_old", "ratio", "value",
                  "positions", "velocities", "record_steps", "settled"):
            x, y = getattr(a, f), getattr(b, f)
            assert (x is None) == (y is None), f
            if x is not None:
                np.testing.assert_array_equal(np.asarray(x, float), np.asarray(y, float), f)
    assert type(make_robot(Params.make(delta_e=0.1, dt=1.0, strategy=strategy))) is FastRobot


@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_the_compiled_mission_counts_by_events_as_the_program(strategy):
    """The mission kernel runs the event strategies (``robot.event_steps`` compiled): the
    same counts at the same instants and the same positions as the NumPy backend."""
    from polyformation.io.scenario import EstimationConfig
    from polyformation.sim.mission import run_mission

    ring = Ring.from_chain_sizes([9, 1, 4], min_vertices=3)
    q0 = np.random.default_rng(3).uniform(-2, 2, (2, ring.n, 2))
    kw = dict(ring=ring, r_star=[[1, 0], [-1, 1], [0, -1]], q0=q0,
              estimation=EstimationConfig(strategy=strategy), formation=None)
    a, b = (run_mission(backend=x, **kw) for x in ("numpy", "fused"))
    assert b.backend == "fused" and a.steps == b.steps
    assert [(e["run"], e["chain"], e["estimate"], e["stopped"]) for e in a.estimates] == \
        [(e["run"], e["chain"], e["estimate"], e["stopped"]) for e in b.estimates]
    assert sorted(e["estimate"] for e in b.estimates if e["run"] == 0) == [1, 4, 9]
    np.testing.assert_array_equal(a.q, b.q)


def test_position_noise_of_a_tenth_of_the_pulse_keeps_the_echo_exact():
    row = perturbed("echo", 10, runs=20, grid=[{"noise_position": 1e-3}])[0]
    assert (row["correct"], row["wrong"], row["no_stop"]) == (20, 0, 0), row


def test_estimate_command_reports_the_event_strategies(capsys):
    from polyformation.cli import main

    assert main(["estimate", "--robots", "30", "--strategy", "echo"]) == 0
    out = capsys.readouterr().out
    assert "an echo of motion" in out and "estimate: 30" in out and "step 185" in out
    assert "every robot is back where it started (largest offset 0 m)" in out
    assert main(["estimate", "--robots", "30", "--strategy", "token", "--loss", "0.3"]) == 0
    assert "estimate: 30" in capsys.readouterr().out


@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_a_mission_recounts_after_a_leave_and_a_join(strategy):
    """After the formation has settled a robot leaves and another joins: the two chains that
    changed count themselves again, right, while the robots of the formation move."""
    from polyformation.io.scenario import load_scenario
    from polyformation.sim.mission import run_mission

    sc = load_scenario({"name": "t", "robots": 7, "vertices": [0, 2, 5],
                        "r_star": [[1, -2], [2, 2], [-3, 0]],
                        "estimation": {"strategy": strategy, "alpha": 0.1, "dt": 1.0},
                        "formation": {"alpha": 0.3, "dt": 0.2, "max_steps": 2000}})
    events = [{"step": 600, "leave": 3},
              {"step": 1200, "join": {"after": 5, "position": [0.5, 0.5]}}]
    for pert in (Perturbations(), Perturbations(delay=2, loss=0.2, noise_velocity=0.01)):
        res = run_mission(sc.ring(), sc.desired_r_star(), sc.initial_positions(),
                          estimation=sc.estimation, formation=sc.formation, events=events,
                          perturbations=pert)
        got = [(e["chain"], e["robots"], e["estimate"], e["trigger"]) for e in res.estimates]
        assert all(size == est for _, size, est, _ in got), got
        assert [(c, t) for c, _, _, t in got if t == "news"] == [([2, 5], "news"),
                                                                   ([5, 0], "news")], got
        assert res.summary()["final_vertex_error"] < 0.1


def test_a_sweep_runs_the_event_strategies(tmp_path, capsys):
    import csv

    from polyformation.cli import main

    spec = tmp_path / "s.toml"
    spec.write_text('kind = "estimate"\n[grid]\nrobots = [6]\nstrategy = ["echo", "token"]\n'
                    'alpha = [0.5]\ndt = [0.01]\nseed = { start = 0, count = 2 }\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "s.csv"), "--serial"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "s.csv")))
    assert sorted((r["strategy"], r["estimate"], r["stopped_step"]) for r in rows) == [
        ("echo", "6", "41"), ("echo", "6", "41"), ("token", "6", "6"), ("token", "6", "6")]
    assert all(r["spectral_radius"] == "" and r["stable"] == "True" for r in rows)


def test_a_broken_echo_starts_a_new_round_instead_of_declaring():
    from polyformation.robot import program as prog

    p = prog.Params.make(delta_e=0.005, dt=0.01, strategy="echo")
    st = prog.State.blank((1,))
    st.is_vertex[:], st.vu[:], st.vd[:] = True, 3, 2
    st.rp_ver[:], st.echo[:], st.t_first[:] = 3, -1, 5  # an echo time that is no whole echo
    done, capped = prog.estimate(st, 40, np.array([True]), p)
    assert not done[0] and not capped[0]
    assert st.vu.tolist() == [5] and st.trigger.tolist() == ["echo"]
    assert st.echo.tolist() == [0] and st.t_first.tolist() == [-1] and st.started.tolist() == [40]
    assert np.isnan(st.last_x[0])


def test_run_takes_the_strategy_and_the_figure_says_what_it_shows(capsys):
    import json

    from polyformation.cli import main
    from polyformation.sim.simulation import run_scenario
    from polyformation.viz.plotting import plot_estimates

    assert main(["run", "triangle-7", "--strategy", "echo", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["estimation_strategy"] == "echo" and s["estimation_steps"] == 23
    assert [c["estimate"] for c in s["chains"]] == [2, 3, 2]
    assert main(["run", "triangle-7", "--strategy", "quick"]) == 2
    err = capsys.readouterr().err
    assert "unknown strategy 'quick'" in err and err.count("\n") == 1
    res = run_scenario({"name": "t", "robots": 7, "vertices": [0, 2, 5],
                        "r_star": [[1, -2], [2, 2], [-3, 0]],
                        "estimation": {"strategy": "token", "alpha": 0.1, "dt": 1.0}})
    ax = plot_estimates(res).axes[0]
    assert "count declared" in ax.get_title() and ax.get_xlim()[0] == 0


def test_the_former_name_fast_still_counts_by_echo_with_a_one_line_notice(capsys):
    import json

    assert main(["estimate", "--robots", "6", "--strategy", "fast", "--json", "-q"]) == 0
    out, err = capsys.readouterr()
    assert err == "polyform: notice: the strategy 'fast' is now called 'echo'\n"
    assert json.loads(out)["strategy"] == "echo"
    with pytest.warns(FutureWarning, match="now called 'echo'"):
        sc = load_scenario("triangle-7").replace(estimation={"strategy": "fast"})
    assert sc.estimation.strategy == "echo"
