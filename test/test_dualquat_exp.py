"""Exponential, logarithm, power, slerp and Lie difference (eq. 24-25, 43-44, 93, Th. 2-3)."""

import math

import numpy as np
from dualquat_strategies import poses, pure, same_pose, SHAPES
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cdpr_dq.algebra import dualquat as dq

EXAMPLES = settings(max_examples=40, deadline=None)
HALF_PI = 0.5 * math.pi


def _series_exp(theta6: np.ndarray, terms: int = 60) -> np.ndarray:
    """Sum θᵏ/k! (eq. 24) term by term with the dual-quaternion product."""
    theta = dq.from_pure(theta6)
    term = np.broadcast_to(dq.IDENTITY, theta.shape).copy()
    total = term.copy()
    for k in range(1, terms):
        term = dq.multiply(term, theta) / k
        total = total + term
    return total


@st.composite
def principal(draw, shape=None):
    """Draw pure dual quaternions whose rotation part has |a| < π/2 (principal range)."""
    shape = draw(SHAPES) if shape is None else shape
    theta = draw(pure(shape))
    radius = draw(hnp.arrays(float, shape, elements=st.one_of(
        st.sampled_from([0.0, 1e-9, 1e-5, HALF_PI - 1e-6]), st.floats(0.0, HALF_PI - 1e-6))))
    length = np.linalg.norm(theta[..., :3], axis=-1)
    safe = np.where(length > 1e-6, length, 1.0)
    theta[..., :3] *= np.where(length > 1e-6, radius / safe, 0.0)[..., None]
    scale = draw(st.sampled_from([0.0, 1.0, 50.0]))
    theta[..., 3:] *= scale
    return theta


@EXAMPLES
@given(pure(scale=3.0))
def test_theorem2_closed_form_matches_the_power_series_eq24(theta):
    np.testing.assert_allclose(dq.exp(theta), _series_exp(theta), atol=1e-12)


@EXAMPLES
@given(principal())
def test_exp_gives_unit_dual_quaternions_without_nan(theta):
    eta = dq.exp(theta)
    assert np.all(np.isfinite(eta))
    np.testing.assert_allclose(dq.multiply(dq.conjugate(eta), eta),
                               np.broadcast_to(dq.IDENTITY, eta.shape), atol=1e-11)


def test_exp_of_pure_translation_is_eq96_and_near_zero_rotations_are_smooth():
    v = np.array([0.0, 0.0, 0.0, 1.0, -2.0, 3.0])
    np.testing.assert_array_equal(dq.exp(v), dq.from_translation(2.0 * v[3:]))
    np.testing.assert_array_equal(dq.exp(np.stack([v, v])), np.stack([dq.exp(v)] * 2))
    for tiny in (1e-12, 1e-8, 1e-5, 0.09, 0.11):
        theta = np.array([tiny, 0.0, 0.0, 0.3, 0.4, 0.5])
        np.testing.assert_allclose(dq.exp(theta), _series_exp(theta), atol=1e-15)
        np.testing.assert_allclose(dq.exp(theta[None])[0], dq.exp(theta), atol=1e-15)


@EXAMPLES
@given(hnp.arrays(float, (6,), elements=st.floats(-1.0, 1.0)))
def test_eq25_exp_is_the_normalized_first_order_term_up_to_third_order(direction):
    errors = []
    for h in (4e-2, 2e-2, 1e-2):
        theta = h * direction
        errors.append(np.max(np.abs(dq.exp(theta) - dq.normalize(
            dq.IDENTITY + dq.from_pure(theta)))))
    assert errors[2] <= 5.0 * (1e-2 * np.linalg.norm(direction)) ** 3 + 1e-15
    if errors[1] > 1e-13:
        assert errors[1] / errors[2] > 6.0


@EXAMPLES
@given(poses())
def test_exp_of_log_is_the_identity(eta):
    theta = dq.log(eta)
    assert np.all(np.isfinite(theta))
    # Principal value: rotation part at most π/2 (rotation angle at most π).
    assert np.all(np.linalg.norm(theta[..., :3], axis=-1) <= HALF_PI + 1e-12)
    scale = 1.0 + np.max(np.abs(eta))
    assert same_pose(dq.exp(theta), eta) < 1e-10 * scale
    np.testing.assert_allclose(dq.exp(theta), dq.canonical(eta), atol=1e-10 * scale)


@EXAMPLES
@given(principal())
def test_log_of_exp_is_the_identity_on_the_principal_range(theta):
    scale = 1.0 + np.max(np.abs(theta))
    np.testing.assert_allclose(dq.log(dq.exp(theta)), theta, atol=1e-9 * scale)


def test_log_special_cases_are_nan_free():
    half_turn = dq.from_quaternion_translation([0.0, 0.0, 1.0, 0.0], [1.0, 2.0, 3.0])
    cases = np.stack([dq.IDENTITY, -dq.IDENTITY, dq.from_translation([100.0, -5.0, 0.0]),
                      half_turn, -half_turn])
    theta = dq.log(cases)
    assert np.all(np.isfinite(theta))
    np.testing.assert_array_equal(theta[0], np.zeros(6))
    np.testing.assert_array_equal(theta[1], np.zeros(6))
    np.testing.assert_allclose(theta[2], [0, 0, 0, 50.0, -2.5, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.abs(theta[3, :3]), [0.0, HALF_PI, 0.0], atol=1e-15)
    assert same_pose(dq.exp(theta), cases) < 1e-14
    for row, eta in zip(theta, cases):
        np.testing.assert_allclose(dq.log(eta), row, atol=1e-15)


def test_log_by_theorem3_formula_eq99():
    # η = c + s a + ε(x + y1 a + y2 b) with orthonormal a, b; eq. 99 gives log(η).
    a = np.array([0.0, 0.6, 0.8])
    b = np.array([1.0, 0.0, 0.0])
    t = 1.1
    c, s = math.cos(t), math.sin(t)
    y2 = 0.7
    x, y1 = 0.3 * s, -0.3 * c
    eta = np.concatenate([[c], s * a, [x], y1 * a + y2 * b])
    expected = np.concatenate([t * a, (c * y1 - s * x) * a + t * y2 / s * b])
    np.testing.assert_allclose(dq.log(eta), expected, atol=1e-14)


@EXAMPLES
@given(st.data())
def test_power_composes_like_real_powers(data):
    eta = data.draw(poses())
    s = data.draw(st.floats(-2.0, 2.0))
    u = data.draw(st.floats(-2.0, 2.0))
    tol = 1e-9 * (1.0 + np.max(np.abs(eta)))
    assert same_pose(dq.power(eta, 1.0), eta) < tol
    assert same_pose(dq.power(eta, 2.0), dq.multiply(eta, eta)) < tol
    np.testing.assert_allclose(dq.power(eta, 0.0), np.broadcast_to(dq.IDENTITY, eta.shape))
    assert same_pose(dq.multiply(dq.power(eta, s), dq.power(eta, u)),
                     dq.power(eta, s + u)) < 10 * tol


@EXAMPLES
@given(st.data())
def test_slerp_hits_both_ends_and_has_constant_twist(data):
    shape = data.draw(SHAPES)
    a, b = data.draw(poses(shape)), data.draw(poses(shape))
    scale = 1.0 + max(np.max(np.abs(a)), np.max(np.abs(b)))
    np.testing.assert_allclose(dq.slerp(a, b, 0.0), a, atol=1e-12 * scale)
    assert same_pose(dq.slerp(a, b, 1.0), b) < 1e-9 * scale
    # When ā b has w ≥ 0 no sign flip is needed and the end is b itself.
    direct = dq.multiply(dq.conjugate(a), b)[..., 0] >= 0.0
    end = dq.slerp(a, b, 1.0)
    np.testing.assert_allclose(end[direct], b[direct], atol=1e-9 * scale)
    # Twist η⁻¹ η̇ by central differences: the same at every t, equal to log(ā b).
    expected = dq.log(dq.multiply(dq.conjugate(a), b))
    h = 1e-5
    for t in (0.1, 0.5, 0.9):
        deriv = (dq.slerp(a, b, t + h) - dq.slerp(a, b, t - h)) / (2 * h)
        twist = dq.multiply(dq.conjugate(dq.slerp(a, b, t)), deriv)
        np.testing.assert_allclose(dq.to_pure(twist), expected, atol=1e-7 * scale ** 2)
        np.testing.assert_allclose(twist[..., [0, 4]], 0.0, atol=1e-7 * scale ** 2)


@EXAMPLES
@given(st.data())
def test_eq43_lie_difference_is_im_of_conjugate_product(data):
    shape = data.draw(SHAPES)
    eta, eta_r = data.draw(poses(shape)), data.draw(poses(shape))
    diff = dq.lie_difference(eta, eta_r)
    half = 0.5 * (dq.multiply(dq.conjugate(eta_r), eta) - dq.multiply(dq.conjugate(eta), eta_r))
    np.testing.assert_allclose(half[..., [0, 4]], 0.0, atol=1e-11)
    np.testing.assert_allclose(diff, dq.to_pure(half), atol=1e-11)
    np.testing.assert_allclose(dq.lie_difference(eta, eta), 0.0, atol=1e-11)
    np.testing.assert_allclose(dq.lie_difference(eta_r, eta), -diff, atol=1e-11)


@EXAMPLES
@given(st.data())
def test_eq44_lie_difference_of_perturbations_is_first_order(data):
    shape = data.draw(SHAPES)
    eta = data.draw(poses(shape))
    d1, d2 = data.draw(pure(shape)), data.draw(pure(shape))
    errors = []
    tol = 1e-12 * (1 + np.max(np.abs(eta))) ** 2
    for h in (1e-2, 5e-3):
        one = dq.IDENTITY + dq.from_pure(h * d1)
        two = dq.IDENTITY + dq.from_pure(h * d2)
        left = dq.lie_difference(dq.multiply(eta, one), dq.multiply(eta, two))
        # The first equality of eq. 44 holds exactly for unit η.
        np.testing.assert_allclose(left, dq.lie_difference(one, two), atol=tol)
        errors.append(np.max(np.abs(left - h * (d1 - d2)), initial=0.0))
    assert errors[0] <= 2.0 * (1e-2) ** 2 * 6
    assert errors[1] <= errors[0] / 3.0 + tol


@EXAMPLES
@given(st.data())
def test_eq115_cross_is_half_the_commutator(data):
    shape = data.draw(SHAPES)
    alpha, beta = data.draw(pure(shape)), data.draw(pure(shape))
    x, y = dq.from_pure(alpha), dq.from_pure(beta)
    commutator = 0.5 * (dq.multiply(x, y) - dq.multiply(y, x))
    np.testing.assert_allclose(commutator[..., [0, 4]], 0.0, atol=1e-14)
    np.testing.assert_allclose(dq.cross(alpha, beta), dq.to_pure(commutator), atol=1e-14)


@EXAMPLES
@given(st.data())
def test_eq116_to_118_adjoint_products(data):
    shape = data.draw(SHAPES)
    alpha, beta, gamma = (data.draw(pure(shape)) for _ in range(3))
    lhs = dq.dot(dq.cross(alpha, beta), gamma)
    np.testing.assert_allclose(lhs, dq.dot(alpha, dq.ltimes(gamma, beta)), atol=1e-14)
    np.testing.assert_allclose(lhs, dq.dot(beta, dq.rtimes(alpha, gamma)), atol=1e-14)
    np.testing.assert_allclose(dq.rtimes(alpha, beta), -dq.ltimes(beta, alpha), atol=0)


@EXAMPLES
@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
       st.floats(-2.0, 2.0), st.floats(0.0, 2.0 * math.pi))
def test_theorem2_screw_motion_eq95(w, v1, v2, t, turn):
    # Orthonormal a, b; exp(½wta + ε(½v1ta + ½v2tb)) per eq. 95 and its translation.
    a = np.array([math.cos(turn), math.sin(turn), 0.0])
    b = np.array([-math.sin(turn), math.cos(turn), 0.0])
    theta = np.concatenate([0.5 * w * t * a, 0.5 * v1 * t * a + 0.5 * v2 * t * b])
    eta = dq.exp(theta)
    half = 0.5 * w * t
    rot = np.concatenate([[math.cos(half)], math.sin(half) * a])
    if abs(w) > 1e-3:
        expected = dq.multiply(np.concatenate([rot, np.zeros(4)]),
                               np.concatenate([[1.0, 0, 0, 0, 0], 0.5 * v1 * t * a]))
        expected[5:] += v2 / w * math.sin(half) * b
        np.testing.assert_allclose(eta, expected, atol=1e-12)
        shift = v1 * t * a + v2 / w * (math.sin(w * t) * b
                                       + (1.0 - math.cos(w * t)) * np.cross(a, b))
        np.testing.assert_allclose(dq.translation(eta), shift, atol=1e-11)
    if w == 0.0:
        # Eq. 96: no rotation, straight-line translation by v t.
        np.testing.assert_allclose(eta, dq.from_translation((v1 * a + v2 * b) * t), atol=1e-15)


@EXAMPLES
@given(st.data())
def test_eq93_both_forms_of_slerp_agree(data):
    shape = data.draw(SHAPES)
    a, b = data.draw(poses(shape)), data.draw(poses(shape))
    t = data.draw(st.floats(0.0, 1.0))
    right = dq.multiply(dq.exp(t * dq.log(dq.multiply(b, dq.conjugate(a)))), a)
    scale = 1.0 + max(np.max(np.abs(a)), np.max(np.abs(b)))
    np.testing.assert_allclose(dq.slerp(a, b, t), right, atol=1e-9 * scale ** 2)


def test_large_batches_go_through_blocks_with_the_same_results():
    # More poses than one block (4096), with a remainder block, against single-pose calls.
    rng = np.random.default_rng(3)
    theta = rng.normal(size=(4100, 6))
    theta[:50, :3] *= 1e-9
    eta = dq.exp(theta)
    scaled = eta * rng.uniform(0.5, 2.0, size=(4100, 1))
    logs, units = dq.log(eta), dq.normalize(scaled)
    for n in (0, 10, 4095, 4096, 4099):
        np.testing.assert_allclose(eta[n], dq.exp(theta[n]), atol=1e-15)
        np.testing.assert_allclose(logs[n], dq.log(eta[n]), atol=1e-14)
        np.testing.assert_allclose(units[n], dq.normalize(scaled[n]), atol=1e-15)
    grid = dq.exp(theta.reshape(2, 2050, 6))
    np.testing.assert_array_equal(grid.reshape(4100, 8), eta)
