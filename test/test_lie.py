"""Lie derivatives: analytic (eq. 53, 72, 75) against numerical ones, eq. 56, 59 and 73."""

import numpy as np
import pytest
from dualquat_strategies import poses, pure, SHAPES
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.algebra import lie

EXAMPLES = settings(max_examples=25, deadline=None)
MATRICES = hnp.arrays(float, (8, 8), elements=st.floats(-1.0, 1.0, allow_subnormal=False))
VECTORS8 = hnp.arrays(float, (8,), elements=st.floats(-1.0, 1.0, allow_subnormal=False))


class _Cubic:
    """g(η) = (c·η)(ηᵀAη) + b·η with its gradient and Hessian written out by hand."""

    def __init__(self, a, b, c):
        self.a = 0.5 * (a + a.T)
        self.b, self.c = b, c

    def __call__(self, eta):
        quad = np.einsum('...i,ij,...j->...', eta, self.a, eta)
        return (eta @ self.c) * quad + eta @ self.b

    def gradient(self, eta):
        quad = np.einsum('...i,ij,...j->...', eta, self.a, eta)
        a_eta = eta @ self.a
        return self.c * quad[..., None] + 2.0 * (eta @ self.c)[..., None] * a_eta + self.b

    def hessian(self, eta):
        a_eta = eta @ self.a
        outer = a_eta[..., :, None] * self.c + self.c[:, None] * a_eta[..., None, :]
        return 2.0 * outer + 2.0 * (eta @ self.c)[..., None, None] * self.a


@st.composite
def cubics(draw):
    """Draw a cubic polynomial of the 8 components."""
    return _Cubic(draw(MATRICES), draw(VECTORS8), draw(VECTORS8))


def _moderate_poses(shape=None):
    # Translations of 100 m make cubic values of order 1e6: fine for identities, too large
    # for finite differences at a fixed absolute tolerance.
    return poses(shape).filter(lambda eta: np.max(np.abs(eta)) < 2.0)


@EXAMPLES
@given(cubics(), _moderate_poses())
def test_eq53_full_derivative_from_gradient_matches_numeric(g, eta):
    analytic = lie.full_from_gradient(g.gradient(eta), eta)
    np.testing.assert_allclose(analytic, lie.full_numeric(g, eta), atol=1e-7)
    assert analytic.shape == eta.shape[:-1] + (6,)


@EXAMPLES
@given(cubics(), _moderate_poses(shape=()), pure(shape=()))
def test_eq51_eq56_directional_derivative_is_theta_dot_full(g, eta, theta):
    full = lie.full_from_gradient(g.gradient(eta), eta)
    np.testing.assert_allclose(lie.directional(g, eta, theta), theta @ full, atol=1e-7)
    np.testing.assert_allclose(lie.directional_from_gradient(g.gradient(eta), eta, theta),
                               theta @ full, atol=1e-12)
    for i in range(6):
        np.testing.assert_allclose(lie.partial(g, eta, i), full[i], atol=1e-7)


@EXAMPLES
@given(cubics(), cubics(), _moderate_poses())
def test_vector_valued_functions_give_one_row_per_component(g1, g2, eta):
    def g(x):
        return np.stack([g1(x), g2(x)], -1)

    grad = np.stack([g1.gradient(eta), g2.gradient(eta)], -2)
    hess = np.stack([g1.hessian(eta), g2.hessian(eta)], -3)
    full = lie.full_from_gradient(grad, eta)
    assert full.shape == eta.shape[:-1] + (2, 6)
    np.testing.assert_allclose(full, lie.full_numeric(g, eta), atol=1e-7)
    np.testing.assert_allclose(full[..., 1, :], lie.full_from_gradient(g2.gradient(eta), eta),
                               atol=1e-13)
    second = lie.second_from_hessian(hess, grad, eta)
    assert second.shape == eta.shape[:-1] + (2, 6, 6)
    np.testing.assert_allclose(second[..., 0, :, :], lie.second_from_hessian(
        g1.hessian(eta), g1.gradient(eta), eta), atol=1e-13)


@EXAMPLES
@given(cubics(), _moderate_poses())
def test_eq72_second_derivative_from_hessian_matches_numeric(g, eta):
    analytic = lie.second_from_hessian(g.hessian(eta), g.gradient(eta), eta)
    assert analytic.shape == eta.shape[:-1] + (6, 6)
    np.testing.assert_allclose(analytic, lie.second_numeric(g, eta), atol=1e-5)


@EXAMPLES
@given(cubics(), _moderate_poses())
def test_eq73_commutator_of_second_derivatives(g, eta):
    second = lie.second_from_hessian(g.hessian(eta), g.gradient(eta), eta)
    full = lie.full_from_gradient(g.gradient(eta), eta)
    eye = np.eye(6)
    # θψ − ψθ = 2 (θ × ψ) (eq. 115), so L_[θ,ψ] g = 2 (θ × ψ)·Lg.
    commutators = 2.0 * dq.cross(eye[:, None, :], eye[None, :, :])
    expected = np.einsum('ijk,...k->...ij', commutators, full)
    np.testing.assert_allclose(second - np.swapaxes(second, -1, -2), expected, atol=1e-11)


@EXAMPLES
@given(cubics(), _moderate_poses(shape=()))
def test_eq75_symmetric_hessian_is_that_of_g_after_normalization(g, eta):
    hessian = lie.hessian_from_second(lie.second_from_hessian(g.hessian(eta), g.gradient(eta),
                                                              eta))
    np.testing.assert_allclose(hessian, hessian.T, atol=0)

    def g_tilde(theta):
        return g(dq.normalize(dq.multiply(eta, dq.IDENTITY + dq.from_pure(theta))))

    h = 1e-4
    eye = np.eye(6)
    numeric = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            numeric[i, j] = (g_tilde(h * (eye[i] + eye[j])) - g_tilde(h * (eye[i] - eye[j]))
                             - g_tilde(h * (eye[j] - eye[i])) + g_tilde(-h * (eye[i] + eye[j]))
                             ) / (4 * h * h)
    np.testing.assert_allclose(hessian, numeric, atol=1e-5)


@EXAMPLES
@given(st.data())
def test_eq59_cable_length_derivative_is_the_jacobian_row(data):
    # ℓ(η) = |s − a| for the body point r: ℓ̇ = u·R(v + w × r) with u = (s − a)/ℓ, so with
    # φ = ½w + ½εv (eq. 32) the full Lie derivative is (2 r × Rᵀu, 2 Rᵀu).
    shape = data.draw(SHAPES)
    eta = data.draw(poses(shape))
    r = data.draw(hnp.arrays(float, (3,), elements=st.floats(-1.0, 1.0)))
    anchor = np.array([5.0, -4.0, 3.0])

    def length(x):
        return np.linalg.norm(dq.transform_points(x, r) - anchor, axis=-1)

    s = dq.transform_points(eta, r)
    u_body = dq.rotate(dq.quaternion_conjugate(dq.rotation(eta)),
                       (s - anchor) / np.linalg.norm(s - anchor, axis=-1, keepdims=True))
    expected = np.concatenate([2.0 * np.cross(r, u_body), 2.0 * u_body], -1)
    np.testing.assert_allclose(lie.full_numeric(length, eta), expected, atol=1e-8)


def test_bad_arguments_are_named():
    g = _Cubic(np.eye(8), np.zeros(8), np.ones(8))
    with pytest.raises(ValueError, match='theta must have shape'):
        lie.directional(g, dq.IDENTITY, np.zeros(8))
    with pytest.raises(ValueError, match='i must be in 0..5'):
        lie.partial(g, dq.IDENTITY, 6)
    with pytest.raises(ValueError, match='g must map poses'):
        lie.full_numeric(lambda x: np.zeros(3), dq.IDENTITY)
    with pytest.raises(ValueError, match='second must have shape'):
        lie.hessian_from_second(np.zeros((8, 8)))
