"""Products, conjugations, norms, normalization, poses and matrices (paper eq. 8-23, 48)."""

import math

import numpy as np
import pytest
from dualquat_strategies import general, poses, quaternions, same_pose, SHAPES, translations
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cdpr_dq.algebra import dualquat as dq

EXAMPLES = settings(max_examples=40, deadline=None)


def _dual_mul(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Product of dual numbers stored as (..., 2) arrays."""
    return np.stack([x[..., 0] * y[..., 0], x[..., 0] * y[..., 1] + x[..., 1] * y[..., 0]], -1)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """4×4 matrix L(q) of left multiplication q·p, written from i² = j² = k² = ijk = −1."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _printed_eq15(eta: np.ndarray) -> np.ndarray:
    """Normalize as printed in the paper (eq. 15), to show that the printed form is wrong."""
    q, b = eta[..., :4], eta[..., 4:]
    qq = np.sum(q * q, -1, keepdims=True)
    return np.concatenate([q / np.sqrt(qq), b - np.sum(b * q, -1, keepdims=True) * q / qq], -1)


@EXAMPLES
@given(st.data())
def test_multiply_matches_basis_multiplication_table(data):
    a = data.draw(general(shape=()))
    b = data.draw(general(shape=()))
    # a b = A1 A2 + ε(A1 B2 + B1 A2), with quaternion products from the 4×4 matrix form.
    real = _quat_matrix(a[:4]) @ b[:4]
    dual = _quat_matrix(a[:4]) @ b[4:] + _quat_matrix(a[4:]) @ b[:4]
    np.testing.assert_allclose(dq.multiply(a, b), np.concatenate([real, dual]), atol=1e-12)
    np.testing.assert_allclose(dq.quaternion_multiply(a[:4], b[:4]), real, atol=1e-12)


def test_multiply_of_basis_elements():
    i, j, k = (np.eye(8)[n] for n in (1, 2, 3))
    eps = np.eye(8)[4]
    np.testing.assert_array_equal(dq.multiply(i, j), k)
    np.testing.assert_array_equal(dq.multiply(j, i), -k)
    np.testing.assert_array_equal(dq.multiply(dq.multiply(i, j), k), -dq.IDENTITY)
    np.testing.assert_array_equal(dq.multiply(eps, eps), np.zeros(8))
    np.testing.assert_array_equal(dq.multiply(eps, i), np.eye(8)[5])


@EXAMPLES
@given(SHAPES.flatmap(lambda s: st.tuples(general(shape=s), general(shape=s),
                                          general(shape=s))))
def test_multiply_is_associative_and_batch_matches_single(abc):
    a, b, c = abc
    left = dq.multiply(dq.multiply(a, b), c)
    np.testing.assert_allclose(left, dq.multiply(a, dq.multiply(b, c)), atol=1e-12)
    flat = dq.multiply(a, b).reshape(-1, 8)
    for row, (x, y) in zip(flat, zip(a.reshape(-1, 8), b.reshape(-1, 8))):
        np.testing.assert_allclose(row, dq.multiply(x, y), atol=1e-15)


def test_multiply_broadcasts_and_blocks_large_batches():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(5003, 8))
    b = rng.normal(size=(8,))
    big = dq.multiply(a, b)
    assert big.shape == (5003, 8)
    for n in (0, 4095, 4096, 5002):
        np.testing.assert_allclose(big[n], dq.multiply(a[n], b), atol=1e-15)
    grid = dq.multiply(a[:3, None, :], a[None, :4, :])
    assert grid.shape == (3, 4, 8)
    np.testing.assert_allclose(grid[2, 3], dq.multiply(a[2], a[3]), atol=1e-15)


@EXAMPLES
@given(SHAPES.flatmap(lambda s: st.tuples(general(shape=s), general(shape=s))))
def test_eq8_conjugate_reverses_products(ab):
    a, b = ab
    np.testing.assert_allclose(dq.conjugate(dq.multiply(a, b)),
                               dq.multiply(dq.conjugate(b), dq.conjugate(a)), atol=1e-12)


@EXAMPLES
@given(general())
def test_conjugations_are_involutions_with_the_right_signs(eta):
    np.testing.assert_array_equal(dq.conjugate(dq.conjugate(eta)), eta)
    np.testing.assert_array_equal(dq.dual_conjugate(dq.dual_conjugate(eta)), eta)
    np.testing.assert_array_equal(dq.conjugate(eta)[..., [0, 4]], eta[..., [0, 4]])
    np.testing.assert_array_equal(dq.dual_conjugate(eta)[..., 4:], -eta[..., 4:])


@EXAMPLES
@given(poses())
def test_eq9_equals_eq10_on_unit_dual_quaternions(eta):
    np.testing.assert_allclose(dq.inverse(eta), dq.unit_inverse(eta), atol=1e-12)
    np.testing.assert_allclose(dq.multiply(eta, dq.conjugate(eta)),
                               np.broadcast_to(dq.IDENTITY, eta.shape), atol=1e-12)


@EXAMPLES
@given(general())
def test_eq9_inverse_of_general_dual_quaternions(eta):
    ident = np.broadcast_to(dq.IDENTITY, eta.shape)
    np.testing.assert_allclose(dq.multiply(dq.inverse(eta), eta), ident, atol=1e-12)
    np.testing.assert_allclose(dq.multiply(eta, dq.inverse(eta)), ident, atol=1e-12)


@EXAMPLES
@given(SHAPES.flatmap(lambda s: st.tuples(general(shape=s), general(shape=s))))
def test_eq14_norm_preserves_multiplication(ab):
    a, b = ab
    np.testing.assert_allclose(dq.norm(dq.multiply(a, b)), _dual_mul(dq.norm(a), dq.norm(b)),
                               rtol=1e-12, atol=1e-12)


@EXAMPLES
@given(general())
def test_eq12_eq13_norm_squared_is_eta_times_conjugate(eta):
    sq = dq.multiply(eta, dq.conjugate(eta))
    n = dq.norm(eta)
    np.testing.assert_allclose(sq[..., [0, 4]], _dual_mul(n, n), atol=1e-12)
    np.testing.assert_allclose(sq[..., [1, 2, 3, 5, 6, 7]], 0.0, atol=1e-12)


def test_eq11_size_uses_the_characteristic_length():
    eta = np.array([0.6, 0.0, 0.8, 0.0, 0.0, 3.0, 0.0, 4.0])
    assert dq.size(eta) == pytest.approx(math.sqrt(26.0))
    assert dq.size(eta, characteristic_length=5.0) == pytest.approx(math.sqrt(2.0))
    with pytest.raises(ValueError, match='characteristic_length'):
        dq.size(eta, characteristic_length=0.0)


@EXAMPLES
@given(SHAPES.flatmap(lambda s: st.tuples(general(shape=s), general(shape=s))))
def test_eq16_normalization_preserves_multiplication_off_the_unit_sphere(ab):
    a, b = ab
    np.testing.assert_allclose(dq.normalize(dq.multiply(a, b)),
                               dq.multiply(dq.normalize(a), dq.normalize(b)), atol=1e-11)


def test_printed_eq15_breaks_eq16_when_the_norm_is_not_one():
    # A non-unit pose pair for which |Q| = 2: the printed formula gives another pose.
    a = 2.0 * dq.from_quaternion_translation([0.8, 0.6, 0.0, 0.0], [1.0, 2.0, 3.0])
    b = 2.0 * dq.from_quaternion_translation([0.6, 0.0, 0.0, 0.8], [-1.0, 0.5, 0.0])
    wrong = _printed_eq15(dq.multiply(a, b)) - dq.multiply(_printed_eq15(a), _printed_eq15(b))
    assert np.max(np.abs(wrong)) > 0.1
    right = dq.normalize(dq.multiply(a, b)) - dq.multiply(dq.normalize(a), dq.normalize(b))
    assert np.max(np.abs(right)) < 1e-12


@EXAMPLES
@given(general(), st.floats(0.01, 100.0), st.floats(-10.0, 10.0))
def test_normalization_is_idempotent_and_scale_invariant(eta, scale, dual_scale):
    unit = dq.normalize(eta)
    np.testing.assert_allclose(dq.normalize(unit), unit, atol=1e-12)
    np.testing.assert_allclose(dq.normalize(2.0 * eta), unit, atol=1e-12)
    np.testing.assert_allclose(dq.normalize(scale * eta), unit, atol=1e-12)
    # Scaling by any dual number s + εd with s > 0 does not change the normalization either.
    scaled = scale * eta
    scaled[..., 4:] += dual_scale * eta[..., :4]
    np.testing.assert_allclose(dq.normalize(scaled), unit, atol=1e-10)
    # The result is a unit dual quaternion: η̄η = 1.
    np.testing.assert_allclose(dq.multiply(dq.conjugate(unit), unit),
                               np.broadcast_to(dq.IDENTITY, eta.shape), atol=1e-12)


@EXAMPLES
@given(poses())
def test_normalize_leaves_unit_dual_quaternions_alone(eta):
    np.testing.assert_allclose(dq.normalize(eta), eta, atol=1e-12)


@EXAMPLES
@given(hnp.arrays(float, (6,), elements=st.floats(-1.0, 1.0)))
def test_eq17_error_of_second_order_expansion_shrinks_as_the_cube(direction):
    errors = []
    for h in (4e-2, 2e-2, 1e-2):
        theta = dq.from_pure(h * direction)
        expansion = dq.IDENTITY + theta + 0.5 * dq.multiply(theta, theta)
        errors.append(np.max(np.abs(dq.normalize(dq.IDENTITY + theta) - expansion)))
    assert errors[2] <= 5.0 * (1e-2 * np.linalg.norm(direction)) ** 3 + 1e-15
    if errors[1] > 1e-13:
        assert errors[1] / errors[2] > 6.0


@EXAMPLES
@given(SHAPES.flatmap(lambda s: st.tuples(general(shape=s), general(shape=s))))
def test_eq48_dot_is_the_componentwise_product(ab):
    a, b = ab
    expected = np.sum(a[..., :4] * b[..., :4], -1) + np.sum(a[..., 4:] * b[..., 4:], -1)
    np.testing.assert_allclose(dq.dot(a, b), expected, atol=1e-12)
    # Eq. 5 on each part: A·C = Re(A C̄).
    re = dq.quaternion_multiply(a[..., :4], dq.quaternion_conjugate(b[..., :4]))[..., 0]
    np.testing.assert_allclose(np.sum(a[..., :4] * b[..., :4], -1), re, atol=1e-12)


@EXAMPLES
@given(hnp.arrays(float, (2, 6), elements=st.floats(-5.0, 5.0)))
def test_pure_round_trip(theta):
    eta = dq.from_pure(theta)
    np.testing.assert_array_equal(eta[..., [0, 4]], 0.0)
    np.testing.assert_array_equal(dq.to_pure(eta), theta)


@EXAMPLES
@given(st.data())
def test_eq21_pose_round_trip_and_eq6_composition(data):
    shape = data.draw(SHAPES)
    q1, q2 = data.draw(quaternions(shape)), data.draw(quaternions(shape))
    t1, t2 = data.draw(translations(shape)), data.draw(translations(shape))
    eta1 = dq.from_quaternion_translation(q1, t1)
    q, t = dq.to_quaternion_translation(eta1)
    np.testing.assert_array_equal(q, q1)
    np.testing.assert_allclose(t, t1, atol=1e-12 * (1 + np.max(np.abs(t1))))
    # Eq. 6: (Q1, t1)(Q2, t2) = (Q1 Q2, t1 + Q1 t2 Q̄1).
    eta = dq.multiply(eta1, dq.from_quaternion_translation(q2, t2))
    np.testing.assert_allclose(dq.rotation(eta), dq.quaternion_multiply(q1, q2), atol=1e-12)
    np.testing.assert_allclose(dq.translation(eta), t1 + dq.rotate(q1, t2), atol=1e-11)
    np.testing.assert_allclose(dq.from_translation(t1), dq.from_quaternion_translation(
        np.broadcast_to([1.0, 0, 0, 0], q1.shape), t1), atol=0)
    np.testing.assert_allclose(dq.from_rotation(q1), dq.from_quaternion_translation(
        q1, np.zeros_like(t1)), atol=0)


@EXAMPLES
@given(st.data())
def test_matrix_composition_and_point_transforms_agree_with_4x4_matrices(data):
    shape = data.draw(SHAPES)
    a, b = data.draw(poses(shape)), data.draw(poses(shape))
    ma, mb = dq.to_matrix(a), dq.to_matrix(b)
    np.testing.assert_allclose(dq.to_matrix(dq.multiply(a, b)), ma @ mb, atol=1e-10)
    np.testing.assert_allclose(ma[..., :3, :3] @ np.swapaxes(ma[..., :3, :3], -1, -2),
                               np.broadcast_to(np.eye(3), ma.shape[:-2] + (3, 3)), atol=1e-12)
    r = data.draw(hnp.arrays(float, shape + (3,), elements=st.floats(-10.0, 10.0)))
    homogeneous = np.concatenate([r, np.ones(shape + (1,))], -1)
    expected = (ma @ homogeneous[..., None])[..., :3, 0]
    np.testing.assert_allclose(dq.transform_points(a, r), expected, atol=1e-10)


@EXAMPLES
@given(poses(), hnp.arrays(float, (3,), elements=st.floats(-10.0, 10.0)))
def test_eq22_equals_eq23(eta, r):
    point = np.zeros(8)
    point[0] = 1.0
    point[5:] = r
    image = dq.multiply(dq.multiply(eta, point), dq.dual_conjugate(dq.conjugate(eta)))
    s = dq.transform_points(eta, r)
    np.testing.assert_allclose(image[..., :5], np.broadcast_to(np.eye(5)[0], s.shape[:-1] + (5,)),
                               atol=1e-10)
    np.testing.assert_allclose(image[..., 5:], s, atol=1e-10)


@EXAMPLES
@given(poses())
def test_matrix_round_trip(eta):
    back = dq.from_matrix(dq.to_matrix(eta))
    assert np.all(back[..., 0] >= 0.0)
    # Up to the double-cover sign, which is ambiguous only for half turns (w = 0).
    assert same_pose(back, eta) < 1e-10


@EXAMPLES
@given(quaternions(), hnp.arrays(float, (3,), elements=st.floats(-10.0, 10.0)))
def test_rotate_matches_quaternion_sandwich_and_rotation_matrix(q, v):
    pure_v = np.concatenate([np.zeros(q.shape[:-1] + (1,)), np.broadcast_to(v, q.shape[:-1]
                                                                            + (3,))], -1)
    sandwich = dq.quaternion_multiply(dq.quaternion_multiply(q, pure_v),
                                      dq.quaternion_conjugate(q))
    np.testing.assert_allclose(dq.rotate(q, v), sandwich[..., 1:], atol=1e-12)
    r = dq.rotation_matrix_from_quaternion(q)
    np.testing.assert_allclose(dq.rotate(q, v), (r @ v[:, None])[..., 0], atol=1e-12)
    back = dq.quaternion_from_rotation_matrix(r)
    assert np.all(back[..., 0] >= 0.0)
    assert same_pose(back, q) < 1e-12
    np.testing.assert_allclose(dq.quaternion_multiply(dq.quaternion_inverse(q), q),
                               np.broadcast_to([1.0, 0, 0, 0], q.shape), atol=1e-12)


def test_bad_shapes_and_zero_real_parts_are_named():
    with pytest.raises(ValueError, match=r'a must have shape \(\.\.\., 8\)'):
        dq.multiply(np.zeros(7), dq.IDENTITY)
    with pytest.raises(ValueError, match='theta'):
        dq.exp(np.zeros(8))
    with pytest.raises(ValueError, match='zero real part'):
        dq.normalize(np.eye(8)[4])
    with pytest.raises(ValueError, match='zero real part'):
        dq.normalize(np.stack([dq.IDENTITY, np.eye(8)[5]]))
    with pytest.raises(ValueError, match='zero real part'):
        dq.inverse(np.eye(8)[6])
    with pytest.raises(ValueError, match=r'\(\.\.\., 4, 4\)'):
        dq.from_matrix(np.eye(3))
    with pytest.raises(ValueError, match=r'\(\.\.\., 3, 3\)'):
        dq.quaternion_from_rotation_matrix(np.eye(4))


@EXAMPLES
@given(st.data())
def test_single_pose_fast_paths_agree_with_the_batched_code(data):
    eta, other = data.draw(poses(shape=())), data.draw(poses(shape=()))
    scaled = data.draw(st.floats(0.1, 10.0)) * eta
    theta = dq.log(eta)
    r = data.draw(hnp.arrays(float, (4, 3), elements=st.floats(-10.0, 10.0)))
    matrix = dq.to_matrix(eta)
    cases = [
        (dq.multiply, (eta, other)), (dq.normalize, (scaled,)), (dq.exp, (theta,)),
        (dq.log, (eta,)), (dq.quaternion_multiply, (eta[:4], other[:4])),
        (dq.rotate, (scaled[:4], r[0])), (dq.translation, (eta,)),
        (dq.from_quaternion_translation, (eta[:4], r[0])),
        (dq.rotation_matrix_from_quaternion, (scaled[:4],)), (dq.to_matrix, (eta,)),
        (dq.quaternion_from_rotation_matrix, (matrix[:3, :3],)),
        (dq.transform_points, (eta, r[0])),
    ]
    for func, args in cases:
        single = func(*args)
        batched = func(*(x[None] for x in args))[0]
        np.testing.assert_allclose(single, batched, rtol=1e-13, atol=1e-12,
                                   err_msg=func.__name__)
    # One pose against many points, as the cable-length computation does.
    np.testing.assert_allclose(dq.transform_points(eta, r),
                               dq.transform_points(np.broadcast_to(eta, (4, 8)), r), atol=1e-12)


@pytest.mark.filterwarnings('error')
def test_quaternion_norm_and_normalize_by_definition_at_any_scale():
    rng = np.random.default_rng(11)
    q = rng.normal(size=(50, 4))
    norm = np.sqrt(np.sum(q * q, axis=-1))
    np.testing.assert_allclose(dq.quaternion_norm(q), norm, rtol=1e-15)
    np.testing.assert_allclose(dq.quaternion_normalize(q), q / norm[:, None], rtol=1e-15)
    for scale in (1e155, 1e300, 1e-160, 1e-300):
        np.testing.assert_allclose(dq.quaternion_norm(scale * q), scale * norm, rtol=1e-14)
        np.testing.assert_allclose(dq.quaternion_normalize(scale * q), q / norm[:, None],
                                   rtol=1e-14)
    assert dq.quaternion_norm([0.0, 0, 0, 0]) == 0.0
    assert np.all(np.isnan(dq.quaternion_normalize([[0.0, 0, 0, 0], [np.inf, 0, 0, 1]])))
