"""The per-robot laws of the paper, written once.

Each function is the update of one robot from its own memory and the data of its two ring
neighbours. All arguments are arrays whose last axis is the plane (size 2); any leading axes are
robots and batches, so the same function serves a single robot (shape ``(2,)``), a whole ring
(``(n, 2)``) or a batch of rings (``(B, n, 2)``). The vectorized engine, the per-robot agent and
any hardware loop call these functions and nothing else to move robots.

Notation (paper, eqs. (1), (3), (16), (22)): ``q`` position, ``v`` velocity, ``alpha`` gain,
``dt`` sampling interval. ``v_prev`` / ``v_next`` are the velocities the neighbours reported at
the instant the law uses: ``k`` for sigma = 1, ``k - 1`` for sigma = 2.

Examples
--------
>>> import numpy as np
>>> midpoint_law(np.zeros(2), np.array([1.0, 0.0]), np.array([3.0, 0.0]),
...              np.zeros(2), np.zeros(2), alpha=0.5)
array([1., 0.])
"""

from __future__ import annotations

import numpy as np


def move(q, v, dt):
    """Kinematics (1): ``q(k+1) = q(k) + dt * v(k)``.

    Examples
    --------
    >>> move(np.array([1.0, 2.0]), np.array([2.0, 0.0]), 0.5)
    array([2., 2.])
    """
    return q + dt * v


def midpoint_law(q, q_prev, q_next, v_prev, v_next, alpha):
    """Non-vertex robot, estimation (3)/(16) and formation (22):

    ``v(k+1) = alpha/2 (q_next + q_prev - 2 q) + (v_next + v_prev)/2``.

    The robot moves towards the midpoint of its two neighbours and averages their velocities.

    Examples
    --------
    >>> midpoint_law(np.zeros(2), np.array([0.0, 2.0]), np.array([0.0, 2.0]),
    ...              np.array([1.0, 0.0]), np.array([3.0, 0.0]), alpha=1.0)
    array([2., 2.])
    """
    out = q_next + q_prev
    out = out - 2.0 * q
    out *= 0.5 * alpha
    vel = v_next + v_prev
    vel *= 0.5
    out += vel
    return out


def vertex_law(q, q_prev, v_prev, l_star, alpha):
    """Vertex robot in the formation phase (22), ``i in S - {s_0}``:

    ``v(k+1) = alpha (q_prev - q - l*) + v_prev`` with ``l* = r*_{i-1} / n^s_{i-1}``: the robot
    tracks the offset ``l*`` from its predecessor and copies the predecessor's velocity.

    Examples
    --------
    >>> vertex_law(np.zeros(2), np.array([1.0, 1.0]), np.zeros(2), np.array([1.0, 0.0]), 0.5)
    array([0. , 0.5])
    """
    return alpha * (q_prev - q - l_star) + v_prev


def fast_midpoint_law(q, q_prev, q_next, v, v_prev, v_next, dt, gain, beta):
    """Non-vertex robot, the ``fast`` formation law (beyond the paper): heavy-ball steps
    towards the midpoint of its neighbours, on positions predicted one interval ahead.

    ``v(k+1) = beta v(k) + gain/2 (p_next + p_prev - 2 p)`` with ``p = q + dt v`` for the
    robot itself (its own command ``v``) and each neighbour (the velocity it reported). The
    prediction removes the one-interval lag of the discrete model (1), so the positions follow
    ``q(k+2) = q(k+1) + beta (q(k+1) - q(k)) + gain dt/2 (...)(k+1)``: Polyak's heavy ball on
    the chain. Same information as the paper's law, same equilibrium (even spacing, at rest).

    Examples
    --------
    >>> fast_midpoint_law(np.zeros(2), np.array([-1.0, 0.0]), np.array([3.0, 0.0]),
    ...                   np.zeros(2), np.zeros(2), np.zeros(2), dt=0.1, gain=2.0, beta=0.5)
    array([2., 0.])
    """
    p = move(q, v, dt)
    out = move(q_prev, v_prev, dt) + move(q_next, v_next, dt)
    out = out - 2.0 * p
    out *= 0.5 * gain
    out += beta * v
    return out


def fast_vertex_law(q, q_prev, v, v_prev, l_star, dt, gain, beta):
    """Vertex robot, the ``fast`` formation law: heavy-ball steps towards the offset ``l*`` from
    its predecessor, on predicted positions: ``v(k+1) = beta v(k) + gain (p_prev - p - l*)``.

    Examples
    --------
    >>> fast_vertex_law(np.zeros(2), np.array([1.0, 1.0]), np.zeros(2), np.zeros(2),
    ...                 np.array([1.0, 0.0]), dt=0.1, gain=0.5, beta=0.9)
    array([0. , 0.5])
    """
    out = move(q_prev, v_prev, dt) - move(q, v, dt)
    out = out - l_star
    out *= gain
    out += beta * v
    return out


def displacement_consensus_law(q, q_prev, q_next, d, d_prev, d_next, gain):
    """Baseline, not the paper's: displacement-based consensus formation, the textbook scheme
    of the formation-control surveys (e.g. Oh, Park and Ahn, *A survey of multi-agent formation
    control*, Automatica 2015). Every robot knows its own place ``d`` in the polygon (and its
    neighbours'), and ``v = gain ((q_prev - q) - (d_prev - d) + (q_next - q) - (d_next - d))``.

    Examples
    --------
    >>> displacement_consensus_law(np.zeros(2), np.array([-1.0, 0.0]), np.array([2.0, 0.0]),
    ...                            np.zeros(2), np.array([-1.0, 0.0]), np.array([1.0, 0.0]), 0.5)
    array([0.5, 0. ])
    """
    out = q_prev - q
    out = out - (d_prev - d)
    out += (q_next - q) - (d_next - d)
    out *= gain
    return out


def hold_law(q):
    """A robot that holds still: the anchor ``s_0`` always, every vertex robot while estimating.

    Examples
    --------
    >>> hold_law(np.array([3.0, 4.0]))
    array([0., 0.])
    """
    return np.zeros_like(q)


def excitation_law(v_virtual):
    """The virtual robot's velocity, alternating: ``v_n(k+1) = -v_n(k)`` (eqs. (3), (16)).

    Examples
    --------
    >>> excitation_law(np.array([1.0, 0.0]))
    array([-1., -0.])
    """
    return -v_virtual


def velocity_ratio(v_pred, v_virtual):
    """What an estimating vertex robot measures: ``|v_{n'}(k)| / |v_n(k)|``.

    ``v_pred`` is its predecessor's velocity, ``v_virtual`` its own virtual velocity at the same
    instant.

    Examples
    --------
    >>> float(velocity_ratio(np.array([0.3, 0.4]), np.array([1.0, 0.0])))
    0.5
    """
    return np.linalg.norm(v_pred, axis=-1) / np.linalg.norm(v_virtual, axis=-1)


def saturate(v, max_speed):
    """Velocity saturation: scale ``v`` down to the speed ``max_speed`` where it is faster
    (direction kept); ``max_speed=None`` leaves it as it is.

    Examples
    --------
    >>> saturate(np.array([3.0, 4.0]), 1.0)
    array([0.6, 0.8])
    >>> saturate(np.array([0.3, 0.4]), 1.0)
    array([0.3, 0.4])
    """
    if max_speed is None:
        return v
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    scale = np.minimum(1.0, max_speed / np.maximum(speed, np.finfo(float).tiny))
    return v * scale


# --- beyond the paper: counting by an echo of motion (``echo``) and by a hop-count token
#: Stages of a robot in an echo round (strategy ``echo``): not started (no baseline taken yet),
#: idle (baseline taken), out (it stepped one pulse towards ``+e``), waiting for its
#: predecessor's return, back (it stepped back: the round is over for it).
RELAY_NEW, RELAY_IDLE, RELAY_OUT, RELAY_WAIT, RELAY_BACK = 0, 1, 2, 3, 4
#: Instants after its step out at which a robot looks whether its predecessor followed: a
#: step is flown over the interval after the decision, confirmed by two readings (``level``),
#: and the follower's step likewise: three instants a hop, twice.
RELAY_CHECK = 6
#: Instants a counting vertex robot waits before it calls (strategy ``echo``): the robots of
#: its chain average their baselines over them.
ECHO_CALL_AFTER = 8


def level(raw, last_raw, was):
    """A neighbour's step confirmed by two readings in a row: out when this reading and the
    last both say out, back when both say not, else as it was (one noisy reading changes
    nothing).

    Examples
    --------
    >>> t, f = np.array([True]), np.array([False])
    >>> level(t, f, f).tolist(), level(t, t, f).tolist(), level(f, t, t).tolist()
    ([False], [True], [True])
    """
    return np.where(raw & last_raw, True, np.where(~raw & ~last_raw, False, was))


def displaced(rel, base, own, e, pulse):
    """Whether a neighbour has stepped out: its displacement since the round's start along
    ``e``, from the sensed relative position ``rel`` (now) and ``base`` (at the start) and the
    robot's own displacement ``own`` (in pulses), is more than half a ``pulse`` (metres).

    Examples
    --------
    >>> displaced(np.array([1.01, 0.0]), np.array([1.0, 0.0]), 0.0, np.array([1.0, 0.0]), 0.01)
    array(True)
    >>> displaced(np.array([1.0, 0.0]), np.array([1.0, 0.0]), 1.0, np.array([1.0, 0.0]), 0.01)
    array(True)
    """
    along = ((rel - base) * e).sum(axis=-1) / (pulse * float(np.hypot(*e)))
    return np.asarray(along + own > 0.5)


def relay_law(stage, clock, pred_out, succ_out, called):
    """A non-vertex robot in an echo round (strategy ``fast``, beyond the paper). Returns the
    pulse it flies next (``+1``: one step of the excitation velocity, ``-1``: one step back,
    ``0``: still), its new stage and clock.

    An idle robot steps out when its successor has stepped out (sensed) or when its successor
    is a vertex robot that calls (its velocity message points against the excitation). It
    then waits ``RELAY_CHECK`` instants: if its predecessor has not followed, it is the
    first robot of the chain and steps back at once (the echo turns); else it steps back
    when its predecessor is back. Every robot ends where it started.

    Examples
    --------
    >>> s, c = np.array([RELAY_IDLE]), np.array([0])
    >>> f = np.array([False]); t = ~f
    >>> relay_law(s, c, f, t, f)
    (array([1]), array([2]), array([0]))
    >>> relay_law(np.array([RELAY_OUT]), np.array([5]), f, f, f)  # nobody followed: turn
    (array([-1]), array([4]), array([6]))
    """
    stage, clock = np.asarray(stage), np.asarray(clock)
    go = (stage == RELAY_IDLE) & (succ_out | called)
    clock = np.where(stage == RELAY_OUT, clock + 1, np.where(go, 0, clock))
    check = (stage == RELAY_OUT) & (clock >= RELAY_CHECK)
    turn = check & ~pred_out
    back = turn | ((stage == RELAY_WAIT) & ~pred_out)
    pulse = np.where(go, 1, np.where(back, -1, 0))
    stage = np.where(go, RELAY_OUT, np.where(back, RELAY_BACK,
                                             np.where(check, RELAY_WAIT, stage)))
    return pulse, stage, clock


def token_law(is_vertex, token_pred):
    """The hop-count token a robot passes to its successor (strategy ``token``: a digital
    message, beyond the paper's information): a vertex robot sends 1 (it is the first robot of
    the chain that starts at it), a robot that heard ``h > 0`` from its predecessor sends
    ``h + 1``, one that heard nothing yet sends 0. The vertex robot at the chain's end reads
    its predecessor's token: the chain's size.

    Examples
    --------
    >>> token_law(np.array([True, False, False]), np.array([5, 1, 0])).tolist()
    [1, 2, 0]
    """
    return np.where(is_vertex, 1, np.where(np.asarray(token_pred) > 0, token_pred + 1, 0))


# --- beyond the paper: the formation law ``cascade``, targets passed down the ring
def cascade_place(q, q_prev, v, f_prev, step, dt):
    """The ``cascade`` law's place for a robot (beyond the paper), one coordinate or a whole
    array alike: its predecessor's place ``f_prev`` (relative to the predecessor), plus what it
    senses of the predecessor ``q_prev - q``, plus its chain's ``step``, less its own motion
    over the interval ``dt v``: where it should be, relative to where it will be after the
    interval. The registered law's ``cascade`` (``model.formation_laws``), which every executor
    calls (compiled per coordinate, ``robot.jit.place_function``).

    Examples
    --------
    >>> cascade_place(0.0, 1.0, 0.0, 0.5, 1.0, 0.1)
    2.5
    """
    rel = q_prev - q
    rel = rel + f_prev
    rel = rel + step
    return rel - dt * v


def cascade_knows(hop_prev, step_x, step_y):
    """Whether a robot of the ``cascade`` law knows its place: its predecessor knows one
    (``hop_prev > 0``) and it has its chain's step (not zero). Scalars or arrays alike.

    Examples
    --------
    >>> bool(cascade_knows(2, 0.0, -1.0)), bool(cascade_knows(0, 0.0, -1.0))
    (True, False)
    """
    return (hop_prev > 0) & ((step_x != 0.0) | (step_y != 0.0))


def cascade_law(q, q_prev, v, f_prev, hop_prev, step, dt, gain, place=cascade_place):
    """A robot of the ``cascade`` formation law (beyond the paper: a target relayed hop by hop
    from the anchor). Returns ``(command, f_out, hop_out)``.

    The robot's place is its predecessor's place plus ``step``: for every robot of a chain,
    ``-r*/n`` of that chain (a vertex robot knows it; the others hear it from their successor).
    The predecessor sent ``f_prev``, its place relative to where it is at this instant (it
    moved by its own command since it sent it), and ``hop_prev``, how many hops its place is
    from the anchor's (0: it knows none yet). With its sensed ``q_prev - q``:

    ``rel = (q_prev - q) + f_prev + step - dt v``

    is the robot's place relative to where it will be after this interval. It commands
    ``gain * rel`` and passes ``rel`` on with ``hop_prev + 1``. A robot that knows no place yet
    (``hop_prev == 0`` or no ``step`` heard) holds still and passes 0 with hop 0. The anchor is
    hop 1 with ``f_out = 0``: it does not move, so every place is exact once passed, and at
    ``gain dt = 1`` a robot under no speed limit is there one interval later. ``place``: the
    law's place (``cascade_place``, or a registered law's own).

    Examples
    --------
    >>> cmd, f, h = cascade_law(np.zeros(2), np.array([1.0, 0.0]), np.zeros(2),
    ...                         np.array([0.5, 0.0]), np.array(2), np.array([1.0, 1.0]),
    ...                         0.1, 10.0)
    >>> cmd.tolist(), f.tolist(), int(h)
    ([25.0, 10.0], [2.5, 1.0], 3)
    >>> cascade_law(np.zeros(2), np.ones(2), np.zeros(2), np.ones(2), np.array(0),
    ...             np.ones(2), 0.1, 10.0)[2].tolist()  # nothing heard yet: it holds
    0
    """
    rel = place(q, q_prev, v, f_prev, step, dt)
    hop_prev = np.asarray(hop_prev)
    ok = cascade_knows(hop_prev, step[..., 0], step[..., 1])
    f_out = np.where(ok[..., None], rel, 0.0)
    return gain * f_out, f_out, np.where(ok, hop_prev + 1, 0)
