"""The robot program: everything one robot does, written once, as a state machine.

At every instant a robot (1) says what it sends (``outbox``), (2) takes what arrived
(``receive``), (3) adopts the chain versions it heard (``adopt_versions``), (4) if it counts its
chain, measures and decides (``estimate``, ``finish``), (5) computes its velocity command from
what it senses and heard (``command``) and (6) moves its own clocks on (``advance``). Between
instants it may learn that a neighbour changed (``forget``, ``reconfigure``) or notice that one
fell silent (``silent``). Robots move only through ``model.laws``.

Every function takes a ``State`` whose arrays have any leading shape: ``(1,)`` for one robot
(``Robot``: the per-robot swarm, robot processes, hardware loops), ``(B, capacity)`` for a batch
of rings (the mission engine, ``sim.mission``). Both run these same functions, so what a batch
does is what each robot does.

What a robot knows: its own state, the velocities and chain versions its two neighbours send,
the relative positions it senses, and, for a vertex robot, ``r*`` of the chain that ends at it
and whether it is the anchor. Chain versions (odd: being counted, even: counted) travel hop by
hop; the docs (docs/robustness-model.md, docs/architecture.md) give the protocol.

Examples
--------
One vertex robot counting a chain whose predecessor answers its virtual velocity with the
steady ratio of a 3-robot chain; the stopping rule declares 3 and the round ends:

>>> import numpy as np
>>> from polyformation.model.estimators import steady_ratio
>>> p = Params.make(delta_e=0.1, dt=1.0)
>>> r = Robot(p, vertex=True, counting=True)
>>> c = steady_ratio(3, 0.1, "latest")
>>> for k in range(100):
...     box = r.outbox()
...     _ = r.step(k, Inbox.one((c * box.v_pred[0], 1)), q=np.zeros(2), q_pred=np.zeros(2),
...                q_succ=np.zeros(2))
>>> r.finals[0]["estimate"], r.finals[0]["instant"], bool(r.state.vu[0] % 2 == 0)
(3, 49, True)
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from ..model import laws
from ..model.formation_laws import FORMATION_LAWS
from ..model.estimators import echo_count, estimate_count, stop_update
from .cascade import cascade_command, cascade_sent
from .memory import STALE_MESSAGES, Inbox, Outbox, Params, State

__all__ = ["Params", "State", "Inbox", "Outbox", "Robot", "outbox", "receive", "adopt_versions",
           "estimate", "finish", "sense", "act", "command", "advance", "forget", "reconfigure", "restart",
           "silent", "next_odd", "counted", "STALE_MESSAGES", "FORMATION_LAWS"]


def next_odd(v):
    """The next odd chain version (a new round of counting).

    Examples
    --------
    >>> next_odd(np.array([2, 3])).tolist()
    [3, 5]
    """
    return np.where(v % 2 == 0, v + 1, v + 2)


def counted(v):
    """The chain version once the round that ``v`` belongs to is over: the next even number
    above its round (the paper's phase switch ends every round at once).

    Examples
    --------
    >>> counted(np.array([1, 2, 3])).tolist()
    [2, 4, 4]
    """
    return 2 * (v // 2 + 1)


def counting(st: State) -> np.ndarray:
    """Whether each robot's chain is being counted now (an odd version)."""
    return st.vu % 2 == 1


def estimating(st: State) -> np.ndarray:
    """Vertex robots counting the chain that ends at them."""
    return st.is_vertex & counting(st)


def outbox(st: State, p: Params | None = None) -> Outbox:
    """What each robot sends at this instant (``p``: the strategy, for an echo round's call to
    the successor).

    Examples
    --------
    >>> st = State.blank((2,))
    >>> st.is_vertex[:], st.vu[:], st.virt[:] = True, [1, 2], [[1.0, 0.0], [1.0, 0.0]]
    >>> outbox(st).v_pred.tolist()  # only the counting vertex robot sends its virtual velocity
    [[1.0, 0.0], [0.0, 0.0]]
    """
    est = estimating(st)
    v_succ = st.V
    if p is not None and p.echo:
        # a vertex robot whose downstream chain counts calls its successor too: that is how
        # the vertex robot at the end of a one-robot chain knows its predecessor is one
        calls = st.is_vertex & (st.vd % 2 == 1)
        v_succ = np.where(calls[..., None], -p.exc, st.V)
    v_pred, tok = np.where(est[..., None], st.virt, st.V), st.tok
    if p is not None and p.law.cascade is not None:  # places on, in counted chains
        v_succ, v_pred, tok = cascade_sent(st, v_succ, v_pred, tok)
    return Outbox(v_succ=v_succ, v_pred=v_pred, ver_succ=st.vd, ver_pred=st.vu, tok_succ=tok,
                  v=st.V)


def receive(st: State, inbox: Inbox | None, p: Params) -> None:
    """Take this instant's messages: keep the last value from each side and its age; what the
    laws hear now is that value (times ``(-1)^age`` under the ``alternate`` policy while the
    chain is counted).

    Examples
    --------
    >>> st = State.blank((1,))
    >>> receive(st, Inbox.one((np.array([2.0, 0.0]), 3)), Params.make(delta_e=0.1, dt=1.0))
    >>> st.rp_v.tolist(), st.rp_ver.tolist(), st.age_s.tolist()
    ([[2.0, 0.0]], [3], [1])
    """
    st.rp_old, st.rs_old = st.rp_v, st.rs_v
    st.age_p = st.age_p + 1
    st.age_s = st.age_s + 1
    st.fresh_p = np.zeros(st.age_p.shape, dtype=bool)
    if inbox is not None:
        ok_p, ok_s = inbox.ok_p, inbox.ok_s
        st.raw_p = np.where(ok_p[..., None], inbox.v_p, st.raw_p)
        st.raw_s = np.where(ok_s[..., None], inbox.v_s, st.raw_s)
        st.age_p = np.where(ok_p, inbox.age, st.age_p)
        st.age_s = np.where(ok_s, inbox.age if inbox.age_s is None else inbox.age_s, st.age_s)
        st.rp_ver = np.where(ok_p, inbox.ver_p, st.rp_ver)
        st.rs_ver = np.where(ok_s, inbox.ver_s, st.rs_ver)
        st.tok_p = np.where(ok_p, inbox.tok_p, st.tok_p)
        st.fresh_p = np.array(ok_p)
    st.rp_v, st.rs_v = st.raw_p, st.raw_s
    if p.alternate:
        alt = counting(st)
        flip_p = (alt & (st.age_p % 2 == 1))[..., None]
        flip_s = (alt & (st.age_s % 2 == 1))[..., None]
        st.rp_v = np.where(flip_p, -st.raw_p, st.raw_p)
        st.rs_v = np.where(flip_s, -st.raw_s, st.raw_s)


def restart(st: State, mask, why: str, k: int, p: Params) -> None:
    """The vertex robots where ``mask`` count the chain that ends at them again from instant
    ``k``.

    Examples
    --------
    >>> st = State.blank((2,))
    >>> restart(st, np.array([False, True]), "join", 12, Params.make(delta_e=0.1, dt=1.0))
    >>> st.started.tolist(), st.trigger.tolist(), st.virt[1].tolist()
    ([0, 12], ['start', 'join'], [1.0, 0.0])
    """
    st.nhat[mask], st.run[mask], st.started[mask] = -1, 0, k
    st.samples[mask], st.lockin[mask] = 0, 0.0
    st.virt[mask] = p.virtual
    st.stage[mask], st.t_first[mask], st.echo[mask], st.wave_ver[mask] = 0, -1, 0, 0
    st.trigger[mask] = why
    st.last_x[mask] = np.nan


def adopt_versions(st: State, listening, k: int, p: Params) -> None:
    """Adopt the larger chain version heard from a neighbour of the same chain; a vertex robot
    that hears news of its upstream chain starts counting it again.

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.vu[:] = st.vd[:] = 2
    >>> st.rs_ver[:] = 3
    >>> adopt_versions(st, np.array([True]), 0, Params.make(delta_e=0.1, dt=1.0))
    >>> st.vu.tolist(), st.vd.tolist()  # a non-vertex robot keeps one version
    ([3], [3])
    """
    old_vu = st.vu
    up = np.where(listening, np.maximum(st.vu, st.rp_ver), st.vu)
    down = np.where(listening, np.maximum(st.vd, st.rs_ver), st.vd)
    single = np.maximum(up, down)
    st.vu = np.where(st.is_vertex, up, single)
    st.vd = np.where(st.is_vertex, down, single)
    restart(st, st.is_vertex & (st.vu > old_vu) & (st.vu % 2 == 1), "news", k, p)


def estimate(st: State, k: int, listening, p: Params) -> tuple[np.ndarray, np.ndarray]:
    """A counting vertex robot measures what its predecessor sent (demodulated by the sign its
    own virtual velocity had then, averaged over ``smoothing`` samples) and applies the
    stopping rule. Returns where an estimate is final (``done``) and where the round's step
    cap ended it (``capped``); ``finish`` acts on them.

    Examples
    --------
    >>> p = Params.make(delta_e=0.1, dt=1.0)
    >>> st = State.blank((1,))
    >>> st.is_vertex[:], st.vu[:] = True, 1
    >>> st.raw_p[:], st.fresh_p[:] = [[0.0, 0.0]], True  # a vertex predecessor: ratio 0
    >>> done, capped = estimate(st, 0, np.array([True]), p)
    >>> round(float(st.last_x[0]), 9), bool(done[0])
    (1.0, False)
    """
    est_now = estimating(st) & listening
    done = np.zeros(est_now.shape, dtype=bool)
    if not est_now.any():
        return done, done.copy()
    if p.echo or p.token:
        done = _event_count(st, k, est_now, p)
        return done, est_now & ~done & (k - st.started >= p.est_cap)
    fresh = est_now & st.fresh_p
    if fresh.any():
        sign = np.where((k - st.age_p - st.started) % 2 == 0, 1.0, -1.0)
        st.heard[fresh] = (st.raw_p * sign[..., None])[fresh]
        st.samples[fresh] += 1
        w = 1.0 / np.minimum(st.samples, p.smoothing)[..., None]
        st.lockin = np.where(fresh[..., None], st.lockin + w * (st.heard - st.lockin), st.lockin)
        ratio = np.linalg.norm(st.lockin[fresh], axis=-1) / p.exc_norm
        x = estimate_count(ratio, p.delta_e, p.strategy)
        st.last_x[fresh] = x
        nh, rn, fin = stop_update(p.rule, x, st.nhat[fresh], st.run[fresh], p.delta_e, p.sigma_e)
        if p.smoothing > 1 and fin.any():  # the average lags by about L steps
            fin[fin] = rn[fin] >= (p.rule.windows(nh[fin], p.delta_e, p.sigma_e)
                                   + 3 * p.smoothing)
        st.nhat[fresh], st.run[fresh] = nh, rn
        done[fresh] = fin
    capped = est_now & ~done & (k - st.started >= p.est_cap)
    return done, capped


def _along(v, p: Params):
    """A velocity heard, in excitations along the excitation's direction."""
    e = p.exc
    return (v * e).sum(axis=-1) / float(e @ e)


def _event_count(st: State, k: int, est_now, p: Params) -> np.ndarray:
    """The count of the event strategies (beyond the paper), exact at the event: the token
    the predecessor passed in this round (``token``), or the echo read in the last instant's
    sensing, or a call heard from a vertex predecessor before any robot stepped (a chain of
    one, ``echo``). A broken echo counts the chain again, in a new round (the next odd chain
    version, which the chain's robots adopt hop by hop). Returns where a count is final."""
    this_round = st.rp_ver == st.vu
    if p.token:
        got = est_now & this_round & (st.tok_p > 0)
        x = st.tok_p
    else:
        alone = est_now & this_round & (st.t_first < 0) & (_along(st.rp_v, p) <= -0.5)
        st.echo = np.where(alone & (st.echo == 0), 1, st.echo)
        broken = est_now & (st.echo < 0)
        if broken.any():  # a new round (the next odd version): every robot starts afresh
            st.vu = np.where(broken, st.vu + 2, st.vu)
            restart(st, broken, "echo", k, p)
        got = est_now & (st.echo > 0)
        x = st.echo
    st.last_x = np.where(got, x, st.last_x)
    st.nhat = np.where(got, x, st.nhat)
    return got


def finish(st: State, done, capped, p: Params) -> None:
    """End the rounds where ``done`` (the rule's integer) or ``capped`` (the last estimate
    rounded, at least 1): the count is taken, the version moves on to the next even number and
    the excitation stops (with ``until_told``: the count is taken where the rule fired, and the
    round goes on).

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.vu[:], st.nhat[:] = 1, 4
    >>> finish(st, np.array([True]), np.array([False]), Params.make(delta_e=0.1, dt=1.0))
    >>> st.count.tolist(), st.vu.tolist()
    ([4], [2])
    """
    if p.until_told:
        st.count = np.where(done, st.nhat, st.count)
        return
    x = st.last_x
    guess = np.where(np.isfinite(x) & (x >= 0.5), np.rint(np.where(np.isfinite(x), x, 0.0)), 0)
    guess = guess.astype(np.int64)
    forced = np.where(guess >= 1, guess, np.maximum(1, st.count))
    st.count = np.where(done, st.nhat, np.where(capped, forced, st.count))
    ended = done | capped
    st.vu = np.where(ended, st.vu + 1, st.vu)
    st.virt = np.where(ended[..., None], 0.0, st.virt)


def sense(st: State, k: int, inbox: Inbox | None, listening, p: Params):
    """The first half of an instant, after sending: take what arrived, adopt versions, count,
    and end the rounds whose estimate is final or whose cap is reached (with ``until_told``
    only a robot's first final count). Returns those rounds: ``done`` (by the rule) and
    ``capped``.

    Examples
    --------
    >>> st = State.blank((1,))
    >>> done, capped = sense(st, 0, None, np.array([True]), Params.make(delta_e=0.1, dt=1.0))
    >>> bool(done[0] or capped[0]), st.age_p.tolist()
    (False, [1])
    """
    receive(st, inbox, p)
    adopt_versions(st, listening, k, p)
    if p.token:  # a vertex robot passes its token while the chain that starts at it counts
        heard = np.where(counting(st) & (st.rp_ver == st.vu), st.tok_p, 0)
        passing = np.where(st.is_vertex, st.vd % 2 == 1, counting(st))
        st.tok = np.where(passing, laws.token_law(st.is_vertex, heard), 0)
    done, capped = estimate(st, k, listening, p)
    if p.until_told:
        done, capped = done & (st.count == 0), capped & (st.count == 0)
    if done.any() or capped.any():
        finish(st, done, capped, p)
    return done, capped


def act(st: State, q, q_pred, q_succ, p: Params, was_estimating, hold=None) -> np.ndarray:
    """The second half of an instant: the velocity command (``command``), then ``advance``.

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.vu[:] = st.vd[:] = 2
    >>> act(st, np.zeros((1, 2)), np.array([[-1.0, 0.0]]), np.array([[3.0, 0.0]]),
    ...     Params.make(delta_e=0.1, dt=1.0, alpha_f=0.5), np.array([False])).tolist()
    [[0.5, 0.0]]
    """
    v = command(st, q, q_pred, q_succ, p, hold=hold)
    advance(st, was_estimating, v, p)
    return v


def command(st: State, q, q_pred, q_succ, p: Params, hold=None) -> np.ndarray:
    """The velocity command for the next interval, from the laws: the midpoint law (with the
    estimation's gain while the chain is counted), the vertex law while both chains of a vertex
    robot are counted, else hold still; then the speed limit. Robots whose chains are counted run
    the formation law ``p.law`` (``model.formation_laws``: one with momentum acts on its own
    command, after the speed limit; a cascade: ``robot.cascade``); ``hold`` holds robots still.

    Examples
    --------
    >>> p = Params.make(delta_e=0.1, dt=1.0, alpha_f=0.5)
    >>> st = State.blank((1,))
    >>> st.vu[:] = st.vd[:] = 2
    >>> command(st, np.zeros((1, 2)), np.array([[-1.0, 0.0]]), np.array([[3.0, 0.0]]), p)
    array([[0.5, 0. ]])
    """
    cnt = counting(st)
    law = p.law
    use_old = np.where(cnt, p.sigma_e == 2, p.sigma_f == 2 and law.uses_sigma)[..., None]
    rp_v, rp_old = st.rp_v, st.rp_old
    if p.echo:  # from a round still on at the sender: a call or a relay's step, not a law's
        late = (~cnt & (st.rp_ver % 2 == 1))[..., None]
        rp_v, rp_old = np.where(late, 0.0, rp_v), np.where(late, 0.0, rp_old)
    vp = np.where(use_old, rp_old, rp_v)
    vs = np.where(use_old, st.rs_old, st.rs_v)
    counted_any, forming_any = bool(cnt.any()), not cnt.all()
    # the estimation's law (3)/(16); a cascade commands the others below
    new = laws.midpoint_law(q, q_pred, q_succ, vp, vs, p.alpha_e) if counted_any else 0.0 * st.V
    if forming_any and law.cascade is None:  # the formation law, whichever is registered
        formed = law.non_vertex(q, q_pred, q_succ, st.V, vp, vs, p.dt, p.alpha_f, p.beta_f)
        new = np.where(cnt[..., None], new, formed) if counted_any else formed
    if p.echo or p.token:  # counting by events: robots hold still but for an echo's steps
        steps = _echo(st, q, q_pred, q_succ, cnt, p) if p.echo else np.zeros_like(new)
        new = np.where((cnt & ~st.is_vertex)[..., None], steps, new)
    follow = (st.is_vertex & ~st.is_anchor & (st.vu % 2 == 0) & (st.vd % 2 == 0)
              & (st.count > 0))
    if law.cascade is not None:
        formed = cascade_command(st, q, q_pred, cnt, follow, p)
        new = np.where((~cnt | follow)[..., None], formed, new)
    elif follow.any():
        ls = st.up_r_star / np.maximum(st.count, 1)[..., None]
        tracked = law.vertex(q, q_pred, st.V, vp, ls, p.dt, p.alpha_f, p.beta_f)
        new = np.where(follow[..., None], tracked, new)
    still = (st.is_vertex & ~follow) | (False if hold is None else hold)
    new = np.where(still[..., None], laws.hold_law(new), new)
    return laws.saturate(new, p.max_speed)


def _echo_sense(st: State, rel_p, rel_s, cnt, p: Params):
    """What a robot of an echo round senses: whether each neighbour has stepped out
    (``laws.displaced`` against the baseline, confirmed by ``laws.level``). A robot new to the
    round starts its baselines; while it and that neighbour are still, it averages them."""
    new = cnt & (st.wave_ver != st.vu)
    if new.any():
        n2 = new[..., None]
        st.base_p, st.base_s = np.where(n2, rel_p, st.base_p), np.where(n2, rel_s, st.base_s)
        st.n_base = np.where(new, 1, st.n_base)
        st.disp = np.where(new, 0.0, st.disp)
        st.stage = np.where(new, laws.RELAY_IDLE, st.stage)
        st.clock = np.where(new, 0, st.clock)
        st.t_first = np.where(new, -1, st.t_first)
        st.echo = np.where(new & st.is_vertex, 0, st.echo)
        for name in ("hit_p", "hit_s", "out_p", "out_s"):
            setattr(st, name, np.where(new, False, getattr(st, name)))
        st.wave_ver = np.where(new, st.vu, st.wave_ver)
    e, u = p.exc, p.pulse
    raw_p = laws.displaced(rel_p, st.base_p, st.disp, e, u)
    raw_s = laws.displaced(rel_s, st.base_s, st.disp, e, u)
    st.out_p, st.hit_p = laws.level(raw_p, st.hit_p, st.out_p), raw_p
    st.out_s, st.hit_s = laws.level(raw_s, st.hit_s, st.out_s), raw_s
    quiet = cnt & ~new & np.where(st.is_vertex, st.t_first < 0, st.stage == laws.RELAY_IDLE)
    w = 1.0 / (st.n_base + 1.0)
    for side, rel, raw, out in (("p", rel_p, raw_p, st.out_p), ("s", rel_s, raw_s, st.out_s)):
        avg = (quiet & ~raw & ~out)[..., None]
        base = getattr(st, "base_" + side)
        setattr(st, "base_" + side, np.where(avg, base + w[..., None] * (rel - base), base))
    st.n_base = np.where(quiet, st.n_base + 1, st.n_base)
    return st.out_p, st.out_s


def _echo(st: State, q, q_pred, q_succ, cnt, p: Params) -> np.ndarray:
    """One instant of an echo round (strategy ``echo``) for the robots of chains being counted
    (``_echo_sense``, then): non-vertex robots run ``laws.relay_law``; a counting vertex robot
    calls from ``laws.ECHO_CALL_AFTER`` instants on, and times its predecessor's step out and
    back (``estimators.echo_count``; read at the next instant). Returns the relays'
    velocities."""
    e = p.exc
    pred_out, succ_out = _echo_sense(st, q_pred - q, q_succ - q, cnt, p)
    relay = cnt & ~st.is_vertex
    called = (st.rs_ver == st.vu) & (_along(st.rs_v, p) <= -0.5)
    pulse, stage, clock = laws.relay_law(st.stage, st.clock, pred_out, succ_out, called)
    st.stage = np.where(relay, stage, st.stage)
    timer = cnt & st.is_vertex & (st.echo == 0)
    st.clock = np.where(relay, clock, np.where(timer, st.clock + 1, st.clock))
    calls = cnt & st.is_vertex & (st.clock >= laws.ECHO_CALL_AFTER - 1)
    st.virt = np.where(calls[..., None], -e, st.virt)
    first = timer & (st.t_first < 0) & pred_out
    st.t_first = np.where(first, st.clock, st.t_first)
    back = timer & (st.t_first >= 0) & ~pred_out
    st.echo = np.where(back, echo_count(st.clock - st.t_first), st.echo)
    return np.where(relay, pulse, 0)[..., None] * e


def advance(st: State, was_estimating, v_new, p: Params | None = None) -> None:
    """Take the new velocity and turn the virtual velocity of the robots that counted at this
    instant (it alternates; an echo round's call and a token round keep theirs). In an echo
    round a robot adds the interval it now flies to its own displacement.

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.virt[:] = [[1.0, 0.0]]
    >>> advance(st, np.array([True]), np.array([[0.2, 0.0]]))
    >>> st.V.tolist(), st.virt.tolist()
    ([[0.2, 0.0]], [[-1.0, -0.0]])
    """
    if p is not None and (p.echo or p.token):
        if p.echo:
            st.disp = st.disp + _along(st.V, p)
        st.V = v_new
        return
    st.V = v_new
    st.virt = np.where(was_estimating[..., None], laws.excitation_law(st.virt), st.virt)


def forget(st: State, mask, side: str) -> None:
    """The neighbour on ``side`` (``"pred"`` or ``"succ"``) of the robots where ``mask`` changed:
    nothing has been heard from the new one yet.

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.raw_p[:], st.rp_ver[:] = [[1.0, 1.0]], 7
    >>> forget(st, np.array([True]), "pred")
    >>> st.raw_p.tolist(), st.rp_ver.tolist()
    ([[0.0, 0.0]], [0])
    """
    m = np.asarray(mask, dtype=bool)
    if side == "pred":
        st.raw_p, st.rp_v, st.rp_old = (np.where(m[..., None], 0.0, a)
                                        for a in (st.raw_p, st.rp_v, st.rp_old))
        st.rp_ver = np.where(m, 0, st.rp_ver)
        st.age_p = np.where(m, 0, st.age_p)
    else:
        st.raw_s, st.rs_v, st.rs_old = (np.where(m[..., None], 0.0, a)
                                        for a in (st.raw_s, st.rs_v, st.rs_old))
        st.rs_ver = np.where(m, 0, st.rs_ver)
        st.age_s = np.where(m, 0, st.age_s)


def reconfigure(st: State, pred_changed, succ_changed, now_vertex, k: int, why: str,
                p: Params) -> np.ndarray:
    """The robots where a neighbour or the role changed move their chain versions on: a
    non-vertex robot to the next odd version of its one chain; a robot that became a vertex
    robot starts counting both chains anew; a vertex robot counts the chain whose end changed
    (a new predecessor) again. Returns where a count restarts.

    Examples
    --------
    >>> st = State.blank((2,))
    >>> st.vu[:] = st.vd[:] = 2
    >>> st.is_vertex[:] = [False, True]
    >>> t = np.array([True, True])
    >>> reconfigure(st, t, ~t, t, 5, "leave", Params.make(delta_e=0.1, dt=1.0)).tolist()
    [True, True]
    >>> st.vu.tolist(), st.vd.tolist()
    ([3, 3], [3, 2])
    """
    pc, sc, nv = (np.asarray(a, dtype=bool) for a in (pred_changed, succ_changed, now_vertex))
    touched = pc | sc | (nv != st.is_vertex)
    bumped = next_odd(np.maximum(st.vu, st.vd))
    plain = touched & ~nv
    new_vertex = touched & nv & ~st.is_vertex
    old_vertex = touched & nv & st.is_vertex
    st.vu = np.where(plain | new_vertex, bumped, np.where(old_vertex & pc, next_odd(st.vu), st.vu))
    st.vd = np.where(plain | new_vertex, bumped, np.where(old_vertex & sc, next_odd(st.vd), st.vd))
    st.virt = np.where(plain[..., None], 0.0, st.virt)
    st.count = np.where(new_vertex, 0, st.count)
    st.is_vertex = nv.copy()
    recount = new_vertex | (old_vertex & pc)
    restart(st, recount, why, k, p)
    return recount


def silent(st: State, p: Params) -> tuple[np.ndarray, np.ndarray]:
    """Whether each robot has missed its predecessor's / successor's messages of the last
    ``silence`` instants (the last one it holds is that old): it then treats that neighbour as
    gone (``silence = 0``: never).

    Examples
    --------
    >>> st = State.blank((2,))
    >>> st.age_p[:] = [19, 20]
    >>> silent(st, Params.make(delta_e=0.1, dt=1.0, silence=20))[0].tolist()
    [False, True]
    """
    if p.silence <= 0:
        z = np.zeros(st.age_p.shape, dtype=bool)
        return z, z.copy()
    return st.age_p >= p.silence, st.age_s >= p.silence


class Robot:
    """One robot running the program: its own ``State`` (leading shape ``(1,)``) and nothing
    of anyone else's. Give it what arrived and what it senses; it returns its velocity command.

    Examples
    --------
    >>> r = Robot(Params.make(delta_e=0.1, dt=1.0), counting=True)
    >>> v = r.step(0, None, q=np.zeros(2), q_pred=np.array([-1.0, 0]),
    ...            q_succ=np.array([3.0, 0]))
    >>> v.tolist()  # the midpoint law, estimation gain 0.1: 0.05 * (3 - 1)
    [0.1, 0.0]
    """

    def __init__(self, params: Params, *, vertex: bool = False, anchor: bool = False,
                 counting: bool = False, version: int | None = None, count: int = 0,
                 r_star_upstream=(0.0, 0.0), state: State | None = None) -> None:
        self.p = params
        if state is None:
            state = State.blank((1,))
            first = version if version is not None else (1 if counting else 2)
            state.vu[:] = state.vd[:] = first
            state.is_vertex[:] = vertex or anchor
            state.is_anchor[:] = anchor
            state.count[:] = count
            state.up_r_star[:] = r_star_upstream
            if (vertex or anchor) and first % 2 == 1:
                state.virt[:] = params.virtual
        self.state = state
        self.finals: list[dict] = []

    def outbox(self) -> Outbox:
        """What this robot sends at this instant."""
        return outbox(self.state, self.p)

    def vec(self, name: str) -> tuple[float, float]:
        """A vector of the memory (``V``, ``virt``, ``lockin``, ...) as two floats."""
        v = getattr(self.state, name)[0]
        return float(v[0]), float(v[1])

    def num(self, name: str):
        """A number of the memory (``vu``, ``count``, ``is_vertex``, ``last_x``, ...)."""
        v = getattr(self.state, name)[0]
        return float(v) if name == "last_x" else int(v)

    @contextmanager
    def edit(self):
        """The memory, to change between instants with this module's functions (``forget``,
        ``reconfigure``); ``compiled.FastRobot`` has the same."""
        yield self.state

    def step(self, k: int, inbox: Inbox | None, *, q, q_pred, q_succ, listening: bool = True,
             hold: bool = False) -> np.ndarray:
        """One instant: receive, adopt versions, count, command, advance. Returns the velocity
        for the next interval ``(2,)``; a round that ended is appended to ``finals``."""
        st, p = self.state, self.p
        est_here = estimating(st)
        done, capped = sense(st, k, inbox, np.array([listening]), p)
        if done.any() or capped.any():
            x = float(st.last_x[0])
            self.finals.append({"instant": k, "estimate": int(st.count[0]),
                                "value": x if math.isfinite(x) else None,
                                "started": int(st.started[0]), "forced": bool(capped[0]),
                                "trigger": str(st.trigger[0])})
        q = np.asarray(q, dtype=float).reshape(1, 2)
        qp = np.asarray(q_pred, dtype=float).reshape(1, 2)
        qs = np.asarray(q_succ, dtype=float).reshape(1, 2)
        return act(st, q, qp, qs, p, est_here, hold=np.array([hold]))[0].copy()
