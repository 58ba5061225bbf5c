"""The robot program: one robot at a time equals the whole batch at once, in lockstep, over random
rings, perturbations and events; and each part of the program does what it says."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyformation.io.scenario import EstimationConfig, FormationConfig
from polyformation.model.perturb import Perturbations
from polyformation.model.ring import Ring
from polyformation.model.shapes import shape_polygon
from polyformation.model.ring import r_star_from_polygon
from polyformation.robot import program as prog
from polyformation.robot.program import Inbox, Params, Robot, State
from polyformation.sim.mission import run_mission

EST = EstimationConfig(alpha=0.1, dt=1.0, max_steps=400)


@st.composite
def missions(draw):
    """A random small ring, polygon, perturbations and event sequence."""
    m = draw(st.integers(3, 4))
    sizes = draw(st.lists(st.integers(1, 4), min_size=m, max_size=m))
    ring = Ring.from_chain_sizes(sizes, min_vertices=3)
    r_star = r_star_from_polygon(shape_polygon(f"regular:{ring.m}", 3.0))
    strategy = draw(st.sampled_from(["latest", "two-instant"]))
    sigma = draw(st.sampled_from([1, 2]))
    est = EstimationConfig(alpha=0.1 if strategy == "latest" else 0.02, dt=1.0,
                           strategy=strategy, max_steps=draw(st.integers(60, 300)),
                           stale_messages=draw(st.sampled_from(["reuse", "alternate"])),
                           smoothing=draw(st.sampled_from([1, 1, 4])))
    form = FormationConfig(alpha=0.3 if sigma == 1 else 0.05, dt=0.2, sigma=sigma,
                           max_steps=draw(st.integers(50, 250)))
    delay = draw(st.integers(0, 2))
    crashes = []
    if draw(st.booleans()):
        crashes = [{"robot": draw(st.integers(0, ring.n - 1)), "step": draw(st.integers(0, 300))}]
    p = Perturbations(
        noise_position=draw(st.sampled_from([0.0, 1e-3])),
        noise_velocity=draw(st.sampled_from([0.0, 1e-4])),
        max_speed=draw(st.sampled_from([None, 2.0])), delay=delay,
        loss=draw(st.sampled_from([0.0, 0.1, 0.3])), crashes=tuple(crashes),
        seed=draw(st.integers(0, 2**16)), silence_timeout=draw(st.sampled_from([0, delay + 5])))
    events = []
    for _ in range(draw(st.integers(0, 3))):
        step = draw(st.integers(0, 120))
        kind = draw(st.sampled_from(["leave", "join", "r_star"]))
        if kind == "leave":
            events.append({"step": step, "leave": draw(st.integers(0, ring.n - 1))})
        elif kind == "join":
            events.append({"step": step, "join": {"after": draw(st.integers(0, ring.n - 1)),
                                                  "position": [1.0, -1.0]}})
        else:
            events.append({"step": step, "r_star": (r_star * 1.5).tolist()})
    q0 = np.random.default_rng(draw(st.integers(0, 1000))).uniform(-2, 2, (ring.n, 2))
    counts = ring.chain_sizes if draw(st.booleans()) else None
    return dict(ring=ring, r_star=r_star, q0=q0, estimation=est, formation=form,
                perturbations=p, events=events, counts=counts, record_every=1)


def _run(kw, per_robot):
    try:
        return run_mission(**kw, per_robot=per_robot)
    except Exception as e:  # an impossible event sequence is refused alike by both
        return type(e).__name__, str(e)


def _assert_same(a, b):
    if isinstance(a, tuple) or isinstance(b, tuple):
        assert a == b
        return
    assert a.steps == b.steps and a.formation_start == b.formation_start
    assert a.estimates == b.estimates
    assert a.events == b.events
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(a.max_error, b.max_error, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.converged, b.converged)
    assert a.order == b.order and a.vertices == b.vertices


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(missions())
def test_one_robot_at_a_time_equals_the_batch(kw):
    _assert_same(_run(kw, False), _run(kw, True))


@pytest.mark.slow
@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(missions())
def test_one_robot_at_a_time_equals_the_batch_many(kw):
    _assert_same(_run(kw, False), _run(kw, True))


def test_lockstep_with_a_leave_a_join_a_crash_and_loss():
    """One fixed case that exercises every part at once, so that the property above cannot pass
    on easy draws alone."""
    ring = Ring.from_chain_sizes([3, 4, 3, 4], min_vertices=3)
    r_star = r_star_from_polygon(shape_polygon("regular:4", 3.0))
    q0 = np.random.default_rng(5).uniform(-2, 2, (ring.n, 2))
    kw = dict(ring=ring, r_star=r_star, q0=q0,
              estimation=EstimationConfig(alpha=0.1, dt=1.0, max_steps=400,
                                          stale_messages="alternate"),
              formation=FormationConfig(alpha=0.3, dt=0.2, max_steps=900),
              perturbations=Perturbations(loss=0.1, delay=2, noise_velocity=1e-5,
                                          crashes=({"robot": 5, "step": 150},),
                                          silence_timeout=12, seed=3),
              events=[{"step": 40, "leave": 2}, {"step": 80, "join": {"after": 9,
                                                                      "position": [0, 1]}}],
              record_every=1)
    a, b = run_mission(**kw), run_mission(**kw, per_robot=True)
    _assert_same(a, b)
    kinds = [e.get("silent", e.get("leave", "join" if "join" in e else None)) for e in a.events]
    assert sorted(map(str, kinds)) == ["2", "5", "join"]  # robot 5 detected by its silence
    assert len(a.estimates) > ring.m  # chains were counted again


def test_outbox_sends_the_virtual_velocity_only_upstream_while_counting():
    st_ = State.blank((3,))
    st_.is_vertex[:] = [True, True, False]
    st_.vu[:] = [1, 2, 1]
    st_.V[:] = [[1.0, 0], [2.0, 0], [3.0, 0]]
    st_.virt[:] = [[9.0, 0], [8.0, 0], [7.0, 0]]
    box = prog.outbox(st_)
    assert box.v_pred[:, 0].tolist() == [9.0, 2.0, 3.0]
    assert box.v_succ[:, 0].tolist() == [1.0, 2.0, 3.0]


def test_alternate_policy_turns_a_stale_value_by_its_age():
    p = Params.make(delta_e=0.1, dt=1.0, stale_messages="alternate", lossy=True)
    st_ = State.blank((2,))
    st_.vu[:] = [1, 2]  # counting, counted
    inbox = Inbox(np.array([True, True]), np.array([False, False]), np.ones((2, 2)),
                  np.zeros((2, 2)), np.zeros(2, dtype=int), np.zeros(2, dtype=int), 1)
    prog.receive(st_, inbox, p)
    assert st_.rp_v[:, 0].tolist() == [-1.0, 1.0]  # one instant old: turned while counting
    prog.receive(st_, None, p)
    assert st_.rp_v[:, 0].tolist() == [1.0, 1.0]  # two instants old


def test_versions_travel_and_news_restarts_a_count():
    p = Params.make(delta_e=0.1, dt=1.0)
    st_ = State.blank((2,))
    st_.is_vertex[:] = [False, True]
    st_.vu[:] = st_.vd[:] = 2
    st_.rp_ver[:] = 5
    prog.adopt_versions(st_, np.array([True, True]), k=7, p=p)
    assert st_.vu.tolist() == [5, 5] and st_.vd.tolist() == [5, 2]
    assert st_.started[1] == 7 and st_.trigger[1] == "news"
    assert np.allclose(st_.virt[1], p.exc)
    prog.adopt_versions(st_, np.array([False, False]), k=8, p=p)  # deaf robots keep theirs
    assert st_.vu.tolist() == [5, 5]


def test_reconfigure_a_new_vertex_robot_counts_both_chains():
    p = Params.make(delta_e=0.1, dt=1.0)
    st_ = State.blank((3,))
    st_.vu[:] = st_.vd[:] = [2, 4, 2]
    st_.is_vertex[:] = [False, True, True]
    pc = np.array([True, False, False])
    sc = np.array([False, False, True])
    rec = prog.reconfigure(st_, pc, sc, np.array([True, True, True]), k=3, why="leave", p=p)
    assert rec.tolist() == [True, False, False]
    assert st_.vu.tolist() == [3, 4, 2] and st_.vd.tolist() == [3, 4, 3]
    assert st_.is_vertex.tolist() == [True, True, True] and st_.count[0] == 0


def test_a_robot_alone_detects_a_silent_neighbour():
    p = Params.make(delta_e=0.1, dt=1.0, silence=5)
    r = Robot(p, counting=True)
    z = np.zeros(2)
    for k in range(4):
        r.step(k, Inbox.one((z, 1), (z, 1)), q=z, q_pred=z, q_succ=z)
    for k in range(4, 9):
        r.step(k, Inbox.one(None, (z, 1)), q=z, q_pred=z, q_succ=z)
    sp, ss = prog.silent(r.state, p)
    assert bool(sp[0]) and not bool(ss[0])  # missed 5 messages from the predecessor


def test_one_robot_and_the_batch_call_the_same_functions():
    """The per-robot executor and the batch executor are the same code over other shapes: a
    batch of two runs equals each run alone, robot by robot."""
    ring = Ring.from_chain_sizes([2, 3, 2])
    r_star = [[1, -2], [2, 2], [-3, 0]]
    q0 = np.random.default_rng(0).uniform(-2, 2, (2, 7, 2))
    kw = dict(estimation=EST, formation=FormationConfig(alpha=0.3, dt=0.2, max_steps=300),
              perturbations=Perturbations(noise_position=1e-4, seed=1), record_every=1,
              stop_when_formed=False)
    batch = run_mission(ring, r_star, q0, per_robot=True, **kw)
    whole = run_mission(ring, r_star, q0, **kw)
    np.testing.assert_array_equal(batch.positions, whole.positions)
