import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from polyformation.model import laws

vec = arrays(np.float64, 2, elements=st.floats(-1e3, 1e3))


def rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@settings(max_examples=200, deadline=None)
@given(vec, vec, vec, vec, vec, st.floats(0.01, 2.0), st.floats(-np.pi, np.pi))
def test_midpoint_law_is_rotation_equivariant(q, qp, qn, vp, vn, alpha, theta):
    """Remark 1: the non-vertex law in a rotated (local) frame gives the rotated velocity."""
    R = rot(theta)
    out = laws.midpoint_law(q, qp, qn, vp, vn, alpha)
    out_rot = laws.midpoint_law(R @ q, R @ qp, R @ qn, R @ vp, R @ vn, alpha)
    np.testing.assert_allclose(out_rot, R @ out, atol=1e-9 * (1 + np.abs(out).max()))


@settings(max_examples=100, deadline=None)
@given(vec, vec, vec, vec, vec, st.floats(0.01, 2.0))
def test_midpoint_law_is_translation_invariant(q, qp, qn, vp, vn, alpha):
    shift = np.array([12.5, -3.0])
    a = laws.midpoint_law(q, qp, qn, vp, vn, alpha)
    b = laws.midpoint_law(q + shift, qp + shift, qn + shift, vp, vn, alpha)
    np.testing.assert_allclose(a, b, atol=1e-9 * (1 + np.abs(q).max()))


def test_midpoint_law_formula():
    q, qp, qn = np.array([1.0, 1.0]), np.array([0.0, 0.0]), np.array([4.0, 0.0])
    vp, vn = np.array([1.0, 2.0]), np.array([3.0, -2.0])
    # alpha/2 (qn + qp - 2q) + (vn + vp)/2 = 0.25*(2, -2) + (2, 0)
    np.testing.assert_allclose(laws.midpoint_law(q, qp, qn, vp, vn, 0.5), [2.5, -0.5])


def test_vertex_law_reaches_offset():
    q_prev = np.array([2.0, 1.0])
    l_star = np.array([0.5, -1.0])
    # at q = q_prev - l* with a still predecessor, the vertex robot does not move
    np.testing.assert_allclose(laws.vertex_law(q_prev - l_star, q_prev, np.zeros(2), l_star, 0.3),
                               [0.0, 0.0])
    np.testing.assert_allclose(laws.vertex_law(np.zeros(2), q_prev, np.array([1.0, 0.0]), l_star,
                                               0.5), [1.75, 1.0])


def test_laws_work_on_batches():
    q = np.random.default_rng(0).normal(size=(3, 5, 2))
    out = laws.midpoint_law(q, np.roll(q, 1, 1), np.roll(q, -1, 1), q * 0, q * 0, 0.5)
    assert out.shape == (3, 5, 2)
    np.testing.assert_allclose(out[1, 2], laws.midpoint_law(q[1, 2], q[1, 1], q[1, 3],
                                                            np.zeros(2), np.zeros(2), 0.5))


def test_excitation_alternates_and_ratio():
    v = np.array([0.6, 0.8])
    assert np.allclose(laws.excitation_law(laws.excitation_law(v)), v)
    assert np.isclose(laws.velocity_ratio(np.array([3.0, 4.0]), v), 5.0)
    assert np.allclose(laws.move(np.zeros(2), v, 0.5), [0.3, 0.4])
