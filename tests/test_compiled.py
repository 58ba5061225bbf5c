"""The compiled one-robot program (robot.compiled.FastRobot) against the NumPy program
(program.Robot): the same inputs, the same memory after every instant, to the last bit."""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from polyformation.model.estimators import steady_ratio
from polyformation.robot import program as prog
from polyformation.robot.compiled import FastRobot, available, pack, unpack
from polyformation.robot.program import Inbox, Params, Robot, State

pytestmark = pytest.mark.skipif(not available(), reason="numba is not installed")


def assert_same(a: State, b: State):
    for f in dataclasses.fields(State):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "trigger":
            assert x.tolist() == y.tolist()
        else:
            np.testing.assert_array_equal(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                                          err_msg=f.name)


def test_pack_unpack_round_trip():
    st = State.blank((1,))
    st.V[:] = [1.5, -2.0]
    st.nhat[:], st.trigger[:] = 4, "join"
    st.is_vertex[:] = True
    assert_same(unpack(*pack(st), "join"), st)


def test_fast_robot_counts_a_chain_like_the_program():
    p = Params.make(delta_e=0.1, dt=1.0)
    slow, fast = (cls(p, vertex=True, counting=True) for cls in (Robot, FastRobot))
    c = steady_ratio(3, 0.1, "latest")
    for k in range(80):
        boxes = [Inbox.one((c * r.state.virt[0], 1)) for r in (slow, fast)]
        v1 = slow.step(k, boxes[0], q=np.zeros(2), q_pred=np.zeros(2), q_succ=np.zeros(2))
        v2 = fast.step(k, boxes[1], q=np.zeros(2), q_pred=np.zeros(2), q_succ=np.zeros(2))
        np.testing.assert_array_equal(v1, v2)
        assert_same(slow.state, fast.state)
    assert slow.finals == fast.finals and slow.finals[0]["estimate"] == 3


vec = hs.tuples(hs.floats(-3, 3), hs.floats(-3, 3))


@dataclasses.dataclass
class Case:
    params: Params
    role: dict
    steps: list


@hs.composite
def cases(draw):
    strategy = draw(hs.sampled_from(["latest", "two-instant", "two-instant-as-printed",
                                     "token", "echo"]))
    p = Params.make(delta_e=draw(hs.sampled_from([0.05, 0.1, 0.3])),
                    dt=draw(hs.sampled_from([0.2, 1.0])), dt_e=1.0, strategy=strategy,
                    alpha_f=0.3, sigma_f=draw(hs.sampled_from([1, 2])),
                    smoothing=draw(hs.sampled_from([1, 1, 4])),
                    stale_messages=draw(hs.sampled_from(["reuse", "alternate"])),
                    lossy=draw(hs.booleans()), max_speed=draw(hs.sampled_from([None, 0.5])),
                    until_told=draw(hs.booleans()), est_cap=draw(hs.sampled_from([30, 30, 10**6])),
                    law_f=draw(hs.sampled_from(["paper", "paper", "fast", "cascade"])),
                    beta_f=draw(hs.sampled_from([0.0, 0.85])))
    vertex = draw(hs.sampled_from([True, True, False]))
    role = {"vertex": vertex, "anchor": vertex and draw(hs.booleans()),
            "counting": draw(hs.sampled_from([True, True, False])), "count": draw(hs.integers(0, 4)),
            "r_star_upstream": draw(vec)}
    ratio = (draw(hs.sampled_from([0.0, 0.3])) if strategy == "token" else
             draw(hs.sampled_from([0.0, 1.0])) if strategy == "echo" else
             draw(hs.sampled_from([steady_ratio(n, p.delta_e, strategy) for n in (1, 2, 5)])))
    steps = []
    base = 1 if role["counting"] else 2
    versions = hs.sampled_from([base] * 200 + [base + 1, base + 2, 0])
    ages = hs.sampled_from([0] * 8 + [1, 2, 3]) if draw(hs.booleans()) else hs.just(0)
    for _ in range(draw(hs.integers(20, 300))):
        ev = draw(hs.sampled_from([None] * 150 + ["pred", "succ", "role"]))
        steps.append({
            "ok_p": draw(hs.sampled_from([True] * 9 + [False])), "ok_s": draw(hs.booleans()),
            "vs": draw(vec), "ver": draw(versions), "ver_s": draw(versions),
            "age": draw(ages), "age_s": draw(ages),
            "q": draw(vec), "qp": draw(vec), "qs": draw(vec), "hold": draw(hs.booleans()),
            "listening": draw(hs.sampled_from([True] * 19 + [False])), "event": ev,
            "ratio": ratio, "tok": draw(hs.sampled_from([0, 0, 1, 2, 5])),
            "noise": draw(hs.sampled_from([0.0, 0.0, 1e-4, -1e-4, 3e-2]))})
    return Case(p, role, steps)


def _inbox(r, s):
    virt = r.state.virt[0]
    v_p = (s["ratio"] + s["noise"]) * virt  # a chain that answers the virtual velocity
    return Inbox(np.array([s["ok_p"]]), np.array([s["ok_s"]]), v_p.reshape(1, 2),
                 np.array([s["vs"]]), np.array([s["ver"]]), np.array([s["ver_s"]]),
                 age=s["age"], age_s=s["age_s"], tok_p=np.array([s["tok"]]))


def _event(r, s, k):
    """The same change between instants, made through the NumPy program on both."""
    with r.edit() as st:
        if s["event"] in ("pred", "succ"):
            m = np.array([True])
            prog.forget(st, m, s["event"])
            prog.reconfigure(st, m if s["event"] == "pred" else ~m,
                             m if s["event"] == "succ" else ~m, st.is_vertex.copy(), k,
                             "leave", r.p)
        else:
            prog.reconfigure(st, np.array([False]), np.array([False]), ~st.is_vertex, k,
                             "vertices", r.p)


def _lockstep(case):
    slow = Robot(case.params, **case.role)
    fast = FastRobot(case.params, **case.role)
    for k, s in enumerate(case.steps):
        if s["event"] is not None:
            _event(slow, s, k)
            _event(fast, s, k)
        outs = []
        for r in (slow, fast):
            outs.append(r.step(k, _inbox(r, s), q=np.array(s["q"]), q_pred=np.array(s["qp"]),
                               q_succ=np.array(s["qs"]), listening=s["listening"],
                               hold=s["hold"]))
        np.testing.assert_array_equal(outs[0], outs[1])
        assert_same(slow.state, fast.state)
        a, b = prog.outbox(slow.state, slow.p), fast.outbox()  # what each sends
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), f.name)
        assert slow.finals == fast.finals


@settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
@given(cases())
def test_fast_robot_equals_the_program_in_lockstep(case):
    _lockstep(case)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(cases())
def test_fast_robot_equals_the_program_in_lockstep_many(case):
    _lockstep(case)


def test_fast_robot_counts_by_tokens_like_the_program():
    """The token strategy compiled: a chain of 4 passes 1, 2, 3 to the vertex robot at its
    end, which counts 4 at once; every instant's memory as the NumPy program's."""
    p = Params.make(delta_e=0.1, dt=1.0, strategy="token")
    slow, fast = (cls(p, vertex=True, counting=True) for cls in (Robot, FastRobot))
    for k in range(6):
        tok = 4 if k >= 3 else 0  # the predecessor's token once the chain has passed it on
        boxes = [Inbox.one((np.zeros(2), 1, tok)) for _ in (slow, fast)]
        v1 = slow.step(k, boxes[0], q=np.zeros(2), q_pred=np.zeros(2), q_succ=np.zeros(2))
        v2 = fast.step(k, boxes[1], q=np.zeros(2), q_pred=np.zeros(2), q_succ=np.zeros(2))
        np.testing.assert_array_equal(v1, v2)
        assert_same(slow.state, fast.state)
    assert slow.finals == fast.finals and slow.finals[0]["estimate"] == 4
    assert fast.finals[0]["instant"] == 3 and fast.num("tok") == 1
