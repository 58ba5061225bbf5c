"""The formation laws on a body that tracks its setpoints through a second-order loop with a
delay (``model.body_model``): the per-mode radii against the eigenvalues of the assembled
chain, the interval map against the body's differential equation integrated directly, and the
fit against a known body."""

import numpy as np
import pytest

from polyformation.model import body_model as bm
from polyformation.model.stability import (fast_formation_matrix, formation_matrix,
                                           formation_modes)


def _chain_on_body(M: np.ndarray, n: int, body: bm.Tracking, dt: float, cmd: int):
    """The assembled chain matrix ``M`` (integrator: its first ``n`` rows are ``q(k+1) =
    q(k) + dt v(k)``, the command in column block ``cmd``) with every robot's ``q`` replaced
    by its body's state: robot-major ``(y_1..y_n)`` then the law's other states."""
    P, g = body.interval(dt)
    s = P.shape[0]
    rest = M.shape[0] - n
    out = np.zeros((s * n + rest, s * n + rest))
    eye = np.eye(n)
    out[:s * n, :s * n] = np.kron(eye, P)
    v_cols = s * n + (cmd - 1) * n + np.arange(n)
    for i in range(n):
        out[s * i:s * (i + 1), v_cols[i]] = g
    x_cols = s * np.arange(n)  # each robot senses its body's position
    out[s * n:, x_cols] = M[n:, :n]
    out[s * n:, s * n:] = M[n:, n:]
    return out


@pytest.mark.parametrize("n", [1, 2, 4, 9])
@pytest.mark.parametrize("body", [bm.Tracking(5.0, 0.8, 0.15, 1.45), bm.Tracking(9.0, 0.5),
                                  bm.Tracking(3.0, 1.2, 0.04, 0.7)])
def test_the_modes_are_the_eigenvalues_of_the_chain_on_the_body(n, body):
    dt, c = 0.1, formation_modes(n)
    rng = np.random.default_rng(n)
    for _ in range(3):
        delta, beta = float(rng.uniform(0.01, 1.2)), float(rng.uniform(0.0, 0.9))
        for law, sigma, M, cmd in (
                ("paper", 1, formation_matrix(n, delta / dt, dt, 1), 1),
                ("paper", 2, formation_matrix(n, delta / dt, dt, 2), 2),
                ("fast", 1, fast_formation_matrix(n, delta / dt, dt, beta), 1)):
            whole = np.abs(np.linalg.eigvals(_chain_on_body(M, n, body, dt, cmd))).max()
            modes = bm.spectral_radius(law, c, delta, dt, body, beta=beta, sigma=sigma)
            assert modes == pytest.approx(whole, rel=1e-6, abs=1e-9), (law, sigma, delta)


def test_the_interval_is_the_bodys_differential_equation():
    """One robot, its command changing every interval: the interval map against the body's
    equation integrated by Runge-Kutta in 1 ms steps, the delayed command applied exactly
    (the delay and the interval are whole numbers of steps)."""
    body, dt = bm.Tracking(5.0, 0.8, 0.05, 1.3), 0.1
    P, g = body.interval(dt)
    w, z, d, k = body.omega, body.zeta, body.delay, body.feedforward
    rng = np.random.default_rng(3)
    cmds = rng.normal(0.0, 1.0, 30)
    y = np.zeros(P.shape[0])
    for v in cmds:
        y = P @ y + g * v
    h, steps = 1e-3, 100  # a step of 1 ms, 100 of them an interval

    def f(s, u):  # (x, x', r_d) under the delayed command u
        return np.array([s[1], w * w * (s[2] - s[0]) + 2 * z * w * (k * u - s[1]), u])

    s = np.zeros(3)
    lag_steps = int(round(d / h))
    for j in range(len(cmds) * steps):
        src = (j - lag_steps) // steps
        u = cmds[src] if src >= 0 else 0.0
        k1 = f(s, u)
        k2 = f(s + h / 2 * k1, u)
        k3 = f(s + h / 2 * k2, u)
        k4 = f(s + h * k3, u)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.allclose(y[:3], s, atol=1e-9)


def test_no_delay_and_a_fast_loop_tend_to_the_integrator():
    """A stiff, critically damped loop with full feed-forward tracks its setpoints closely:
    the law's radii tend to the integrator's."""
    from polyformation.model.stability import mode_radii

    c = formation_modes(5)
    body = bm.Tracking(400.0, 1.0)
    for delta in (0.1, 0.5, 0.9):
        assert np.allclose(bm.mode_radii("paper", c, delta, 0.1, body), mode_radii(c, delta, 1),
                           atol=2e-2)


def test_the_fit_recovers_a_known_body_from_its_step():
    body = bm.Tracking(4.0, 0.7, 0.12, 1.2)
    t = np.arange(0.0, 5.0, 0.02)
    ref = 0.5 * np.minimum(t, 2.5)
    fit, rms = bm.fit_tracking(t, ref, bm.simulate(body, t, ref))
    assert rms < 1e-3
    assert (fit.omega, fit.zeta, fit.delay, fit.feedforward) == pytest.approx(
        (4.0, 0.7, 0.12, 1.2), rel=0.03)


def test_the_fast_law_on_sensed_positions_is_unstable_on_a_crazyflie_at_its_flight_gains():
    """What crazyflow shows (the fast law on sensed positions oscillates at these gains),
    and what a first-order lag with the same peak error does not predict."""
    from polyformation.model import lag
    from polyformation.runtime.flight import CRAZYFLIE_RESPONSE

    c = formation_modes(3)
    body = CRAZYFLIE_RESPONSE.tracking
    assert bm.spectral_radius("fast", c, 0.64, 0.08, body, beta=0.35) > 1.0
    assert lag.lag_spectral_radius("fast", c, 0.64, 0.08, CRAZYFLIE_RESPONSE.lag_s,
                                   beta=0.35) < 1.0
    assert bm.spectral_radius("paper", c, 0.06, 0.2, body) < 1.0  # crazyflie-7's own gains
