"""A robot's instant by the velocity ratio (the paper's counting), one robot at a time, on
numbers: the steps of ``robot.program`` (``receive``'s alternation, ``adopt_versions``,
``estimate``'s demodulation and average, the stopping rule of ``estimators.stop_update``,
``finish``'s count and ``command``'s choices: who follows, a late call, the speed limit of
``laws.saturate``), written for one robot's scalars.

As with ``robot.event_steps`` (the counts by events), these plain functions are what the
compiled executors run: numba compiles them as they are (``robot.jit.compile_step``) into the
compiled robot (``robot.compiled``), the mission kernel (``sim.fused_robot``,
``sim.fused_mission``) and the phase engine's compiled rule (``sim.fused_rule``), which load
a robot's memory, call them and store what they return. ``robot.program`` runs the vectorized
forms; ``tests/test_steps.py`` drives the two in lockstep on random memories.

Examples
--------
>>> adopted(False, True, 2, 2, 3, 2)  # a non-vertex robot takes its neighbour's news
(3, 3, False)
>>> int(round_count(False, -1, 3.4, 0))  # the cap ended the round: the last estimate, rounded
3
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["sent", "as_heard", "adopted", "demodulated", "in_band", "rule_next", "capped_at",
           "round_count", "follows", "late_call", "limited"]

_TINY = 2.2250738585072014e-308  # np.finfo(float).tiny, as laws.saturate divides by it


def sent(echo, vertex, vu, vd, vx, vy, wx, wy, ex, ey):
    """``outbox``: the velocities a robot with velocity ``(vx, vy)`` and virtual velocity
    ``(wx, wy)`` sends to its successor and to its predecessor. A vertex robot counting the
    chain that ends at it sends its virtual velocity upstream; counting by echoes, a vertex
    robot whose downstream chain counts calls its successor (``-e``).

    Examples
    --------
    >>> sent(False, True, 1, 2, 0.5, 0.0, 1.0, 0.0, 1.0, 0.0)
    (0.5, 0.0, 1.0, 0.0)
    >>> sent(True, True, 2, 3, 0.5, 0.0, 1.0, 0.0, 1.0, 0.0)
    (-1.0, -0.0, 0.5, 0.0)
    """
    ax, ay = vx, vy
    if echo and vertex and vd % 2 == 1:
        ax, ay = -ex, -ey
    if vertex and vu % 2 == 1:
        return ax, ay, wx, wy
    return ax, ay, vx, vy


def as_heard(alternate, counting, age, vx, vy):
    """``receive``: the velocity a robot hears from a neighbour whose last message is ``age``
    instants old; under the ``alternate`` policy, while its chain is counted, times
    ``(-1)^age``.

    Examples
    --------
    >>> as_heard(True, True, 3, 0.5, -1.0)
    (-0.5, 1.0)
    >>> as_heard(True, False, 3, 0.5, -1.0)
    (0.5, -1.0)
    """
    if alternate and counting and age % 2 == 1:
        return -vx, -vy
    return vx, vy


def adopted(vertex, listening, vu, vd, ver_p, ver_s):
    """``adopt_versions``: the chain versions ``vu`` (upstream) and ``vd`` (downstream) after
    hearing ``ver_p`` and ``ver_s`` (a robot that does not listen keeps its own; a non-vertex
    robot keeps one version for both), and whether a vertex robot heard news of its upstream
    chain (an odd version it did not have: it counts again).

    Examples
    --------
    >>> adopted(True, True, 2, 2, 3, 2)
    (3, 2, True)
    """
    old = vu
    if listening:
        vu, vd = max(vu, ver_p), max(vd, ver_s)
    if not vertex:
        vu = vd = max(vu, vd)
    return vu, vd, vertex and vu > old and vu % 2 == 1


def demodulated(k, age_p, started, rx, ry, samples, smoothing, lx, ly, exc_norm):
    """``estimate``'s measurement at instant ``k`` by a counting vertex robot: the velocity
    ``(rx, ry)`` its predecessor sent ``age_p`` instants ago, times the sign its own virtual
    velocity had then (its count started at ``started``), averaged into the lock-in
    ``(lx, ly)`` over at most ``smoothing`` samples. Returns the demodulated velocity, the
    samples, the average and the velocity ratio (the average's norm over ``exc_norm``).

    Examples
    --------
    >>> demodulated(5, 0, 0, -0.5, 0.0, 0, 1, 0.0, 0.0, 1.0)
    (0.5, -0.0, 1, 0.5, 0.0, 0.5)
    """
    sign = 1.0 if (k - age_p - started) % 2 == 0 else -1.0
    hx, hy = rx * sign, ry * sign
    samples = samples + 1
    w = 1.0 / min(samples, smoothing)
    lx = lx + w * (hx - lx)
    ly = ly + w * (hy - ly)
    return hx, hy, samples, lx, ly, math.sqrt(lx * lx + ly * ly) / exc_norm


def in_band(x, band):
    """The integer a real-valued estimate ``x`` is within ``band`` of, ``-1`` if none (as
    ``estimators.stop_update`` decides it).

    Examples
    --------
    >>> int(in_band(3.04, 0.05)), int(in_band(3.2, 0.05)), int(in_band(float("nan"), 0.05))
    (3, -1, -1)
    """
    if math.isfinite(x):
        near = np.int64(np.rint(x))
        if near >= 1 and abs(x - near) <= band:
            return near
    return np.int64(-1)


def rule_next(k, near, wrong, nh, rn, dn, lw, win, nw, min_window, keep_wrong,
              settle_until_stop, ended):
    """``estimators.stop_update`` at instant ``k`` for one estimating robot. Its estimate is
    in band of ``near`` (``-1``: none) and ``wrong`` (rounds to another count than the
    truth); ``nh``, ``rn``, ``dn``, ``lw`` are its integer, run, whether it stopped and its
    last wrong instant; ``win`` the window of ``near`` from a table of ``nw``. Returns them
    updated, whether it stops at ``k``, and the count whose window is beyond the table
    (``-1``: none; then the caller keeps nothing and calls again).

    Examples
    --------
    >>> [int(a) if not isinstance(a, bool) else a
    ...  for a in rule_next(9, 2, False, 2, 7, False, -1, 8, 10, 4, False, 0, 0)]
    [2, 8, True, -1, True, -1]
    """
    if wrong and keep_wrong and not (settle_until_stop == 1 and dn):
        lw = k
    if ended == 1:
        return nh, rn, dn, lw, False, np.int64(-1)
    r = np.int64(0)
    if near >= 1:
        r = rn + 1 if near == nh else np.int64(1)
    if near >= 1 and r >= max(min_window, 4 * near):
        if near >= nw:
            return near, r, dn, lw, False, near
        if r >= win and not dn:
            return near, r, True, lw, True, np.int64(-1)
    return near, r, dn, lw, False, np.int64(-1)


def capped_at(k, started, cap, done):
    """``estimate``'s cap: whether a round that started at ``started`` and is not final
    (``done``) ends at instant ``k`` by the round's step cap.

    Examples
    --------
    >>> capped_at(40, 10, 30, False), capped_at(40, 10, 30, True)
    (True, False)
    """
    return (not done) and k - started >= cap


def round_count(done, nhat, x, count):
    """``finish``'s count: the rule's integer ``nhat`` where the estimate is final
    (``done``), else (the cap ended the round) the last estimate ``x`` rounded, or the count
    kept (at least 1) where that is below 1.

    Examples
    --------
    >>> int(round_count(True, 4, 3.9, 0)), int(round_count(False, -1, 0.2, 0))
    (4, 1)
    """
    if done:
        return nhat
    guess = np.int64(0)
    if math.isfinite(x) and x >= 0.5:
        guess = np.int64(np.rint(x))
    return guess if guess >= 1 else max(np.int64(1), count)


def follows(vertex, anchor, vu, vd, count):
    """``command``: whether a vertex robot follows its predecessor by the vertex law (it is
    no anchor, both its chains are counted and it has a count).

    Examples
    --------
    >>> follows(True, False, 2, 4, 3), follows(True, False, 3, 4, 3)
    (True, False)
    """
    return vertex and not anchor and vu % 2 == 0 and vd % 2 == 0 and count > 0


def late_call(echo, counting, rp_ver):
    """``command``, counting by echoes: whether what a robot whose chain is counted heard
    from its predecessor is a call or a relay's step of a round still on there (version
    ``rp_ver`` odd), not a law's velocity (the law then takes none).

    Examples
    --------
    >>> late_call(True, False, 3), late_call(True, True, 3), late_call(False, False, 3)
    (True, False, False)
    """
    return echo and not counting and rp_ver % 2 == 1


def limited(vx, vy, max_speed):
    """``laws.saturate``: the velocity scaled down to ``max_speed`` where it is faster
    (``max_speed <= 0``: no limit).

    Examples
    --------
    >>> limited(3.0, 4.0, 1.0)
    (0.6000000000000001, 0.8)
    >>> limited(3.0, 4.0, -1.0)
    (3.0, 4.0)
    """
    if max_speed > 0.0:
        speed = math.sqrt(vx * vx + vy * vy)
        scale = min(1.0, max_speed / max(speed, _TINY))
        vx, vy = vx * scale, vy * scale
    return vx, vy
