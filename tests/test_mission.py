"""The mission engine: equal to the phase engine where nothing goes wrong, local re-estimation
after leaves, joins and role changes, and every perturbation doing what it says."""

import math

import numpy as np
import pytest
from conftest import chains_ring

from polyformation.errors import InputError
from polyformation.io.scenario import EstimationConfig, FormationConfig
from polyformation.model.perturb import Event, Perturbations
from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.model.shapes import shape_polygon
from polyformation.model.topology import Topology, check_events
from polyformation.sim.engine import run_estimation
from polyformation.sim.formation_phase import run_formation
from polyformation.sim.mission import run_mission

# a square of 24 robots, chains of 6; quick parameters (alpha*dt = 0.1 and 0.06)
SQUARE = [[0.0, -6.0], [6.0, 0.0], [0.0, 6.0], [-6.0, 0.0]]
EST = EstimationConfig(alpha=0.1, dt=1.0, max_steps=2000)  # a normal round stops in < 200
FORM = FormationConfig(alpha=0.3, dt=0.2, max_steps=3000)


def square_ring():
    return chains_ring([6, 6, 6, 6], min_vertices=3)


def q_start(n=24, seed=0, batch=None):
    shape = (n, 2) if batch is None else (batch, n, 2)
    return np.random.default_rng(seed).uniform(-3, 3, shape)


def by_chain(res, run=0):
    """Estimates of one run, per chain, in the order they were made."""
    out = {}
    for e in res.estimates:
        if e["run"] == run:
            out.setdefault(tuple(e["chain"]), []).append(e)
    return out


@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_estimation_equals_phase_engine(strategy):
    ring = chains_ring([10, 15, 15, 12, 8], min_vertices=3)
    q0 = np.random.default_rng(3).uniform(-5, 5, (60, 2))
    est = run_estimation(ring, q0, strategy=strategy, alpha=0.5, dt=0.01, engine="numpy")
    pentagon = r_star_from_polygon(shape_polygon("regular:5", 5.0))
    res = run_mission(ring, pentagon, q0,
                      estimation=EstimationConfig(strategy=strategy, alpha=0.5, dt=0.01))
    chains = by_chain(res)
    for i in range(ring.m):
        (e,) = chains[(ring.vertices[i], ring.vertices[(i + 1) % ring.m])]
        assert e["estimate"] == est.estimate[i]
        assert e["stopped"] == est.stopped_step[i]
    assert res.formation_start == est.steps


def test_estimation_on_the_formation_clock_gives_the_same_counts_and_steps():
    """One clock: a chain being counted at the formation's dt with alpha*dt kept."""
    ring = square_ring()
    q0 = q_start()
    est = run_estimation(ring, q0, strategy="latest", alpha=0.1, dt=1.0, engine="numpy")
    res = run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM)
    chains = by_chain(res)
    for i in range(ring.m):
        (e,) = chains[(ring.vertices[i], ring.vertices[(i + 1) % ring.m])]
        assert (e["estimate"], e["stopped"]) == (est.estimate[i], est.stopped_step[i])


@pytest.mark.parametrize("sigma", [1, 2])
def test_formation_equals_phase_engine(sigma):
    ring = square_ring()
    q0 = q_start()
    form = FormationConfig(sigma=sigma, alpha=0.3 if sigma == 1 else 0.05, dt=0.2,
                           max_steps=1500)
    ref = run_formation(ring, SQUARE, ring.chain_sizes, q0, sigma=sigma, alpha=form.alpha,
                        dt=0.2, max_steps=1500, engine="numpy")
    res = run_mission(ring, SQUARE, q0, estimation=EST, formation=form,
                      counts=ring.chain_sizes, stop_when_formed=False)
    np.testing.assert_allclose(res.max_error[:, 0], ref.max_error, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.q[0], ref.q, rtol=1e-12, atol=1e-12)
    assert res.converged[0] == ref.converged_step()
    # by default the mission ends once it has stayed within tolerance for a tenth of the run
    # (at least 20 instants), on the same path; it converged where that stretch began
    short = run_mission(ring, SQUARE, q0, estimation=EST, formation=form,
                        counts=ring.chain_sizes)
    ok = ref.max_error < form.tolerance
    last_bad, stop = -1, None
    for k in range(ok.size):
        last_bad = last_bad if ok[k] else k
        if k - last_bad >= max(20, math.ceil(0.1 * k)):
            stop = k
            break
    if stop is None:  # never settled: it runs all its steps
        assert short.steps == form.max_steps
        return
    assert short.steps == stop and short.converged[0] == last_bad + 1
    assert ref.max_error[stop:].max() < form.tolerance  # it did stay within tolerance
    np.testing.assert_array_equal(short.max_error[:, 0], res.max_error[:stop + 1, 0])


def test_batch_equals_loop_of_single_runs():
    """With the counts given every run starts its formation at instant 0, so the events fall
    on the same instants in the batch as alone (in a batch they follow the slowest run)."""
    ring = square_ring()
    q0 = q_start(batch=3)
    events = [{"step": 100, "leave": 3}]
    batch = run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM, events=events,
                        counts=ring.chain_sizes, stop_when_formed=False)
    for b in range(3):
        one = run_mission(ring, SQUARE, q0[b], estimation=EST, formation=FORM, events=events,
                          counts=ring.chain_sizes, stop_when_formed=False)
        assert one.steps == batch.steps
        np.testing.assert_array_equal(one.q[0], batch.q[b])
        mine = [{**e, "run": 0} for e in batch.estimates if e["run"] == b]
        assert sorted(mine, key=str) == sorted(one.estimates, key=str)


def test_leave_recount_only_the_chain_that_changed_and_recover():
    ring = square_ring()
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      events=[{"step": 1000, "leave": 8}])
    chains = by_chain(res)
    first, again = chains[(6, 12)]
    assert (first["estimate"], again["estimate"], again["robots"]) == (6, 5, 5)
    assert again["trigger"] in ("leave", "news")
    assert again["started"] >= res.formation_start + 1000
    for c in [(0, 6), (12, 18), (18, 0)]:
        assert len(chains[c]) == 1  # the rest kept its formation
    (rec,) = res.recovery()
    assert rec["recovered_instant"] is not None
    assert res.final_error < FORM.tolerance
    assert 8 not in res.order and len(res.order) == 23


def test_join_is_counted_and_the_formation_recovers():
    ring = square_ring()
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      events=[{"step": 800, "join": {"after": 14, "position": [5.0, 5.0]}}])
    (ev,) = res.events
    assert ev["id"] == 24
    first, again = by_chain(res)[(12, 18)]
    assert (again["estimate"], again["robots"]) == (7, 7)
    assert res.order.index(24) == res.order.index(14) + 1
    assert res.final_error < FORM.tolerance


def test_vertex_leave_hands_over_to_its_predecessor():
    ring = square_ring()
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      events=[{"step": 800, "leave": 12}])
    assert res.events[0]["heir"] == 11
    assert res.vertices == [0, 6, 11, 18]
    chains = by_chain(res)
    assert [(e["estimate"], e["robots"]) for e in chains[(6, 11)]] == [(5, 5)]
    assert [(e["estimate"], e["robots"]) for e in chains[(11, 18)]] == [(6, 6)]
    assert res.final_error < FORM.tolerance


def test_anchor_leave_hands_the_anchor_over():
    ring = square_ring()
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      events=[{"step": 500, "leave": 0}])
    assert res.vertices[0] == 23
    assert res.final_error < FORM.tolerance


def test_vertex_leave_between_two_vertex_robots_is_refused():
    ring = chains_ring([1, 1, 11, 11], min_vertices=3)  # vertices 0, 1, 2, 13
    with pytest.raises(InputError, match="both its neighbours are vertex robots"):
        check_events(ring, SQUARE, [{"step": 5, "leave": 1}])


def test_new_polygon_and_new_vertex_robots():
    ring = square_ring()
    triangle = [[6.0, -6.0], [0.0, 12.0], [-6.0, -6.0]]
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      events=[{"step": 300, "r_star": [[0, -5], [5, 0], [0, 5], [-5, 0]]},
                              {"step": 1200, "vertices": [0, 8, 16], "r_star": triangle}])
    assert res.vertices == [0, 8, 16]
    chains = by_chain(res)
    assert [e["estimate"] for e in chains[(0, 8)]] == [8]
    assert [e["estimate"] for e in chains[(8, 16)]] == [8]
    assert [e["estimate"] for e in chains[(16, 0)]] == [8]
    assert len(chains[(0, 6)]) == 1  # the polygon change needed no recount
    np.testing.assert_allclose(res.r_star, triangle)
    assert res.final_error < FORM.tolerance


def test_topology_ids_and_refusals():
    t = Topology(square_ring(), SQUARE, capacity=25)
    t.join(after=23, new=24)
    assert t.order()[-1] == 24 and t.chain_sizes().tolist() == [6, 6, 6, 7]
    with pytest.raises(InputError, match="robot 99 is not in the ring"):
        t.leave(99)
    with pytest.raises(InputError, match="give r_star"):
        t.set_vertices([0, 12, 18])
    with pytest.raises(InputError, match="ring order"):
        t.set_vertices([0, 18, 12, 6])
    with pytest.raises(InputError, match="formation runs only"):
        check_events(square_ring(), SQUARE, [{"step": 10**6, "leave": 2}], max_steps=3000)


def test_events_are_validated_one_line():
    for bad, msg in [({"step": 1}, "exactly one of"),
                     ({"step": 1, "leave": 2, "join": {}}, "exactly one of"),
                     ({"step": 1, "leave": 2, "extra": 1}, "unknown key 'extra'"),
                     ({"step": -2, "leave": 2}, ">= 0"),
                     ({"step": 1, "join": {"after": 1, "position": [1]}}, "pair"),
                     ({"step": 1, "r_star": "abc"}, r"list of \[x, y\] pairs")]:
        with pytest.raises(InputError, match=msg):
            Event.make(bad)


def test_saturation_bounds_every_speed():
    ring = square_ring()
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      perturbations=Perturbations(max_speed=0.5), record_every=1)
    speeds = np.linalg.norm(np.diff(res.positions[:, 0], axis=0), axis=-1) / res.dt
    assert np.nanmax(speeds) <= 0.5 + 1e-9
    assert res.final_error < FORM.tolerance


def test_a_crashed_robot_stays_where_it_stopped_until_its_silence_is_detected():
    ring = square_ring()
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      perturbations=Perturbations(crashes=({"robot": 3, "step": 200},),
                                                  silence_timeout=0),
                      record_every=1)
    pos = res.positions[:, 0, 3]
    assert np.ptp(pos[201:], axis=0).max() == 0.0
    assert np.ptp(pos[:201], axis=0).max() > 0.0
    assert res.events == [] and 3 in res.order  # never detected: still sensed where it stopped


@pytest.mark.parametrize("robot, heir", [(3, None), (6, 5)])
def test_a_crash_is_detected_by_silence_and_the_ring_repaired(robot, heir):
    """Both neighbours of a robot that crashed hear nothing from it; after silence_timeout
    instants it is removed from the ring as by a leave (a vertex role goes to its heir), its
    chain is counted again and the formation recovers."""
    ring = square_ring()
    T = 20
    res = run_mission(ring, SQUARE, q_start(), estimation=EST, formation=FORM,
                      perturbations=Perturbations(crashes=({"robot": robot, "step": 400},),
                                                  silence_timeout=T), record_every=1)
    (ev,) = res.events
    # the last message arrived at instant 399; by 400 + T - 1 the robots missed T of them
    assert ev["instant"] == 400 + T and ev["silent"] == robot and ev["crashed"]
    assert ev["detected_by"] == sorted([robot - 1, robot + 1]) and ev["repaired"]
    assert ev.get("heir") == heir and robot not in res.order
    assert np.ptp(res.positions[201:400 + T, 0, robot], axis=0).max() > 0.0
    assert np.all(np.isnan(res.positions[-1, 0, robot]))
    recount = [e for e in res.estimates if e["started"] >= 400 + T]
    assert recount and all(e["estimate"] == e["robots"] for e in recount)
    assert res.final_error < FORM.tolerance and res.converged[0] > 400 + T


def test_noise_is_seeded_and_zero_perturbations_are_ideal():
    ring = square_ring()
    q0 = q_start()
    ideal = run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM)
    zero = run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM,
                       perturbations=Perturbations(seed=5))
    np.testing.assert_array_equal(ideal.q, zero.q)
    noisy = [run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM,
                         perturbations=Perturbations(noise_position=0.01, seed=s))
             for s in (1, 1, 2)]
    np.testing.assert_array_equal(noisy[0].q, noisy[1].q)
    assert not np.array_equal(noisy[0].q, noisy[2].q)
    assert noisy[0].final_error > ideal.final_error


def test_delay_and_loss_change_what_a_robot_hears():
    ring = square_ring()
    q0 = q_start()
    ideal = run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM)
    late = run_mission(ring, SQUARE, q0, estimation=EST, formation=FORM,
                       perturbations=Perturbations(delay=1))
    assert not np.array_equal(late.q, ideal.q)
    ring1 = Ring.single_chain(8)
    q1 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-2, 2, (7, 2)))
    lossy = EstimationConfig(alpha=0.1, dt=1.0, max_steps=3000, stale_messages="alternate")
    res = run_mission(ring1, [[1.0, 0.0], [-1.0, 0.0]], q1, estimation=lossy,
                      perturbations=Perturbations(loss=0.05, seed=3))
    (e,) = by_chain(res)[(0, 8)]
    assert (e["estimate"], e["forced"]) == (8, False)


def test_estimation_cap_forces_a_round_to_end():
    ring1 = Ring.single_chain(8)
    q1 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-2, 2, (7, 2)))
    res = run_mission(ring1, [[1.0, 0.0], [-1.0, 0.0]], q1,
                      estimation=EstimationConfig(alpha=0.1, dt=1.0, max_steps=40),
                      perturbations=Perturbations(noise_velocity=0.5))
    (e,) = by_chain(res)[(0, 8)]
    assert e["forced"] and e["stopped"] == 40


SQUARE_EVENTS = {
    "name": "square-24", "robots": 24, "vertices": [0, 6, 12, 18], "r_star": SQUARE,
    "estimation": {"alpha": 0.1, "dt": 1.0, "max_steps": 2000},
    "formation": {"alpha": 0.3, "dt": 0.2, "max_steps": 2500}, "initial": {"spread": 3.0},
    "events": [{"step": 600, "leave": 8},
               {"step": 1200, "join": {"after": 14, "position": [5.0, 5.0]}}]}


def test_run_json_reports_events_and_every_estimate(tmp_path, capsys):
    import json

    from polyformation.cli import main

    path = tmp_path / "sq.toml"
    path.write_text(
        'name = "square-24"\nrobots = 24\nvertices = [0, 6, 12, 18]\n'
        "r_star = [[0, -6], [6, 0], [0, 6], [-6, 0]]\n"
        "[estimation]\nalpha = 0.1\ndt = 1.0\nmax_steps = 2000\n"
        "[formation]\nalpha = 0.3\ndt = 0.2\nmax_steps = 2500\n[initial]\nspread = 3.0\n"
        "[[events]]\nstep = 600\nleave = 8\n"
        "[[events]]\nstep = 1200\njoin = { after = 14, position = [5.0, 5.0] }\n")
    assert main(["run", str(path), "--json", "--out", str(tmp_path / "out")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [e["what"] for e in d["events"]] == ["step 600: robot 8 leaves",
                                               "step 1200: a robot joins after robot 14 at "
                                               "[5.0, 5.0]"]
    assert d["events"][1]["id"] == 24
    per_chain = {}
    for e in d["estimates"]:
        per_chain.setdefault(tuple(e["chain"]), []).append((e["estimate"], e["robots"]))
    assert per_chain[(6, 12)] == [(6, 6), (5, 5)]
    assert per_chain[(12, 18)] == [(6, 6), (7, 7)]
    assert all(est == true for v in per_chain.values() for est, true in v)
    assert all(r["recovered_instant"] is not None for r in d["recovery"])
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "mission.npz", "mission.png", "summary.json"]


def test_mission_save_load_and_animation_follow_the_changing_ring(tmp_path):
    from polyformation.sim.simulation import load_run, run_scenario
    from polyformation.viz.animate import render_frames

    res = run_scenario(SQUARE_EVENTS)
    res.save(tmp_path)
    again = load_run(tmp_path)
    assert again.summary() == res.summary()
    np.testing.assert_array_equal(again.positions, res.positions)
    sizes = {len(res.frame_ring(k)["order"]) for k in range(res.record_steps.size)}
    assert sizes == {23, 24}
    assert {"estimation", "formation", "re-counting"} <= set(res.phase)
    frames = list(render_frames(again, 4, size_px=160))
    assert len(frames) == 4 and frames[0].shape == (160, 160, 3)


def test_estimate_cli_under_perturbations(capsys):
    import json

    from polyformation.cli import main

    assert main(["estimate", "-n", "8", "--loss", "0.05", "--stale-messages", "alternate",
                 "--alpha", "0.1", "--dt", "1", "--max-steps", "3000", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["declared_estimate"], d["declared_right"], d["perturbations"]["loss"]) == (
        8, True, 0.05)
    assert main(["estimate", "-n", "8", "--delay", "1", "--strategy", "two-instant",
                 "--alpha", "0.05", "--dt", "1", "--max-steps", "3000", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["declared_right"] is not True  # an odd delay fools the estimator


@pytest.mark.slow
def test_robustness_command_quick(tmp_path, capsys):
    import json

    from polyformation.cli import main

    assert main(["robustness", "--quick", "--runs", "10", "--out", str(tmp_path),
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["tolerates"]["formation_delay"] >= 1
    assert d["tolerates"]["estimation_loss"]["latest, alternate"] is not None
    assert {p.name for p in tmp_path.iterdir()} >= {
        "robustness.md", "robustness.html", "robustness.json", "estimation-noise.png",
        "estimation-loss-delay.png", "formation.png", "join-leave.png"}


def test_smoothing_counts_through_noise_that_stops_the_single_measurement():
    ring1 = Ring.single_chain(10)
    q1 = Ring.single_chain_positions(np.random.default_rng(0).uniform(-10, 10, (4, 9, 2)))
    noise = Perturbations(noise_velocity=1e-3, seed=1)
    out = {}
    for smoothing in (1, 300):
        res = run_mission(ring1, [[1.0, 0.0], [-1.0, 0.0]], q1, perturbations=noise,
                          estimation=EstimationConfig(max_steps=6000, smoothing=smoothing),
                          history=False)
        out[smoothing] = [(e["estimate"], e["forced"]) for e in res.estimates
                          if e["chain"] == [0, 10]]
    assert all(forced for _, forced in out[1])  # the paper's rule never settles
    assert out[300] == [(10, False)] * 4


def test_view_plays_a_mission(tmp_path, capsys):
    from polyformation.cli import main

    assert main(["run", "triangle-7", "--noise-position", "1e-4", "--out", str(tmp_path),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["view", str(tmp_path)]) == 0
    assert "window.polyview" in (tmp_path / "view.html").read_text()


def test_robustness_figures_tell_every_series_apart_and_draw_delays_as_integers():
    from polyformation.studies.robustness import robustness_figures

    rows = []
    for strategy in ("latest", "two-instant"):
        for stale in ("reuse", "alternate"):
            for key, values in (("loss", (0.01, 0.1)), ("delay", (0, 1, 2))):
                rows += [{"phase": "estimation", "strategy": strategy, "stale_messages": stale,
                          key: x, "runs": 10, "correct": 7, "wrong": 2, "no_stop": 1}
                         for x in values]
    rows += [{"phase": "formation", "delay": d, "median_error": 1e-4, "p95_error": 1e-3}
             for d in (0, 1, 2, 3)]
    figs = robustness_figures({"rows": rows})
    ax_loss, ax_delay = figs["estimation-loss-delay.png"].axes[:2]
    for ax in (ax_loss, ax_delay):
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        assert len(lines) == 8
        styles = {(ln.get_color(), ln.get_marker(), ln.get_markerfacecolor() == "none")
                  for ln in lines}
        assert len(styles) == 8  # every series its own look
        series = {}
        for ln in lines:
            series.setdefault(ln.get_label().rsplit(":", 1)[0], set()).add(
                (ln.get_color(), ln.get_marker()))
        assert len(series) == 4 and all(len(v) == 1 for v in series.values())
    assert all(ln.get_linestyle() == "None" for ln in ax_delay.get_lines())
    ticks = [t for t in ax_delay.get_xticks() if ax_delay.get_xlim()[0] <= t
             <= ax_delay.get_xlim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks)
    ax_fdelay = figs["formation.png"].axes[2]
    assert all(ln.get_linestyle() == "None" for ln in ax_fdelay.get_lines()[:2])
