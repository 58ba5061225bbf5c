"""The velocity ratio's steps for one robot on numbers (``robot.steps``, which the compiled
robot, the mission kernel and the phase engine's rule run) against the vectorized robot
program (``robot.program``) and the laws, in lockstep on random memories, field by field."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from polyformation.model import laws
from polyformation.model.estimators import estimate_count, stop_update
from polyformation.robot import program as prog
from polyformation.robot import steps
from polyformation.robot.program import Inbox, Params, State

N = 40
SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))


def _random_state(rng):
    st = State.blank((N,))
    st.is_vertex = rng.random(N) < 0.5
    st.is_anchor = st.is_vertex & (rng.random(N) < 0.3)
    st.vu = rng.integers(0, 6, N)
    st.vd = np.where(st.is_vertex, rng.integers(0, 6, N), st.vu)
    st.rp_ver = rng.integers(0, 6, N)
    st.rs_ver = rng.integers(0, 6, N)
    st.age_p, st.age_s = rng.integers(0, 5, N), rng.integers(0, 5, N)
    st.raw_p, st.raw_s = rng.normal(0, 1, (N, 2)), rng.normal(0, 1, (N, 2))
    st.rp_v, st.rs_v = rng.normal(0, 1, (N, 2)), rng.normal(0, 1, (N, 2))
    st.rp_old, st.rs_old = rng.normal(0, 1, (N, 2)), rng.normal(0, 1, (N, 2))
    st.V, st.virt = rng.normal(0, 1, (N, 2)), rng.normal(0, 1, (N, 2))
    st.started = rng.integers(0, 30, N)
    st.samples = rng.integers(0, 9, N)
    st.lockin = rng.normal(0, 0.3, (N, 2))
    st.nhat = rng.choice([-1, 1, 2, 3, 5], N)
    st.run = rng.integers(0, 60, N)
    st.count = rng.integers(0, 6, N)
    st.up_r_star = rng.normal(0, 2, (N, 2))
    st.last_x = rng.choice([np.nan, 0.2, 0.7, 2.96, 4.51, 5.0], N)
    return st


def _inbox(rng):
    return Inbox(ok_p=rng.random(N) < 0.7, ok_s=rng.random(N) < 0.7,
                 v_p=rng.normal(0, 1, (N, 2)), v_s=rng.normal(0, 1, (N, 2)),
                 ver_p=rng.integers(0, 6, N), ver_s=rng.integers(0, 6, N),
                 age=rng.integers(0, 4, N), age_s=rng.integers(0, 4, N),
                 tok_p=np.zeros(N, dtype=np.int64))


@SETTINGS
@given(hs.integers(0, 10**6), hs.booleans())
def test_receiving_and_adopting_versions_on_numbers_is_the_programs(seed, alternate):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=1.0, stale_messages="alternate" if alternate else "reuse",
                    lossy=True)
    st = _random_state(rng)
    listening = rng.random(N) < 0.8
    cnt = prog.counting(st)
    vu, vd = st.vu.copy(), st.vd.copy()
    prog.receive(st, _inbox(rng), p)
    for i in range(N):
        for raw, age, heard in ((st.raw_p, st.age_p, st.rp_v), (st.raw_s, st.age_s, st.rs_v)):
            want = steps.as_heard(alternate, bool(cnt[i]), int(age[i]), *map(float, raw[i]))
            assert np.array_equal(heard[i], want), i
    prog.adopt_versions(st, listening, 7, p)
    for i in range(N):
        up, down, news = steps.adopted(bool(st.is_vertex[i]), bool(listening[i]), int(vu[i]),
                                       int(vd[i]), int(st.rp_ver[i]), int(st.rs_ver[i]))
        assert (up, down) == (st.vu[i], st.vd[i]), i
        assert news == (st.trigger[i] == "news"), i


@SETTINGS
@given(hs.integers(0, 10**6), hs.sampled_from([1, 3]), hs.sampled_from(["latest", "two-instant"]))
def test_a_measurement_and_the_stopping_rule_on_numbers_are_the_programs(seed, smoothing,
                                                                         strategy):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=1.0, smoothing=smoothing, strategy=strategy)
    st = _random_state(rng)
    st.is_vertex[:], st.vu = True, 2 * rng.integers(0, 3, N) + 1  # every robot counts
    st.fresh_p = rng.random(N) < 0.8
    # what the predecessor sent: near a ratio of 1/(N+1), so that counts come in band
    want_ratio = 1.0 / (rng.integers(1, 6, N) + 1) + rng.choice([0.0, 1e-4, 0.02], N)
    st.raw_p = (want_ratio * p.exc_norm)[:, None] * np.array([[0.6, 0.8]])
    st.lockin = np.where(rng.random(N)[:, None] < 0.5, st.raw_p, st.lockin)
    k = 40
    for i in range(N):  # most robots in band of the count they held: some stop now
        *_, ratio = steps.demodulated(k, int(st.age_p[i]), int(st.started[i]), *st.raw_p[i],
                                      int(st.samples[i]), p.smoothing, *st.lockin[i],
                                      p.exc_norm)
        x = float(estimate_count(np.array([ratio]), p.delta_e, p.strategy)[0])
        if rng.random() < 0.7:
            st.nhat[i] = steps.in_band(x, p.rule.band)
    st.run = rng.integers(0, 400, N)
    before = {name: getattr(st, name).copy() for name in
              ("age_p", "started", "raw_p", "samples", "lockin", "nhat", "run")}
    with np.errstate(divide="ignore"):  # (the program weighs robots with no sample too)
        done, capped = prog.estimate(st, k, np.ones(N, dtype=bool), p)
    assert done.any() and st.fresh_p.any()
    for i in range(N):
        if not st.fresh_p[i]:
            assert st.samples[i] == before["samples"][i]
            continue
        hx, hy, samples, lx, ly, ratio = steps.demodulated(
            k, int(before["age_p"][i]), int(before["started"][i]), *before["raw_p"][i],
            int(before["samples"][i]), p.smoothing, *before["lockin"][i], p.exc_norm)
        assert np.array_equal(st.heard[i], [hx, hy]) and st.samples[i] == samples, i
        assert np.array_equal(st.lockin[i], [lx, ly]), i
        x = float(estimate_count(np.array([ratio]), p.delta_e, p.strategy)[0])
        assert np.array_equal(st.last_x[i], x, equal_nan=True), i
        near = steps.in_band(x, p.rule.band)
        win = p.rule.window(int(near), p.delta_e, p.sigma_e) if near >= 1 else 2**62
        if smoothing > 1 and near >= 1:
            win += 3 * smoothing
        nh, rn, _, _, stop, need = steps.rule_next(
            k, near, False, int(before["nhat"][i]), int(before["run"][i]), False, -1, win,
            2**62, p.rule.min_window, False, 0, 0)
        assert (nh, rn, stop, need) == (st.nhat[i], st.run[i], done[i], -1), i
        assert capped[i] == steps.capped_at(k, int(st.started[i]), p.est_cap, bool(stop)), i


@SETTINGS
@given(hs.integers(0, 10**6))
def test_the_stopping_rule_on_numbers_is_stop_update(seed):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=1.0)
    x = rng.choice([np.nan, 0.3, 1.02, 2.0, 2.04, 2.2, 3.0, 4.97, 6.5], N)
    nhat, run = rng.choice([-1, 1, 2, 3, 5], N), rng.integers(0, 80, N)
    nh, rn, fin = stop_update(p.rule, x, nhat, run, p.delta_e, p.sigma_e)
    for i in range(N):
        near = steps.in_band(float(x[i]), p.rule.band)
        win = p.rule.window(int(near), p.delta_e, p.sigma_e) if near >= 1 else 2**62
        got = steps.rule_next(3, near, False, int(nhat[i]), int(run[i]), False, -1, win,
                              2**62, p.rule.min_window, False, 0, 0)
        assert (got[0], got[1], got[4]) == (nh[i], rn[i], fin[i]), i


@SETTINGS
@given(hs.integers(0, 10**6))
def test_the_rounds_end_on_numbers_is_finish(seed):
    rng = np.random.default_rng(seed)
    st = _random_state(rng)
    done = rng.random(N) < 0.4
    capped = ~done & (rng.random(N) < 0.5)
    before = st.count.copy()
    prog.finish(st, done, capped, Params.make(delta_e=0.1, dt=1.0))
    for i in range(N):
        want = (steps.round_count(bool(done[i]), int(st.nhat[i]), float(st.last_x[i]),
                                  int(before[i])) if done[i] or capped[i] else before[i])
        assert st.count[i] == want, i


@SETTINGS
@given(hs.integers(0, 10**6), hs.sampled_from(["latest", "echo", "token"]))
def test_what_a_robot_sends_on_numbers_is_the_outbox(seed, strategy):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=1.0, dt_e=1.0, strategy=strategy, excitation=(0.3, -0.7))
    st = _random_state(rng)
    box = prog.outbox(st, p)
    for i in range(N):
        got = steps.sent(p.echo, bool(st.is_vertex[i]), int(st.vu[i]), int(st.vd[i]),
                         *st.V[i], *st.virt[i], *p.exc)
        assert np.array_equal(got, [*box.v_succ[i], *box.v_pred[i]]), i


@SETTINGS
@given(hs.integers(0, 10**6))
def test_who_follows_and_the_speed_limit_on_numbers_are_the_commands(seed):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=1.0, alpha_f=0.4, max_speed=0.7)
    st = _random_state(rng)
    st.is_vertex[:] = True  # a vertex robot follows its predecessor, or holds still
    q, qp, qs = (rng.normal(0, 1, (N, 2)) for _ in range(3))
    v = prog.command(st, q, qp, qs, p)
    for i in range(N):
        f = steps.follows(True, bool(st.is_anchor[i]), int(st.vu[i]), int(st.vd[i]),
                          int(st.count[i]))
        assert f == bool(np.any(v[i] != 0.0)), i
    w = rng.normal(0, 1, (N, 2)) * rng.choice([0.01, 1.0, 10.0], (N, 1))
    for limit in (0.7, None):
        want = laws.saturate(w, limit)
        for i in range(N):
            got = steps.limited(*w[i], -1.0 if limit is None else limit)
            assert np.array_equal(want[i], got), i


@SETTINGS
@given(hs.integers(0, 10**6))
def test_a_late_call_on_numbers_is_the_commands(seed):
    rng = np.random.default_rng(seed)
    p = Params.make(delta_e=0.1, dt=1.0, dt_e=1.0, strategy="echo", alpha_f=0.4)
    st = _random_state(rng)
    st.is_vertex[:] = False
    st.vu = st.vd = 2 * rng.integers(0, 3, N)  # chains counted: the formation law runs
    q, qp, qs = (rng.normal(0, 1, (N, 2)) for _ in range(3))
    heard = prog.command(st, q, qp, qs, p)
    st.rp_v, st.rp_old = np.zeros((N, 2)), np.zeros((N, 2))
    none = prog.command(st, q, qp, qs, p)
    for i in range(N):
        late = steps.late_call(True, False, int(st.rp_ver[i]))
        assert np.array_equal(heard[i], none[i]) == late, i
