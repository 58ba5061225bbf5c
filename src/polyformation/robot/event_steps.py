"""The counting strategies that count by events (``token``, ``echo``; beyond the paper), one
robot at a time, on numbers: the steps of ``robot.program`` (``sense``'s token passing,
``_event_count``, ``_echo_sense`` and ``_echo``) and of the laws they call (``laws.token_law``,
``laws.displaced``, ``laws.level``, ``laws.relay_law``, ``estimators.echo_count``), written
for one robot's scalars.

These plain functions are what the compiled executors run: numba compiles them, as they are,
into the compiled robot (``robot.compiled``) and the mission kernel (``sim.fused_mission``),
which load a robot's memory, call them, and store what they return. ``robot.program`` runs
the vectorized forms; ``tests/test_event_steps.py`` drives the two in lockstep on random
memories, and the executors' own lockstep tests compare whole runs.

An echo round's memory is one ``Echo`` record (the fields of ``program.State`` of the same
names); constants a robot knows from its parameters come as numbers: the excitation ``ex``,
``ey``, its squared norm ``ee`` and ``scale``, a pulse times the excitation's norm.

Examples
--------
>>> token_sent(False, True, 3, 3, 3, 4)  # a non-vertex robot that heard 4 passes 5
5
>>> relay_step(1, 0, False, True, False)  # an idle robot whose successor stepped out
(1, 2, 0)
"""

from __future__ import annotations

from typing import NamedTuple

from ..model.estimators import ECHO_STEPS_PER_ROBOT
from ..model.laws import (ECHO_CALL_AFTER, RELAY_BACK, RELAY_CHECK, RELAY_IDLE, RELAY_OUT,
                          RELAY_WAIT)

__all__ = ["Echo", "along", "called_by", "token_sent", "token_count", "displaced_one", "level_one", "relay_step",
           "echo_count_one", "echo_heard", "echo_round", "blank_echo", "echo_restarted"]


class Echo(NamedTuple):
    """One robot's memory of an echo round (``program.State``'s fields of these names; a
    base as its two coordinates)."""

    wave_ver: int
    base_px: float
    base_py: float
    base_sx: float
    base_sy: float
    n_base: int
    disp: float
    stage: int
    clock: int
    t_first: int
    echo: int
    hit_p: bool
    hit_s: bool
    out_p: bool
    out_s: bool


def blank_echo() -> Echo:
    """The memory ``program.restart`` leaves (a round not begun).

    Examples
    --------
    >>> blank_echo().t_first
    -1
    """
    return Echo(0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0, 0, -1, 0, False, False, False, False)


def along(vx, vy, ex, ey, ee):
    """A velocity heard, in excitations along the excitation ``(ex, ey)`` (``ee``: its squared
    norm), as ``program._along`` computes it.

    Examples
    --------
    >>> along(-2.0, 1.0, 2.0, 0.0, 4.0)
    -1.0
    """
    return (vx * ex + vy * ey) / ee


def called_by(rs_ver, vu, rsx, rsy, ex, ey, ee):
    """Whether a robot's successor calls it (``program._echo``): in this round, with a
    velocity against the excitation.

    Examples
    --------
    >>> called_by(3, 3, -1.0, 0.0, 1.0, 0.0, 1.0), called_by(1, 3, -1.0, 0.0, 1.0, 0.0, 1.0)
    (True, False)
    """
    return rs_ver == vu and along(rsx, rsy, ex, ey, ee) <= -0.5


def echo_restarted(m: Echo) -> Echo:
    """The memory after ``program.restart``: the round's stage, timing and reading cleared,
    the baselines kept (a new round takes them afresh at its first instant).

    Examples
    --------
    >>> echo_restarted(blank_echo()._replace(echo=-1, stage=3)).echo
    0
    """
    return Echo(0, m.base_px, m.base_py, m.base_sx, m.base_sy, m.n_base, m.disp, 0, m.clock,
                -1, 0, m.hit_p, m.hit_s, m.out_p, m.out_s)


def token_sent(vertex, counting, vd, rp_ver, vu, tok_p):
    """The token a robot passes on at this instant, after adopting versions (``program.sense``
    and ``laws.token_law``): a vertex robot passes 1 while the chain that starts at it counts,
    a robot of a counting chain passes one more than the token it heard from its predecessor
    in this round, or 0 before it heard one.

    Examples
    --------
    >>> token_sent(True, False, 1, 0, 2, 0), token_sent(False, True, 3, 1, 3, 0)
    (1, 0)
    """
    heard = tok_p if (counting and rp_ver == vu) else 0
    passing = (vd % 2 == 1) if vertex else counting
    if not passing:
        return 0
    if vertex:
        return 1
    return heard + 1 if heard > 0 else 0


def token_count(est_now, rp_ver, vu, tok_p):
    """Whether a counting vertex robot's count is final now (``program._event_count``, token):
    its predecessor passed a token in this round; the count is that token.

    Examples
    --------
    >>> token_count(True, 3, 3, 6), token_count(True, 1, 3, 6)
    (True, False)
    """
    return est_now and rp_ver == vu and tok_p > 0


def displaced_one(rx, ry, bx, by, own, ex, ey, scale):
    """``laws.displaced`` for one neighbour: its relative position ``(rx, ry)``, the round's
    baseline ``(bx, by)``, the robot's own displacement ``own`` in pulses; ``scale`` is a
    pulse times the excitation's norm.

    Examples
    --------
    >>> displaced_one(1.01, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.01)
    True
    """
    along = ((rx - bx) * ex + (ry - by) * ey) / scale
    return along + own > 0.5


def level_one(raw, last_raw, was):
    """``laws.level`` for one neighbour: out when this reading and the last both say so, back
    when both say not, else as it was.

    Examples
    --------
    >>> level_one(True, False, False), level_one(True, True, False)
    (False, True)
    """
    if raw and last_raw:
        return True
    if not raw and not last_raw:
        return False
    return was


def relay_step(stage, clock, pred_out, succ_out, called):
    """``laws.relay_law`` for one robot: ``(pulse, stage, clock)``.

    Examples
    --------
    >>> relay_step(2, 5, False, False, False)  # nobody followed: the echo turns
    (-1, 4, 6)
    """
    go = stage == RELAY_IDLE and (succ_out or called)
    if stage == RELAY_OUT:
        clock = clock + 1
    elif go:
        clock = 0
    check = stage == RELAY_OUT and clock >= RELAY_CHECK
    back = (check and not pred_out) or (stage == RELAY_WAIT and not pred_out)
    pulse = 1 if go else (-1 if back else 0)
    if go:
        stage = RELAY_OUT
    elif back:
        stage = RELAY_BACK
    elif check:
        stage = RELAY_WAIT
    return pulse, stage, clock


def echo_count_one(out_to_back):
    """``estimators.echo_count`` for one reading: the chain size, ``-1`` where the time is not
    a whole echo.

    Examples
    --------
    >>> echo_count_one(114), echo_count_one(5)
    (20, -1)
    """
    if out_to_back > 0 and out_to_back % ECHO_STEPS_PER_ROBOT == 0:
        return out_to_back // ECHO_STEPS_PER_ROBOT + 1
    return -1


def echo_heard(m: Echo, est_now, rp_ver, vu, rpx, rpy, ex, ey, ee):
    """The echo's count at a counting vertex robot (``program._event_count``, echo): a call
    from a vertex predecessor heard before any robot stepped is a chain of one. Returns the
    memory, whether the echo broke (the caller starts a new round: the next odd version) and
    whether the count is final (it is ``m.echo``).

    Examples
    --------
    >>> m, broken, got = echo_heard(blank_echo(), True, 1, 1, -1.0, 0.0, 1.0, 0.0, 1.0)
    >>> m.echo, broken, got
    (1, False, True)
    """
    alone = (est_now and rp_ver == vu and m.t_first < 0
             and along(rpx, rpy, ex, ey, ee) <= -0.5)
    if alone and m.echo == 0:
        m = _echo_with(m, m.t_first, 1)
    broken = est_now and m.echo < 0
    return m, broken, est_now and not broken and m.echo > 0


def _echo_with(m: Echo, t_first, echo) -> Echo:
    return Echo(m.wave_ver, m.base_px, m.base_py, m.base_sx, m.base_sy, m.n_base, m.disp,
                m.stage, m.clock, t_first, echo, m.hit_p, m.hit_s, m.out_p, m.out_s)


def echo_round(m: Echo, cnt, vertex, vu, rpx, rpy, rsx, rsy, called, ex, ey, scale):
    """One instant of an echo round for one robot (``program._echo_sense`` and ``_echo``):
    ``(rpx, rpy)``, ``(rsx, rsy)`` the sensed positions of its neighbours relative to it,
    ``called`` whether its successor calls. Returns the memory, the pulse it flies (a relay:
    ``+1``, ``-1``, ``0``) and whether it calls (a counting vertex robot: its virtual
    velocity is then minus the excitation).

    Examples
    --------
    >>> m, pulse, calls = echo_round(blank_echo(), True, False, 1, -1.0, 0.0, 1.0, 0.0,
    ...                              True, 1.0, 0.0, 0.01)
    >>> m.stage, pulse, calls
    (2, 1, False)
    """
    wave, bpx, bpy, bsx, bsy, nb, disp, stage, clock, t_first, echo, hp, hs, op, os_ = m
    new = cnt and wave != vu
    if new:
        bpx, bpy, bsx, bsy, nb, disp = rpx, rpy, rsx, rsy, 1, 0.0
        stage, clock, t_first, hp, hs, op, os_, wave = RELAY_IDLE, 0, -1, False, False, \
            False, False, vu
        if vertex:
            echo = 0
    raw_p = displaced_one(rpx, rpy, bpx, bpy, disp, ex, ey, scale)
    raw_s = displaced_one(rsx, rsy, bsx, bsy, disp, ex, ey, scale)
    op, hp = level_one(raw_p, hp, op), raw_p
    os_, hs = level_one(raw_s, hs, os_), raw_s
    quiet = cnt and not new and ((t_first < 0) if vertex else (stage == RELAY_IDLE))
    w = 1.0 / (nb + 1.0)
    if quiet and not raw_p and not op:
        bpx, bpy = bpx + w * (rpx - bpx), bpy + w * (rpy - bpy)
    if quiet and not raw_s and not os_:
        bsx, bsy = bsx + w * (rsx - bsx), bsy + w * (rsy - bsy)
    if quiet:
        nb += 1
    relay = cnt and not vertex
    pulse, stage_r, clock_r = relay_step(stage, clock, op, os_, called)
    timer = cnt and vertex and echo == 0
    if relay:
        stage, clock = stage_r, clock_r
    elif timer:
        clock = clock + 1
    calls = cnt and vertex and clock >= ECHO_CALL_AFTER - 1
    if timer and t_first < 0 and op:
        t_first = clock
    elif timer and t_first >= 0 and not op:
        echo = echo_count_one(clock - t_first)
    m = Echo(wave, bpx, bpy, bsx, bsy, nb, disp, stage, clock, t_first, echo, hp, hs, op, os_)
    return m, (pulse if relay else 0), calls
