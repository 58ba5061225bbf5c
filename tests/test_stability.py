"""Closed-form spectra against numpy.linalg.eigvals of the assembled matrices."""

import numpy as np
import pytest
from conftest import chains_ring

from polyformation.model import stability as S
from polyformation.model.analysis import check_ring, stability_report

PARAMS = [(0.5, 0.01), (0.5, 0.05), (0.1, 1.0), (0.3, 0.2), (1.0, 0.5), (0.05, 0.05)]


def eig_radius(M):
    return float(np.abs(np.linalg.eigvals(M)).max())


@pytest.mark.parametrize("sigma", [1, 2])
@pytest.mark.parametrize("alpha,dt", PARAMS)
def test_estimation_spectral_radius_equals_eigvals(sigma, alpha, dt):
    for nprime in list(range(1, 25)) + [31, 40]:
        exact = S.estimation_spectral_radius(nprime, alpha * dt, sigma)
        assert abs(exact - eig_radius(S.estimation_matrix(nprime, alpha, dt, sigma))) < 1e-10


@pytest.mark.parametrize("sigma", [1, 2])
@pytest.mark.parametrize("alpha,dt", PARAMS)
def test_formation_spectral_radius_equals_eigvals(sigma, alpha, dt):
    for n in list(range(1, 25)) + [33, 40]:
        exact = S.formation_spectral_radius(n, alpha * dt, sigma)
        assert abs(exact - eig_radius(S.formation_matrix(n, alpha, dt, sigma))) < 1e-10


@pytest.mark.parametrize("sigma,alpha,dt", [(1, 0.5, 0.05), (2, 0.5, 0.01), (2, 0.3, 0.2),
                                            (1, 0.1, 1.0)])
def test_ring_spectrum_is_the_union_of_chain_spectra(sigma, alpha, dt):
    """The ring is a cascade: its radius is the largest chain radius (anchor excluded)."""
    # Distinct chain sizes: no eigenvalue repeats across blocks, eigvals is accurate.
    # Equal sizes repeat each chain's eigenvalues down the cascade (Jordan-like blocks, where
    # eigvals itself is only accurate to about eps**(1/m)), hence the looser tolerance there.
    cases = [([2, 3, 2], 1e-10), ([1, 5, 9, 2], 1e-10), ([7, 1, 12, 3], 1e-10),
             ([4, 11, 6, 17, 9], 1e-10), ([20] * 6, 1e-4), ([7, 1, 1, 12, 3], 1e-6)]
    for sizes, tol in cases:
        ring = chains_ring(sizes)
        M = S.ring_formation_matrix(ring.n, ring.vertices, alpha, dt, sigma)
        checks = check_ring(ring, estimation_sigma=None, estimation_delta=None,
                            formation_sigma=sigma, formation_delta=alpha * dt)
        assert abs(eig_radius(M) - max(c.spectral_radius for c in checks)) < tol, sizes


def test_ring_matrix_anchor_position_does_not_matter():
    a = S.ring_formation_matrix(30, [3, 7, 20], 0.5, 0.05, 1)
    b = S.ring_formation_matrix(30, [0, 4, 17], 0.5, 0.05, 1)
    assert abs(eig_radius(a) - eig_radius(b)) < 1e-12


@pytest.mark.parametrize("kind", ["estimation", "formation"])
@pytest.mark.parametrize("size", [1, 2, 3, 5, 10, 20, 31, 50])
def test_max_stable_delta_is_the_exact_edge(kind, size):
    for sigma in (1, 2):
        if kind == "estimation":
            c = S.path_modes(size)
            build = lambda d: S.estimation_matrix(size, 1.0, d, sigma)  # noqa: E731
        else:
            c = S.formation_modes(size)
            build = lambda d: S.formation_matrix(size, 1.0, d, sigma)  # noqa: E731
        edge = S.max_stable_delta(c, sigma)
        assert eig_radius(build(edge * (1 - 1e-6))) < 1.0
        assert eig_radius(build(edge * (1 + 1e-6))) > 1.0


def test_sigma2_estimation_limit_at_the_papers_delta():
    """At alpha*dt = 0.005, sigma = 2 is stable up to n' = 30 and unstable from n' = 31."""
    assert S.estimation_spectral_radius(30, 0.005, 2) < 1
    assert S.estimation_spectral_radius(31, 0.005, 2) > 1
    assert eig_radius(S.estimation_matrix(31, 0.5, 0.01, 2)) > 1


def test_formation_sigma2_chain_of_20_limit():
    edge = S.max_stable_delta(S.formation_modes(20), 2)
    assert abs(edge - (1 - np.cos(np.pi / 40))) < 1e-15
    assert 0.003 < edge < 0.0031


@pytest.mark.parametrize("nprime", [1, 2, 5, 19, 40, 100])
def test_paper_bounds_are_sufficient_and_conservative(nprime):
    for sigma in (1, 2):
        bound = S.paper_bound(nprime, sigma)
        assert eig_radius(S.estimation_matrix(nprime, 1.0, 0.999 * bound, sigma)) < 1
        assert bound < S.max_stable_delta(S.path_modes(nprime), sigma)
    # Theorem 1 is about pi^2 / (2 (n'+1)^2) while the exact limit is 1
    if nprime >= 19:
        assert S.paper_bound(nprime, 1) < 0.02


@pytest.mark.parametrize("sigma,size", [(1, 5), (1, 20), (2, 5), (2, 20), (2, 40)])
def test_best_delta_is_a_minimum(sigma, size):
    c = S.path_modes(size)
    d, r = S.best_delta(c, sigma)
    assert abs(S.spectral_radius(c, d, sigma) - r) < 1e-15
    grid = np.linspace(0, S.max_stable_delta(c, sigma), 400)[1:-1]
    assert r <= min(S.spectral_radius(c, g, sigma) for g in grid) + 1e-12
    for eps in (1e-4, 1e-3):
        assert r <= S.spectral_radius(c, d * (1 + eps), sigma) + 1e-12
        assert r <= S.spectral_radius(c, d * (1 - eps), sigma) + 1e-12


def test_predicted_steps_and_report():
    assert S.predicted_steps(1.0, 1e-3) is None
    assert S.predicted_steps(0.9, 0.9**10) == 10
    rep = stability_report("estimation", 20, 0.5, 0.01, sigma=2)
    # the paper's own parameters break its Theorem 3 bound for a 20-robot chain, yet are stable
    assert rep.stable and not rep.paper_bound_holds
    assert rep.max_stable_delta == pytest.approx(1 - np.cos(np.pi / 20))
    assert rep.predicted_steps > 0
    rep = stability_report("estimation", 33, 0.5, 0.01, sigma=2)
    assert not rep.stable and rep.predicted_steps is None
    d = rep.to_dict()
    assert set(d) >= {"spectral_radius", "stable", "paper_bound", "paper_bound_holds",
                      "max_stable_delta", "best_delta", "best_spectral_radius"}
