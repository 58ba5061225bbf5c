"""A formation law that passes places on (``law.cascade``, beyond the paper) in the robot
program: what a robot of a counted chain commands and sends (``cascade_command``) and how its
messages carry it (``cascade_sent``). ``robot.program`` calls both; every executor that runs
the program (the mission engine's NumPy and per-robot backends, robot processes, flights)
runs the law through them.

Examples
--------
>>> from polyformation.robot.memory import Params
>>> p = Params.make(delta_e=0.1, dt=0.5, alpha_f=2.0, law_f="cascade")
>>> st = State.blank((2,))  # a vertex robot (counted, 2 robots in its chain) and the anchor
>>> st.is_vertex[:], st.is_anchor[:] = True, [False, True]
>>> st.vu[:], st.vd[:], st.count[:] = 2, 2, 2
>>> st.up_r_star[:] = [[2.0, 0.0], [-2.0, 0.0]]
>>> st.rp_ver[:], st.tok_p[:] = 2, [3, 0]  # the first heard a place 3 hops from the anchor
>>> cmd = cascade_command(st, np.zeros((2, 2)), np.ones((2, 2)), np.zeros(2, dtype=bool),
...                       np.array([True, False]), p)
>>> cmd.tolist(), st.hop.tolist(), st.s_out.tolist()
([[0.0, 2.0], [0.0, 0.0]], [4, 1], [[-1.0, -0.0], [1.0, -0.0]])
"""

from __future__ import annotations

import numpy as np

from ..model import laws
from ..model.laws import cascade_knows
from .memory import Params, State
from .steps import follows

__all__ = ["cascade_command", "cascade_sent", "cascade_one", "cascade_sent_one"]


def cascade_command(st: State, q, q_pred, cnt, follow, p: Params):
    """A law that passes places on (``law.cascade``): the command of every robot whose chain
    is counted, and what it sends (``f_out``, ``hop``, ``s_out``). It believes only what a
    neighbour sent from a counted chain (an even version); a vertex robot takes its own step
    ``-r*/n``; the anchor's place is where it stays (hop 1).

    Examples
    --------
    >>> p = Params.make(delta_e=0.1, dt=0.5, alpha_f=2.0, law_f="cascade")
    >>> st = State.blank((1,))  # a robot of a counted chain that has heard nothing yet
    >>> st.vu[:] = st.vd[:] = 2
    >>> z = np.zeros((1, 2))
    >>> cascade_command(st, z, z + 1.0, np.zeros(1, dtype=bool), np.zeros(1, dtype=bool),
    ...                 p).tolist(), st.hop.tolist()
    ([[0.0, 0.0]], [0])
    """
    own = -st.up_r_star / np.maximum(st.count, 1)[..., None]
    known = st.is_vertex & (st.vu % 2 == 0) & (st.count > 0)
    heard_p = (st.rp_ver % 2 == 0)
    step = np.where(known[..., None], own,
                    np.where(((st.rs_ver % 2 == 0) & ~st.is_vertex)[..., None], st.rs_v, 0.0))
    f_prev = np.where(heard_p[..., None], st.rp_v, 0.0)
    hop_prev = np.where(heard_p, st.tok_p, 0)
    new, f_out, hop = laws.cascade_law(q, q_pred, st.V, f_prev, hop_prev, step, p.dt, p.alpha_f,
                                       place=p.law.cascade)
    runs = (~cnt & ~st.is_vertex) | follow
    anchor = st.is_anchor & known
    st.f_out = np.where(runs[..., None], f_out, 0.0)
    st.hop = np.where(anchor, 1, np.where(runs, hop, 0))
    st.s_out = step
    return new


def cascade_sent(st: State, v_succ, v_pred, tok):
    """What a robot sends under a cascade law: in a chain that is counted, its place and hop
    count to its successor and its chain's step to its predecessor, in the fields of the
    velocities and the token (``v_succ``, ``v_pred``, ``tok``: what it sends otherwise).

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.vu[:], st.vd[:], st.f_out[:], st.hop[:] = 1, 2, [[0.5, 0.0]], 2
    >>> z = np.zeros((1, 2))
    >>> [x.tolist() for x in cascade_sent(st, z, z, np.zeros(1, dtype=int))]
    [[[0.5, 0.0]], [[0.0, 0.0]], [2]]
    """
    fwd, back = (st.vd % 2 == 0)[..., None], (st.vu % 2 == 0)[..., None]
    return (np.where(fwd, st.f_out, v_succ), np.where(back, st.s_out, v_pred),
            np.where(fwd[..., 0], st.hop, tok))


def cascade_one(vertex, anchor, vu, vd, count, cnt, rx, ry, rs_ver, hsx, hsy, rp_ver, hpx,
                hpy, tok_p, qx, qy, qpx, qpy, vx, vy, dt, gain, place):
    """``cascade_command`` for one robot's scalars: its roles, versions and count, its
    chain's ``r*`` (``rx, ry``: a vertex robot's), what it heard from its successor (version
    ``rs_ver``, the step ``hsx, hsy``) and its predecessor (version ``rp_ver``, the place
    ``hpx, hpy``, hop ``tok_p``), its position, its predecessor's sensed position, its
    velocity, and the law's place function ``place``. Returns ``(command_x, command_y, f_out_x,
    f_out_y, hop, s_out_x, s_out_y, follow)``: the command takes the place of the others where
    its chain is not counted (``not cnt``) or it is a vertex robot that follows.

    Examples
    --------
    >>> one = cascade_one(False, False, 2, 2, 0, False, 0.0, 0.0, 2, 1.0, 0.0, 2, 0.5, 0.0,
    ...                   2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.1, 10.0, laws.cascade_place)
    >>> [round(float(x), 9) for x in one[:4]], one[4:7]
    ([25.0, 0.0, 2.5, 0.0], (3, 1.0, 0.0))
    """
    known = vertex and vu % 2 == 0 and count > 0
    sx, sy = 0.0, 0.0
    if known:
        c = max(count, 1)
        sx, sy = -rx / c, -ry / c
    elif rs_ver % 2 == 0 and not vertex:
        sx, sy = hsx, hsy
    fpx, fpy, hop_prev = 0.0, 0.0, 0
    if rp_ver % 2 == 0:
        fpx, fpy, hop_prev = hpx, hpy, tok_p
    ok = cascade_knows(hop_prev, sx, sy)
    follow = follows(vertex, anchor, vu, vd, count)
    fx, fy, hop = 0.0, 0.0, 0
    if (not cnt and not vertex) or follow:
        if ok:
            fx, fy = place(qx, qpx, vx, fpx, sx, dt), place(qy, qpy, vy, fpy, sy, dt)
            hop = hop_prev + 1
    elif anchor and known:
        hop = 1
    return gain * fx, gain * fy, fx, fy, hop, sx, sy, follow


def cascade_sent_one(vu, vd, fx, fy, hop, sx, sy, to_sx, to_sy, to_px, to_py, tok):
    """``cascade_sent`` for one robot's scalars: what it sends to its successor (``to_sx,
    to_sy``, token ``tok``) and its predecessor (``to_px, to_py``) under a cascade law, from its
    place ``fx, fy``, hop and step ``sx, sy``. Returns ``(to_sx, to_sy, to_px, to_py, tok)``.

    Examples
    --------
    >>> cascade_sent_one(1, 2, 0.5, 0.0, 2, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
    (0.5, 0.0, 0.0, 0.0, 2)
    """
    if vd % 2 == 0:
        to_sx, to_sy, tok = fx, fy, hop
    if vu % 2 == 0:
        to_px, to_py = sx, sy
    return to_sx, to_sy, to_px, to_py, tok
