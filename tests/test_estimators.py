"""Estimator formulas against direct computations with the assembled matrices."""

import math

import numpy as np
import pytest

from polyformation.model import estimators as E
from polyformation.model.stability import estimation_matrix


def direct_steady_ratio(nprime, alpha, dt, sigma):
    """|v_n'| / |v_n| in the alternating steady state: (I + A)^{-1} b, b = 0.5 at v_n'."""
    A = estimation_matrix(nprime, alpha, dt, sigma)
    b = np.zeros(A.shape[0])
    b[-1] = 0.5
    s = np.linalg.solve(np.eye(A.shape[0]) + A, b)
    return abs(s[-1])


@pytest.mark.parametrize("alpha,dt", [(0.5, 0.01), (0.1, 1.0), (0.3, 0.2), (2.0, 0.1)])
@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_steady_ratio_matches_matrices(alpha, dt, strategy):
    sigma = E.strategy_sigma(strategy)
    for n in range(2, 41):
        direct = direct_steady_ratio(n - 1, alpha, dt, sigma)
        assert math.isclose(E.steady_ratio(n, alpha * dt, strategy), direct, rel_tol=1e-10)


@pytest.mark.parametrize("alpha,dt", [(0.5, 0.01), (0.1, 1.0), (0.3, 0.2)])
@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_formulas_invert_the_exact_steady_ratio(alpha, dt, strategy):
    """Theorem 2 and corrected Theorem 4 give n exactly from the true steady ratio."""
    sigma = E.strategy_sigma(strategy)
    delta = alpha * dt
    checked = 0
    for n in range(1, 41):
        ratio = direct_steady_ratio(n - 1, alpha, dt, sigma) if n > 1 else 0.0
        # Theorem 2's ratio tends to rho_2/2 geometrically in n: where one more robot changes it
        # by less than 1e-9 relative, double precision cannot resolve the count at all
        if n > 1 and (E.steady_ratio(n + 0.5, delta, strategy) - ratio) / ratio < 1e-9:
            assert strategy == "latest"
            continue
        checked += 1
        assert abs(float(E.estimate_count(ratio, delta, strategy)) - n) < 1e-3
    assert checked >= 20


def test_latest_sensitivity_decays_geometrically_two_instant_polynomially():
    """Fig. 5's point: a robot more changes the latest ratio by ~K^n, the two-instant one by
    ~1/n^2."""
    delta = 0.005
    sens = {s: [(E.steady_ratio(n + 1, delta, s) - E.steady_ratio(n, delta, s))
                / E.steady_ratio(n, delta, s) for n in (10, 20, 30, 40)]
            for s in ("latest", "two-instant")}
    lat, two = sens["latest"], sens["two-instant"]
    assert lat[3] / lat[0] < 0.01  # geometric decay
    assert two[3] / two[0] > 0.04  # about (11/41)^2 = 0.072
    assert all(t > l for t, l in zip(two[1:], lat[1:]))


def test_f_recurrence_is_last_entry_of_inverse():
    delta = 0.005
    b = delta / 2
    for d in range(1, 30):
        t = np.eye(d, k=1) + np.eye(d, k=-1)
        M = (1 + b) * np.eye(d) + (1 - b) / 2 * t  # I + A22 - beta A21
        assert math.isclose(E.latest_f(d, delta), np.linalg.inv(M)[-1, -1], rel_tol=1e-12)
    # f(1), f(2) as printed in Theorem 2
    assert math.isclose(E.latest_f(1, delta), 1 / (1 + b))
    assert math.isclose(E.latest_f(2, delta), (1 + b) / ((1 + b) ** 2 - (1 - b) ** 2 / 4))


def test_two_instant_matrix_is_not_the_printed_one():
    """The Schur complement I - A22 - beta A21 has diagonal 1+beta, off-diagonal -(1+beta)/2."""
    alpha, dt, nprime = 0.5, 0.01, 6
    b = alpha * dt / 2
    A = estimation_matrix(nprime, alpha, dt, 2)
    inv = np.linalg.inv(np.eye(A.shape[0]) + A)[-nprime:, -nprime:]
    M = np.linalg.inv(inv)
    assert np.allclose(np.diag(M), 1 + b)
    assert np.allclose(np.diag(M, 1), -(1 + b) / 2)


def test_printed_theorem_4_is_biased():
    delta = 0.005
    ratio = direct_steady_ratio(19, 0.5, 0.01, 2)
    printed = float(E.estimate_count(ratio, delta, "two-instant-as-printed"))
    corrected = float(E.estimate_count(ratio, delta, "two-instant"))
    assert abs(corrected - 20) < 1e-9
    assert abs(printed - 18.2688) < 1e-3  # n' = 17.27 instead of 19
    # and the bias grows with n
    biases = [n - float(E.estimate_count(direct_steady_ratio(n - 1, 0.5, 0.01, 2), delta,
                                         "two-instant-as-printed")) for n in (5, 10, 20, 30)]
    assert all(b2 > b1 > 0 for b1, b2 in zip(biases, biases[1:]))


def test_undefined_ratios_give_nan():
    assert np.isnan(E.estimate_count(1.5, 0.005, "two-instant"))
    r1, r2 = E.latest_roots(0.005)
    assert np.isnan(E.estimate_count((r1 + r2) / 4, 0.005, "latest"))  # fbar < 0
    with pytest.raises(ValueError, match="unknown strategy"):
        E.strategy_sigma("nope")


def test_stop_rule_needs_a_full_window_near_one_integer():
    rule = E.StopRule()
    delta, sigma = 0.005, 1
    w = rule.window(5, delta, sigma)
    nh, run = np.array([-1]), np.array([0])
    for k in range(w - 1):
        nh, run, final = E.stop_update(rule, np.array([5.1]), nh, run, delta, sigma)
        assert not final[0]
    nh, run, final = E.stop_update(rule, np.array([4.9]), nh, run, delta, sigma)
    assert final[0] and nh[0] == 5
    # leaving the band, or a NaN, restarts the count
    for bad in (5.3, np.nan, 6.0):
        nh, run, final = E.stop_update(rule, np.array([bad]), nh, run, delta, sigma)
        assert run[0] <= 1 and not final[0]


def test_stop_window_grows_with_the_slowest_mode():
    rule = E.StopRule()
    assert rule.window(30, 0.005, 2) > 10 * rule.window(10, 0.005, 2)
    # a guess next to an unstable size still gets a finite window from its stable neighbours
    assert rule.window(31, 0.005, 2) < 10**9
    with pytest.raises(ValueError):
        E.StopRule(band=0.6)
