"""Twists, wrenches and power (eq. 31-36); Euler, RPY and rotation-vector helpers."""

import math

import numpy as np
from dualquat_strategies import poses, quaternions, same_pose, SHAPES
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cdpr_dq.algebra import dualquat as dq

EXAMPLES = settings(max_examples=40, deadline=None)
VECTORS = hnp.arrays(float, (3,), elements=st.floats(-3.0, 3.0, allow_subnormal=False))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Quaternion cos(a/2) + sin(a/2) n of the rotation by ``angle`` about unit ``axis``."""
    return np.concatenate([[math.cos(0.5 * angle)], math.sin(0.5 * angle) * axis])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Motion:
    """Rigid motion with constant body angular velocity and constant world acceleration."""

    def __init__(self, q0, omega, p0, vel, acc):
        self.q0, self.omega, self.p0, self.vel, self.acc = q0, omega, p0, vel, acc

    def quaternion(self, t: float) -> np.ndarray:
        speed = np.linalg.norm(self.omega)
        axis = self.omega / speed if speed > 0 else np.array([0.0, 0.0, 1.0])
        return dq.quaternion_multiply(self.q0, _axis_angle(axis, speed * t))

    def position(self, t: float) -> np.ndarray:
        return self.p0 + self.vel * t + 0.5 * self.acc * t * t

    def position_rate(self, t: float) -> np.ndarray:
        return self.vel + self.acc * t

    def pose(self, t: float) -> np.ndarray:
        return dq.from_quaternion_translation(self.quaternion(t), self.position(t))


@st.composite
def motions(draw):
    """Draw a motion from a random pose with random velocities."""
    return _Motion(draw(quaternions(shape=())), draw(VECTORS), 10.0 * draw(VECTORS),
                   draw(VECTORS), draw(VECTORS))


@EXAMPLES
@given(motions(), st.floats(-1.0, 1.0))
def test_eq31_eq32_twist_from_a_finite_difference_of_a_moving_pose(motion, t):
    h = 1e-5
    eta_dot = (motion.pose(t + h) - motion.pose(t - h)) / (2.0 * h)
    phi = dq.multiply(dq.conjugate(motion.pose(t)), eta_dot)
    np.testing.assert_allclose(phi[[0, 4]], 0.0, atol=1e-6)
    # Body-frame linear velocity: ṫ expressed in the moving frame.
    v_body = dq.rotate(dq.quaternion_conjugate(motion.quaternion(t)), motion.position_rate(t))
    expected = dq.twist_from_velocities(motion.omega, v_body)
    np.testing.assert_allclose(dq.to_pure(phi), expected, atol=1e-6)
    w, v = dq.velocities_from_twist(dq.to_pure(phi))
    np.testing.assert_allclose(w, motion.omega, atol=2e-6)
    np.testing.assert_allclose(v, v_body, atol=2e-6)


@EXAMPLES
@given(motions(), VECTORS, VECTORS, VECTORS, st.floats(-1.0, 1.0))
def test_eq36_work_rate_equals_power_of_applied_force_and_moment(motion, force, moment, point,
                                                                 t):
    # A world-frame force at a body point plus a world-frame pure moment.
    h = 1e-5
    eta = motion.pose(t)
    q = motion.quaternion(t)
    point_velocity = (dq.transform_points(motion.pose(t + h), point)
                      - dq.transform_points(motion.pose(t - h), point)) / (2.0 * h)
    omega_world = dq.rotate(q, motion.omega)
    power = force @ point_velocity + moment @ omega_world
    p = dq.rotate(dq.quaternion_conjugate(q), force)
    torque = np.cross(point, p) + dq.rotate(dq.quaternion_conjugate(q), moment)
    tau = dq.wrench_from_torque_force(torque, p)
    eta_dot = (motion.pose(t + h) - motion.pose(t - h)) / (2.0 * h)
    phi = dq.to_pure(dq.multiply(dq.conjugate(eta), eta_dot))
    np.testing.assert_allclose(dq.work_rate(tau, phi), power, rtol=1e-6, atol=1e-5)


@EXAMPLES
@given(st.data())
def test_eq34_eq35_centre_of_mass_twist_and_wrench_keep_the_power(data):
    shape = data.draw(SHAPES)
    phi, tau = (data.draw(hnp.arrays(float, shape + (6,), elements=st.floats(-5.0, 5.0)))
                for _ in range(2))
    r0 = data.draw(hnp.arrays(float, shape + (3,), elements=st.floats(-2.0, 2.0)))
    phi0, tau0 = dq.twist_about_com(phi, r0), dq.wrench_about_com(tau, r0)
    np.testing.assert_allclose(dq.work_rate(tau0, phi0), dq.work_rate(tau, phi), atol=1e-10)
    # The centre of mass moves with v + w × r0; torque about it is q − r0 × p.
    w, v = dq.velocities_from_twist(phi)
    np.testing.assert_allclose(dq.velocities_from_twist(phi0)[1], v + np.cross(w, r0),
                               atol=1e-12)
    torque, force = dq.torque_force_from_wrench(tau)
    torque0, force0 = dq.torque_force_from_wrench(tau0)
    np.testing.assert_allclose(torque0, torque - np.cross(r0, force), atol=1e-12)
    np.testing.assert_array_equal(force0, force)


@EXAMPLES
@given(VECTORS, VECTORS)
def test_twist_and_wrench_round_trips(a, b):
    w, v = dq.velocities_from_twist(dq.twist_from_velocities(a, b))
    np.testing.assert_array_equal(w, a)
    np.testing.assert_array_equal(v, b)
    q, p = dq.torque_force_from_wrench(dq.wrench_from_torque_force(a, b))
    np.testing.assert_array_equal(q, a)
    np.testing.assert_array_equal(p, b)
    np.testing.assert_allclose(dq.work_rate(dq.wrench_from_torque_force(a, b),
                                            dq.twist_from_velocities(b, a)), 2 * a @ b, atol=1e-12)


@EXAMPLES
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi / 2, math.pi / 2),
       st.floats(-math.pi, math.pi))
def test_euler_zyx_and_rep103_rpy_match_matrix_products(yaw, pitch, roll):
    q = dq.quaternion_from_euler_zyx(yaw, pitch, roll)
    expected = _rz(yaw) @ _ry(pitch) @ _rx(roll)
    np.testing.assert_allclose(dq.rotation_matrix_from_quaternion(q), expected, atol=1e-12)
    np.testing.assert_array_equal(dq.quaternion_from_rpy(roll, pitch, yaw), q)
    np.testing.assert_array_equal(dq.from_euler_zyx(yaw, pitch, roll), q)
    back = dq.quaternion_from_euler_zyx(*dq.euler_zyx_from_quaternion(q))
    assert same_pose(back, q) < 1e-9
    r, p, y = dq.rpy_from_quaternion(q)
    assert abs(p - pitch) < 1e-6
    assert same_pose(dq.quaternion_from_rpy(r, p, y), q) < 1e-9


def test_euler_angles_batch_and_gimbal_lock():
    yaw = np.array([0.3, -2.0, 1.0])
    pitch = np.array([0.1, math.pi / 2, -math.pi / 2])
    roll = np.array([-0.4, 0.5, 0.25])
    q = dq.quaternion_from_euler_zyx(yaw, pitch, roll)
    assert q.shape == (3, 4)
    y, p, r = dq.euler_zyx_from_quaternion(q)
    assert np.all(np.isfinite([y, p, r]))
    np.testing.assert_allclose([y[0], p[0], r[0]], [0.3, 0.1, -0.4], atol=1e-12)
    np.testing.assert_allclose(np.abs(p[1:]), math.pi / 2, atol=1e-7)
    assert same_pose(dq.quaternion_from_euler_zyx(y, p, r), q) < 1e-7


@EXAMPLES
@given(hnp.arrays(float, (2, 3), elements=st.floats(-1.0, 1.0)),
       st.one_of(st.sampled_from([0.0, 1e-8, math.pi - 1e-6]), st.floats(0.0, math.pi - 1e-6)))
def test_rotation_vectors_match_exp_and_round_trip(raw, angle):
    length = np.linalg.norm(raw, axis=-1, keepdims=True)
    rotvec = angle * np.where(length > 1e-3, raw / np.maximum(length, 1e-3), [0.0, 0.0, 1.0])
    q = dq.quaternion_from_rotation_vector(rotvec)
    theta = np.concatenate([0.5 * rotvec, np.zeros((2, 3))], -1)
    np.testing.assert_allclose(q, dq.exp(theta)[..., :4], atol=1e-15)
    np.testing.assert_allclose(dq.rotation_vector_from_quaternion(q), rotvec, atol=1e-9)
    np.testing.assert_allclose(dq.rotation_vector_from_quaternion(-q), rotvec, atol=1e-9)


@EXAMPLES
@given(poses())
def test_canonical_keeps_the_pose_and_makes_w_non_negative(eta):
    c = dq.canonical(eta)
    assert np.all(c[..., 0] >= 0.0)
    np.testing.assert_allclose(dq.to_matrix(c), dq.to_matrix(eta), atol=1e-12 * (
        1.0 + np.max(np.abs(eta))))
