"""The per-robot safety filter (``model.barrier``) against a direct QP solve, and its
guarantee (no pair closer than the safety radius, no robot out of the arena, no robot over the
speed limit) in kinematic runs from dense starts."""

import math

import numpy as np
import pytest

from polyformation.model import barrier


def _direct(u, A, b, vmax):
    """The same QP by a general solver (SLSQP from several starts): the best feasible point,
    or None."""
    from scipy.optimize import minimize

    cons = [{"type": "ineq", "fun": (lambda z, k=k: A[k] @ z - b[k]),
             "jac": (lambda z, k=k: A[k])} for k in range(len(b))]
    if vmax > 0:
        cons.append({"type": "ineq", "fun": lambda z: vmax ** 2 - z @ z,
                     "jac": lambda z: -2 * z})
    best = None
    for z0 in (np.zeros(2), u, 0.5 * u):
        r = minimize(lambda z: ((z - u) ** 2).sum(), z0, jac=lambda z: 2 * (z - u),
                     constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        if all(c["fun"](r.x) >= -1e-7 for c in cons) and (best is None or r.fun < best):
            best = float(r.fun)
    return best


def test_the_exact_projection_is_the_qp_solution_on_random_cases():
    rng = np.random.default_rng(7)
    feasible = 0
    for _ in range(250):
        m = int(rng.integers(0, 7))
        A, b = rng.normal(size=(m, 2)), rng.normal(0, 0.7, m)
        vmax = float(rng.choice([-1.0, 0.5, 1.0, 2.0]))
        u = rng.normal(0, 1.5, 2)
        x, y, ok = barrier.project(u[0], u[1], A, b, m, vmax)
        want = _direct(u, A, b, vmax)
        if not ok:
            assert want is None, (A, b, vmax, u)
            continue
        feasible += 1
        assert want is not None
        got = (x - u[0]) ** 2 + (y - u[1]) ** 2
        assert got == pytest.approx(want, rel=1e-6, abs=1e-9)
        assert all(A[k] @ (x, y) >= b[k] - 1e-8 for k in range(m))
        assert vmax <= 0 or math.hypot(x, y) <= vmax + 1e-9
    assert feasible > 120  # both kinds of case were drawn


def test_two_robots_taking_their_shares_stay_apart_exactly():
    rng = np.random.default_rng(3)
    R, dt = 0.3, 0.1
    for _ in range(2000):
        d = rng.normal(0, 1, 2)
        d *= (R + rng.exponential(0.2)) / np.linalg.norm(d)  # p_j - p_i, at least R apart
        ui, uj = rng.normal(0, 5, 2), rng.normal(0, 5, 2)
        ax, ay, bi = barrier.pair_share(d[0], d[1], R, dt)
        cx, cy, bj = barrier.pair_share(-d[0], -d[1], R, dt)
        assert (ax, ay) == (-d[0], -d[1]) and bi == bj
        # any commands that meet both shares keep the pair apart at the next instant
        if ax * ui[0] + ay * ui[1] >= bi and cx * uj[0] + cy * uj[1] >= bj:
            assert np.linalg.norm(d + dt * (uj - ui)) >= R * (1 - 1e-12)


def _dense_start(rng, n, R, half):
    q = []
    while len(q) < n:
        p = rng.uniform(-half, half, 2)
        if all(np.linalg.norm(p - o) >= R for o in q):
            q.append(p)
    return np.array(q)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_dense_crossing_keeps_the_radius_the_arena_and_the_speed_limit(seed):
    """Robots packed at about twice the radius all head for the opposite side (their
    straight paths cross in the middle), every one filtering its own command with what it
    senses: no pair ever closer than the radius, none out of the arena or over the limit."""
    rng = np.random.default_rng(seed)
    n, R, dt, vmax, margin = 16, 0.3, 0.1, 1.0, 0.1
    arena = np.array([-1.6, 1.6, -1.6, 1.6])
    q = _dense_start(rng, n, R, 1.4)
    goal = -q
    sense = barrier.sensing_radius(R, vmax, dt)
    A, b = np.empty((n + 4, 2)), np.empty(n + 4)
    closest, acted, blocked = np.inf, 0, 0
    for _ in range(120):
        d = q[None, :, :] - q[:, None, :]  # d[i, j] = q_j - q_i: what i senses of j
        dist = np.linalg.norm(d, axis=-1) + np.eye(n) * 1e9
        closest = min(closest, dist.min())
        u = np.empty_like(q)
        for i in range(n):
            js = np.flatnonzero(dist[i] <= sense)
            ref = 2.0 * (goal[i] - q[i])
            x, y, a, bl = barrier.safe_velocity(ref[0], ref[1], d[i, js], js.size, R, dt,
                                                vmax, q[i, 0], q[i, 1], arena, margin, A, b)
            u[i] = x, y
            acted, blocked = acted + a, blocked + bl
            assert math.hypot(x, y) <= vmax + 1e-9
        q = q + dt * u
        assert (q[:, 0] >= arena[0] + margin - 1e-9).all() and (q[:, 0] <= arena[1] - margin
                                                                 + 1e-9).all()
        assert (q[:, 1] >= arena[2] + margin - 1e-9).all() and (q[:, 1] <= arena[3] - margin
                                                                 + 1e-9).all()
    assert closest >= R * (1 - 1e-8)
    assert acted > 0  # the filter had work to do
    assert blocked == 0  # from a safe start, holding still always meets every share


def test_a_command_that_is_safe_passes_unchanged_and_a_pair_too_close_moves_apart():
    A, b = np.empty((6, 2)), np.empty(6)
    none = np.empty(0)
    x, y, acted, blocked = barrier.safe_velocity(0.3, -0.2, np.array([[5.0, 0.0]]), 1, 0.3,
                                                 0.1, 1.0, 0.0, 0.0, none, 0.0, A, b)
    assert (x, y, acted, blocked) == (0.3, -0.2, False, False)
    # already 0.1 apart with a radius of 0.3, and told to move towards the other robot: its
    # share, -0.1 u_x >= (0.3^2 - 0.1^2) / (4 dt), has it back off at 2 m/s
    close = np.array([[0.1, 0.0]])
    x, y, acted, blocked = barrier.safe_velocity(1.0, 0.0, close, 1, 0.3, 0.1, 3.0, 0.0, 0.0,
                                                 none, 0.0, A, b)
    assert acted and not blocked and (x, y) == (pytest.approx(-2.0), 0.0)
    # under 0.5 m/s it cannot: blocked, it heads away at the limit
    x, y, acted, blocked = barrier.safe_velocity(1.0, 0.0, close, 1, 0.3, 0.1, 0.5, 0.0, 0.0,
                                                 none, 0.0, A, b)
    assert blocked and (x, y) == (pytest.approx(-0.5), 0.0)
    # cornered: too close to two robots on either side, and a speed limit of 0.05 m/s
    rel = np.array([[0.1, 0.0], [-0.1, 0.0]])
    x, y, acted, blocked = barrier.safe_velocity(1.0, 0.0, rel, 2, 0.3, 0.1, 0.05, 0.0, 0.0,
                                                 none, 0.0, A, b)
    assert blocked and abs(x) <= 1e-12  # pulled both ways: it comes no closer to either


def _run(q, goal, veer, steps, R=0.3, dt=0.1, vmax=1.0):
    """Robots filtering their way to ``goal`` (commands at up to twice the limit); with
    ``veer``, a stuck robot veers to its right. Returns the closest pair met and the
    farthest robot from its goal at the end."""
    n = len(q)
    A, b = np.empty((n + 4, 2)), np.empty(n + 4)
    stuck, closest = np.zeros(n, dtype=np.int64), np.inf
    sense, none = barrier.sensing_radius(R, vmax, dt), np.empty(0)
    for _ in range(steps):
        d = q[None, :, :] - q[:, None, :]
        dist = np.linalg.norm(d, axis=-1) + np.eye(n) * 1e9
        closest = min(closest, dist.min())
        u = np.empty_like(q)
        for i in range(n):
            js = np.flatnonzero(dist[i] <= sense)
            ref = goal[i] - q[i]
            ref = ref * min(1.0, 2 * vmax / max(float(np.linalg.norm(ref)), 1e-300))
            ux, uy = barrier.veered(ref[0], ref[1], stuck[i]) if veer else ref
            x, y, _, _ = barrier.safe_velocity(ux, uy, d[i, js], js.size, R, dt, vmax, q[i, 0],
                                               q[i, 1], none, 0.0, A, b)
            stuck[i] = barrier.stuck_count(stuck[i], ref[0], ref[1], x, y)
            u[i] = x, y
        q = q + dt * u
    return closest, float(np.linalg.norm(q - goal, axis=1).max())


def test_robots_head_on_hold_each_other_up_until_a_stuck_one_veers_right():
    q = np.array([[-1.0, 0.0], [1.0, 0.0]])
    closest, left = _run(q, q[::-1].copy(), False, 200)
    assert left > 1.0 and closest >= 0.3 * (1 - 1e-8)  # safe, but they never pass
    closest, left = _run(q, q[::-1].copy(), True, 200)
    assert left < 1e-6 and closest >= 0.3 * (1 - 1e-8)  # left to left, each to its goal


def test_a_dense_crossing_with_the_veer_gets_every_robot_home():
    rng = np.random.default_rng(0)
    q = _dense_start(rng, 16, 0.3, 1.4)
    closest, left = _run(q, -q, True, 400)
    assert left < 1e-3 and closest >= 0.3 * (1 - 1e-8)
    closest, left = _run(q, -q, False, 400)
    assert left > 1.0  # without it, some stay stuck in the middle
