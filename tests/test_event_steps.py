"""The event strategies' steps for one robot on numbers (``robot.event_steps``, which the
compiled executors run) against the vectorized robot program (``robot.program``), in lockstep
on random memories, field by field."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from polyformation.model import laws
from polyformation.model.estimators import echo_count
from polyformation.robot import event_steps as es
from polyformation.robot import program as prog
from polyformation.robot.program import Params, State

N = 40


def _random_state(rng, p):
    st = State.blank((N,))
    st.is_vertex = rng.random(N) < 0.4
    st.vu = rng.integers(0, 5, N)
    st.vd = np.where(st.is_vertex, rng.integers(0, 5, N), st.vu)
    st.rp_ver = np.where(rng.random(N) < 0.7, st.vu, rng.integers(0, 5, N))
    st.rs_ver = np.where(rng.random(N) < 0.7, st.vu, rng.integers(0, 5, N))
    st.tok_p = rng.choice([0, 0, 1, 3, 7], N)
    st.wave_ver = np.where(rng.random(N) < 0.6, st.vu, rng.integers(0, 5, N))
    st.base_p, st.base_s = rng.normal(0, 1, (N, 2)), rng.normal(0, 1, (N, 2))
    st.n_base = rng.integers(0, 9, N)
    st.disp = rng.choice([0.0, 0.5, 1.0, -1.0], N)
    st.stage = rng.integers(0, 5, N)
    st.clock = rng.integers(0, 12, N)
    st.t_first = rng.choice([-1, -1, 0, 3, 7], N)
    st.echo = rng.choice([0, 0, 0, -1, 2], N)
    for name in ("hit_p", "hit_s", "out_p", "out_s"):
        setattr(st, name, rng.random(N) < 0.5)
    u = p.pulse * p.exc / np.linalg.norm(p.exc)
    st.rp_v = rng.choice([-1.0, 0.0, 1.0], (N, 1)) * p.exc + rng.normal(0, 1e-3, (N, 2))
    st.rs_v = rng.choice([-1.0, 0.0, 1.0], (N, 1)) * p.exc + rng.normal(0, 1e-3, (N, 2))
    # sensed positions near the baselines, or a pulse or so away along the excitation
    q = rng.normal(0, 1, (N, 2))
    qp = q + st.base_p + rng.choice([0.0, 0.3, 0.6, 1.0], (N, 1)) * u
    qs = q + st.base_s + rng.choice([0.0, 0.3, 0.6, 1.0], (N, 1)) * u
    return st, q, qp, qs


def _memory(st, i) -> es.Echo:
    return es.Echo(int(st.wave_ver[i]), *map(float, st.base_p[i]), *map(float, st.base_s[i]),
                   int(st.n_base[i]), float(st.disp[i]), int(st.stage[i]), int(st.clock[i]),
                   int(st.t_first[i]), int(st.echo[i]), bool(st.hit_p[i]), bool(st.hit_s[i]),
                   bool(st.out_p[i]), bool(st.out_s[i]))


def _params(excitation):
    return Params.make(delta_e=0.1, dt=0.2, dt_e=1.0, strategy="echo", excitation=excitation)


def _constants(p):
    e = p.exc
    return float(e[0]), float(e[1]), float(e @ e), p.pulse * float(np.hypot(*e))


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(hs.integers(0, 10**6), hs.sampled_from([(1.0, 0.0), (0.3, -0.7), (-2.0, 0.5)]))
def test_an_echo_instant_on_numbers_is_the_programs(seed, excitation):
    rng = np.random.default_rng(seed)
    p = _params(excitation)
    st, q, qp, qs = _random_state(rng, p)
    before = [_memory(st, i) for i in range(N)]
    cnt = prog.counting(st)
    ex, ey, ee, scale = _constants(p)
    called = [bool(st.rs_ver[i] == st.vu[i]) and float(st.rs_v[i] @ p.exc) / ee <= -0.5
              for i in range(N)]
    virt_before = st.virt.copy()
    v = prog._echo(st, q, qp, qs, cnt, p)
    for i in range(N):
        m, pulse, calls = es.echo_round(before[i], bool(cnt[i]), bool(st.is_vertex[i]),
                                        int(st.vu[i]), *(qp[i] - q[i]), *(qs[i] - q[i]),
                                        called[i], ex, ey, scale)
        assert m == _memory(st, i), i
        assert np.array_equal(v[i], pulse * p.exc)
        want = -p.exc if calls else virt_before[i]
        assert np.array_equal(st.virt[i], want)


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(hs.integers(0, 10**6), hs.sampled_from(["echo", "token"]))
def test_an_event_count_on_numbers_is_the_programs(seed, strategy):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=0.2, dt_e=1.0, strategy=strategy)
    st, *_ = _random_state(rng, p)
    est_now = prog.estimating(st) & (rng.random(N) < 0.9)
    before = [_memory(st, i) for i in range(N)]
    vu, rp_ver, tok_p, rp_v = st.vu.copy(), st.rp_ver.copy(), st.tok_p.copy(), st.rp_v.copy()
    got = prog._event_count(st, 5, est_now, p)
    ex, ey, ee, _ = _constants(p)
    for i in range(N):
        if strategy == "token":
            assert got[i] == es.token_count(bool(est_now[i]), rp_ver[i], vu[i], tok_p[i])
            continue
        m, broken, g = es.echo_heard(before[i], bool(est_now[i]), int(rp_ver[i]), int(vu[i]),
                                     *map(float, rp_v[i]), ex, ey, ee)
        if broken:
            m = es.echo_restarted(m)
        assert st.vu[i] == vu[i] + (2 if broken else 0)
        assert m == _memory(st, i) and g == got[i], i


@settings(max_examples=30, deadline=None)
@given(hs.integers(0, 10**6))
def test_token_passing_on_numbers_is_the_programs(seed):
    rng = np.random.default_rng(seed)
    st, *_ = _random_state(rng, _params((1.0, 0.0)))
    cnt = prog.counting(st)
    heard = np.where(cnt & (st.rp_ver == st.vu), st.tok_p, 0)
    passing = np.where(st.is_vertex, st.vd % 2 == 1, cnt)
    want = np.where(passing, laws.token_law(st.is_vertex, heard), 0)
    got = [es.token_sent(bool(st.is_vertex[i]), bool(cnt[i]), st.vd[i], st.rp_ver[i],
                         st.vu[i], st.tok_p[i]) for i in range(N)]
    assert got == want.tolist()


def test_relay_and_echo_count_on_numbers_are_the_laws():
    b = (False, True)
    for stage in range(5):
        for clock in range(9):
            for po in b:
                for so in b:
                    for called in b:
                        want = laws.relay_law(np.array([stage]), np.array([clock]),
                                              np.array([po]), np.array([so]),
                                              np.array([called]))
                        assert es.relay_step(stage, clock, po, so, called) == \
                            tuple(int(x[0]) for x in want)
    t = np.arange(-3, 140)
    assert [es.echo_count_one(int(x)) for x in t] == echo_count(t).tolist()
