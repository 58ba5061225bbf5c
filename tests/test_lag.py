"""The formation laws on a lagging body (``model.lag``): the per-mode radii against the
eigenvalues of the assembled chain matrices, the exact discretization against the body's own
differential equation integrated finely, and the integrator as the lag's limit."""

import numpy as np
import pytest

from polyformation.model import lag
from polyformation.model.stability import (fast_formation_matrix, fast_mode_radii,
                                           formation_matrix, formation_modes, mode_radii)


@pytest.mark.parametrize("n", [1, 2, 5, 20])
@pytest.mark.parametrize("tau", [0.0, 0.02, 0.1, 0.3])
def test_the_modes_are_the_eigenvalues_of_the_lagged_chain(n, tau):
    dt, c = 0.05, formation_modes(n)
    rng = np.random.default_rng(n)
    for _ in range(5):
        delta, beta = float(rng.uniform(0.01, 1.5)), float(rng.uniform(0.0, 0.95))
        for law, sigma, M, cmd in (
                ("paper", 1, formation_matrix(n, delta / dt, dt, 1), 1),
                ("paper", 2, formation_matrix(n, delta / dt, dt, 2), 2),
                ("fast", 1, fast_formation_matrix(n, delta / dt, dt, beta), 1)):
            whole = np.abs(np.linalg.eigvals(lag.lagged_matrix(M, n, dt, tau, cmd))).max()
            modes = lag.lag_spectral_radius(law, c, delta, dt, tau, beta=beta, sigma=sigma)
            assert modes == pytest.approx(whole, rel=1e-7, abs=1e-9), (law, sigma, delta)


def test_without_lag_the_modes_are_the_integrators():
    c = formation_modes(12)
    for delta in (0.1, 0.6, 0.99):
        assert np.allclose(lag.lag_mode_radii("paper", c, delta, 0.05, 0.0),
                           mode_radii(c, delta, 1))
        assert np.allclose(lag.lag_mode_radii("paper", c, delta, 0.05, 0.0, sigma=2),
                           mode_radii(c, delta, 2), atol=1e-6)  # (a triple root at 0)
        assert np.allclose(lag.lag_mode_radii("fast", c, delta, 0.05, 0.0, beta=0.7),
                           fast_mode_radii(c, delta, 0.7))


def test_the_discretization_is_the_bodys_differential_equation():
    """A chain under the fast law, each body's ``dw/dt = (v - w) / tau`` integrated by
    Runge-Kutta in 200 substeps an interval, the law acting at the instants: the same
    trajectory as the lagged matrix."""
    n, dt, tau = 6, 0.05, 0.08
    delta, beta = 0.08, 0.5
    M = lag.lagged_matrix(fast_formation_matrix(n, delta / dt, dt, beta), n, dt, tau)
    rng = np.random.default_rng(1)
    x = rng.normal(0, 1, 3 * n)  # (q, v, w)
    q, v, w = x[:n].copy(), x[n:2 * n].copy(), x[2 * n:].copy()
    sub = 200
    h = dt / sub
    law = fast_formation_matrix(n, delta / dt, dt, beta)[n:, :]  # v(k+1) from (q, v)

    def f(q, w, v):  # dq/dt = w, dw/dt = (v - w) / tau
        return w, (v - w) / tau

    for _ in range(40):
        x = M @ x
        v_next = law @ np.concatenate([q, v])
        for _ in range(sub):  # the body under the held command: classical Runge-Kutta
            k1 = f(q, w, v)
            k2 = f(q + h / 2 * k1[0], w + h / 2 * k1[1], v)
            k3 = f(q + h / 2 * k2[0], w + h / 2 * k2[1], v)
            k4 = f(q + h * k3[0], w + h * k3[1], v)
            q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            w = w + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        v = v_next
        assert np.allclose(np.concatenate([q, v, w]), x, rtol=1e-9, atol=1e-9)


def test_the_fast_law_loses_most_of_its_gain_margin_to_a_lag_and_the_paper_law_less():
    c, dt = formation_modes(20), 0.05
    fast0 = lag.max_stable_delta("fast", c, dt, 0.0, beta=0.85)
    fast1 = lag.max_stable_delta("fast", c, dt, 0.1, beta=0.85)
    paper0 = lag.max_stable_delta("paper", c, dt, 0.0)
    paper1 = lag.max_stable_delta("paper", c, dt, 0.1)
    assert fast0 == pytest.approx(2 * 1.85 / (1 - c.min()), rel=1e-6)  # Jury, no lag
    assert fast0 / fast1 > 20 and paper0 / paper1 < 4
    # the boundary is where a mode's radius reaches 1
    assert lag.lag_spectral_radius("fast", c, fast1 * 0.999, dt, 0.1, beta=0.85) < 1
    assert lag.lag_spectral_radius("fast", c, fast1 * 1.001, dt, 0.1, beta=0.85) > 1
