"""The cascade formation law (beyond the paper: places passed down the ring from the anchor):
the law against a direct computation, its exact analysis against the assembled map, and the
executors that run it agreeing with each other."""

import copy

import numpy as np
import pytest

from polyformation.io.scenario import load_scenario
from polyformation.model import laws
from polyformation.model.formation_laws import chain_checks_of, formation_law
from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.model.stability import formation_modes
from polyformation.robot.agent import RobotRing
from polyformation.robot.cascade import (cascade_command, cascade_one, cascade_sent,
                                         cascade_sent_one)
from polyformation.robot.memory import Params, State
from polyformation.sim import fused
from polyformation.sim.formation_phase import run_formation
from polyformation.sim.simulation import run_scenario
from polyformation.studies.compare import final_places

LAW = formation_law("cascade")


def _direct(ring, r_star, counts, q0, gain, dt, steps):
    """The law by hand, robot by robot: every robot's place passed on from the anchor."""
    n = ring.n
    q, v = np.array(q0, dtype=float), np.zeros((n, 2))
    f, h, s = np.zeros((n, 2)), np.zeros(n, dtype=int), np.zeros((n, 2))
    own = {}
    for j, vtx in enumerate(ring.vertices):  # the chain ending at vtx is chain j - 1
        own[int(vtx)] = -np.asarray(r_star[j - 1], dtype=float) / counts[j - 1]
    out = [q.copy()]
    for _ in range(steps):
        nf, nh, ns, nv = np.zeros_like(f), np.zeros_like(h), np.zeros_like(s), np.zeros_like(v)
        for i in range(n):
            p_, s_ = (i - 1) % n, (i + 1) % n
            step = own.get(i, s[s_])
            ns[i] = step
            if i == ring.anchor:
                nh[i] = 1
                continue
            if h[p_] > 0 and np.any(step != 0):
                rel = (q[p_] - q[i]) + f[p_] + step - dt * v[i]
                nv[i], nf[i], nh[i] = gain * rel, rel, h[p_] + 1
        q = q + dt * v
        v, f, h, s = nv, nf, nh, ns
        out.append(q.copy())
    return np.array(out)


def _case(seed=3):
    ring = Ring(11, (0, 3, 7))
    r_star = r_star_from_polygon([[0, 0], [3, 0], [1, 2]])
    q0 = np.random.default_rng(seed).uniform(-2, 2, (ring.n, 2))
    return ring, r_star, ring.chain_sizes, q0


def test_the_law_is_the_place_passed_on_plus_the_step():
    rng = np.random.default_rng(0)
    q, qp, v, f, step = rng.normal(size=(5, 4, 2))
    hop = np.array([0, 1, 3, 2])
    step[3] = 0.0  # no step heard yet
    cmd, f_out, h = laws.cascade_law(q, qp, v, f, hop, step, 0.1, 7.0)
    for i in range(4):
        if hop[i] > 0 and i != 3:
            rel = qp[i] - q[i] + f[i] + step[i] - 0.1 * v[i]
            np.testing.assert_allclose(f_out[i], rel, rtol=0, atol=1e-15)
            np.testing.assert_allclose(cmd[i], 7.0 * rel, rtol=0, atol=1e-14)
            assert h[i] == hop[i] + 1
        else:
            assert not cmd[i].any() and not f_out[i].any() and h[i] == 0


def test_the_phase_engine_runs_the_law_as_written():
    ring, r_star, counts, q0 = _case()
    dt, gain = 0.2, 3.0
    form = run_formation(ring, r_star, counts, q0, law="cascade", alpha=gain, dt=dt,
                         max_steps=80, record_every=1)
    np.testing.assert_allclose(form.positions, _direct(ring, r_star, counts, q0, gain, dt, 80),
                               rtol=0, atol=1e-12)
    assert form.engine == "numpy" and form.max_error[-1] < 1e-9


def test_the_compiled_phase_engine_equals_the_numpy_one_to_the_bit():
    from polyformation.sim import fused

    if not fused.available():
        pytest.skip("numba is not installed")
    ring, r_star, counts, q0 = _case(9)
    q0 = np.stack([q0, q0[::-1]])  # a batch of two rings
    a, b = (run_formation(ring, r_star, counts, q0, law="cascade", alpha=7.0, dt=0.1,
                          max_steps=90, record_every=1, engine=e) for e in ("numpy", "fused"))
    assert (a.engine, b.engine) == ("numpy", "fused")
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.q, b.q)
    assert np.array_equal(a.vertex_errors, b.vertex_errors)
    assert np.array_equal(a.max_speed, b.max_speed) and (a.converged == b.converged).all()
    assert b.max_error[-1].max() < 1e-9


def test_at_unit_gain_every_robot_is_in_place_two_instants_after_its_place_reaches_it():
    """A robot knows its place once its predecessor's place has been passed to it and its
    chain's step has come back from the vertex robot at the chain's end, one hop an instant;
    it decides its command then, flies it from the next instant, and is there one later."""
    ring, r_star, counts, q0 = _case(5)
    dt, n, a = 0.1, ring.n, ring.anchor
    form = run_formation(ring, r_star, counts, q0, law="cascade", alpha=1.0 / dt, dt=dt,
                         max_steps=n + 4, record_every=1)
    sc = load_scenario({"robots": 11, "vertices": [0, 3, 7],
                        "polygon": [[0, 0], [3, 0], [1, 2]]})
    places = final_places(sc.replace(initial={"positions": q0.tolist()}))
    vertex = set(int(x) for x in ring.vertices)
    known = {a: 0}
    for h in range(1, n):
        i = (a + h) % n
        back = next(d for d in range(n) if (i + d) % n in vertex)  # hops to its chain's end
        known[i] = max(known[(i - 1) % n] + 1, back)
    for i in range(n):
        at = 0 if i == a else known[i] + 2
        np.testing.assert_allclose(form.positions[at:, i], np.broadcast_to(places[i], (
            n + 5 - at, 2)), rtol=0, atol=1e-12)
        if i != a:
            assert np.linalg.norm(form.positions[at - 1, i] - places[i]) > 1e-6


@pytest.mark.parametrize("delta", [0.3, 1.0, 1.6, 1.95, 2.05])
def test_the_radius_is_that_of_the_assembled_map(delta):
    """Once every place is passed on, one instant is an affine map of every robot's
    ``(q, v, f)`` but the anchor's (it stays). Its linear part, assembled column by column
    from the engine's own step, is block lower triangular in the order of the hops from the
    anchor (exact zeros above), so its eigenvalues are its 3 x 3 blocks': the radius the law
    states, and the limit 2 separates decay from growth in the engine itself."""
    from polyformation.model.ring import vertex_offsets
    from polyformation.sim.formation_phase import _NumpyCascade

    ring, r_star, counts, q0 = _case(7)
    dt, n, a = 0.1, ring.n, ring.anchor
    ls = vertex_offsets(ring, r_star, counts)
    order = [(a + h) % n for h in range(1, n)]  # hop order, the anchor left out

    def one(x):
        st = _NumpyCascade(ring, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)), ls,
                           r_star, delta / dt, dt, 1, LAW, counts=counts)
        st.step(2 * n)  # every hop count and step known
        for j, i in enumerate(order):
            st.Q[1 + i], st.V[1 + i], st.F[i] = x[6 * j:6 * j + 2], x[6 * j + 2:6 * j + 4], \
                x[6 * j + 4:6 * j + 6]
        st.Q[1 + a], st.V[1 + a] = 0.0, 0.0
        st.Q[0], st.Q[-1], st.V[0], st.V[-1] = st.Q[-2], st.Q[1], st.V[-2], st.V[1]
        st.step(1)
        return np.concatenate([np.concatenate([st.Q[1 + i], st.V[1 + i], st.F[i]])
                               for i in order])

    size = 6 * (n - 1)
    b = one(np.zeros(size))
    A = np.column_stack([one(e) - b for e in np.eye(size)])
    for j in range(n - 1):  # nothing of a robot farther from the anchor reaches it
        assert not A[6 * j:6 * j + 6, 6 * (j + 1):].any()
    radius = max(np.abs(np.linalg.eigvals(A[6 * j:6 * j + 6, 6 * j:6 * j + 6])).max()
                 for j in range(n - 1))
    r, lim = chain_checks_of(LAW, formation_modes(int(counts.max())), delta, 1, 0.0)
    # (at delta = 1 a block is nilpotent, a Jordan block: its eigenvalues are found to 1e-8)
    assert radius == pytest.approx(abs(1 - delta), abs=1e-7) and r == pytest.approx(abs(1 - delta))
    assert lim == 2.0
    form = run_formation(ring, r_star, counts, q0, law="cascade", alpha=delta / dt, dt=dt,
                         max_steps=400)
    assert (form.max_error[-1] < 1e-6) == (delta < lim)


def test_the_per_robot_program_runs_the_law_as_the_engine_does():
    ring, r_star, counts, q0 = _case(4)
    dt, gain = 0.1, 6.0
    form = run_formation(ring, r_star, counts, q0, law="cascade", alpha=gain, dt=dt,
                         max_steps=60, record_every=1)
    swarm = RobotRing(ring, q0, strategy="latest", alpha=0.5, dt=0.01)
    swarm.start_formation(r_star, counts)
    for k in range(61):
        np.testing.assert_allclose(swarm.positions(), form.positions[k], rtol=0, atol=1e-12)
        if k < 60:
            swarm.step_formation(1, gain, dt, law="cascade")


def _scenario(**perturbations):
    # its gains unset: alpha*dt = 1 (``best_gains``)
    sc = load_scenario("triangle-7").replace(formation={"law": "cascade", "max_steps": 400})
    return sc.replace(perturbations=perturbations) if perturbations else sc


@pytest.mark.parametrize("strategy,more", [
    ("latest", {}), ("token", {"delay": 2}),
    ("latest", {"crashes": [{"robot": 3, "step": 40}], "silence_timeout": 4})])
def test_every_mission_backend_runs_it_and_they_agree(strategy, more):
    sc = _scenario(max_speed=0.5, **more).replace(estimation={"strategy": strategy})
    backends = ("numpy", "per_robot") + (("fused",) if fused.available() else ())
    runs = {b: run_scenario(sc, backend=b, record_every=1) for b in backends}
    ref = runs["numpy"]
    s = ref.summary()
    assert s["formation_law"] == "cascade" and ref.converged[0] > 0
    assert ref.max_error[-1, 0] < 1e-3
    for name, res in runs.items():
        assert res.summary()["backend"] == {"estimation": name, "formation": name}
        assert res.converged[0] == ref.converged[0]
        np.testing.assert_allclose(res.positions, ref.positions, rtol=0, atol=1e-12)


def test_the_compiled_steps_equal_the_vectorized_ones_on_random_memories():
    """``cascade_one`` and ``cascade_sent_one`` (what the compiled executors run) against
    ``cascade_command`` and ``cascade_sent`` (the NumPy program), robot by robot."""
    rng = np.random.default_rng(5)
    n = 400
    p = Params.make(delta_e=0.1, dt=0.2, alpha_f=4.0, law_f="cascade")
    st = State.blank((n,))
    st.is_vertex[:] = rng.random(n) < 0.4
    st.is_anchor[:] = st.is_vertex & (rng.random(n) < 0.3)
    for name in ("vu", "vd", "rp_ver", "rs_ver"):
        getattr(st, name)[:] = rng.integers(1, 5, n)
    st.count[:] = rng.integers(0, 4, n)
    st.tok_p[:] = rng.integers(0, 4, n)
    for name in ("up_r_star", "rp_v", "rs_v", "V", "f_out", "s_out"):
        getattr(st, name)[:] = rng.normal(size=(n, 2)) * (rng.random((n, 1)) < 0.8)
    st.hop[:] = rng.integers(0, 5, n)
    q, qp = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    cnt = st.vu % 2 == 1
    follow = (st.is_vertex & ~st.is_anchor & (st.vu % 2 == 0) & (st.vd % 2 == 0)
              & (st.count > 0))
    sent = [x.copy() for x in cascade_sent(st, st.V * 3, st.V * 5, st.hop + 7)]
    assert st.f_out.any() and st.hop.any()
    b = copy.deepcopy(st)
    cmd = cascade_command(st, q, qp, cnt, follow, p)
    for i in range(n):
        one = cascade_one(bool(b.is_vertex[i]), bool(b.is_anchor[i]), int(b.vu[i]),
                          int(b.vd[i]), int(b.count[i]), bool(cnt[i]), *b.up_r_star[i],
                          int(b.rs_ver[i]), *b.rs_v[i], int(b.rp_ver[i]), *b.rp_v[i],
                          int(b.tok_p[i]), *q[i], *qp[i], *b.V[i], p.dt, p.alpha_f,
                          laws.cascade_place)
        if (not cnt[i] and not b.is_vertex[i]) or follow[i]:  # (other vertex robots hold)
            assert one[:2] == tuple(cmd[i])
        assert one[2:4] == tuple(st.f_out[i]) and one[4] == st.hop[i]
        assert one[5:7] == tuple(st.s_out[i]) and one[7] == follow[i]
        out = cascade_sent_one(int(b.vu[i]), int(b.vd[i]), *b.f_out[i], int(b.hop[i]),
                               *b.s_out[i], *(3 * b.V[i]), *(5 * b.V[i]), int(b.hop[i]) + 7)
        assert out == (*sent[0][i], *sent[1][i], sent[2][i])


def test_a_run_counts_then_forms_with_the_cascade():
    res = run_scenario(_scenario())
    s = res.summary()
    assert s["formation_law"] == "cascade" and s["formation_converged_step"] is not None
    assert s["final_vertex_error"] < 1e-9


def test_a_kinematic_flight_flies_it():
    from polyformation.runtime.flight import fly

    sc = load_scenario("crazyflie-7").replace(formation={"law": "cascade", "max_steps": 3000})
    res = fly(sc, "kinematic")
    s = res.summary()
    assert s["formation_law"] == "cascade" and s["formation_converged_step"] is not None
    assert s["final_vertex_error"] < sc.formation.tolerance


@pytest.mark.slow
def test_robot_processes_run_it_and_equal_the_simulation():
    pytest.importorskip("zenoh")
    from polyformation.runtime.launcher import run_swarm

    sc = _scenario()
    res = run_swarm(sc, timeout=240)
    ref = run_scenario(sc)
    a, b = res.summary(), ref.summary()
    assert a["formation_law"] == "cascade" == b["formation_law"]
    assert a["formation_converged_step"] == b["formation_converged_step"]
    np.testing.assert_allclose(res.result.formation.positions, ref.formation.positions,
                               rtol=0, atol=1e-12)


def test_a_gain_past_the_limit_is_refused_with_the_limit_named():
    from polyformation.errors import UnstableError

    sc = load_scenario("triangle-7").replace(formation={"law": "cascade", "alpha": 11.0})
    with pytest.raises(UnstableError, match=r"cascade law.*alpha\*dt=2\.2.*stable only for "
                                            r"alpha\*dt < 2 "):
        run_scenario(sc)
