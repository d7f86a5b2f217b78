"""Tests of the cable models beyond point anchors: swivelling pulleys (and the robot keys)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.bench.cable_reference import brute_force_length
from cdpr_dq.kernel import cables as kernel_cables
from cdpr_dq.model.robot import CableRobot, RobotConfigError


def pulley_robot(config_dir, radius=0.05, seed=None):
    """Return the lab robot with swivelling pulleys; random unit axes when ``seed`` is given."""
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    if seed is None:
        # Top corners: cables come up the posts (+z); bottom corners: down them (-z).
        axes = np.where(robot.frame_anchors[:, 2:] > 1.0, 1.0, -1.0) * np.array([0, 0, 1.0])
    else:
        axes = np.random.default_rng(seed).normal(size=(robot.n, 3))
    return dataclasses.replace(robot, pulley_radii=np.full(robot.n, radius),
                               pulley_axes=axes)


def random_poses(robot, rng, count, max_angle=0.3):
    lo, hi = robot.workspace_min + 0.1, robot.workspace_max - 0.1
    q = dq.quaternion_from_euler_zyx(*rng.uniform(-max_angle, max_angle, (3, count)))
    return dq.from_quaternion_translation(q, rng.uniform(lo, hi, (count, 3)))


@settings(max_examples=40)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_pulley_length_equals_a_brute_force_search_over_swivel_and_tangent_point(seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-3, 3, 3)
    z = rng.normal(size=3)
    z /= np.linalg.norm(z)
    r = rng.uniform(0.01, 0.3)
    # A platform point away from the pulley, below or above it, off the axis.
    p = a + rng.uniform(-4, 4, 3)
    if np.linalg.norm(np.cross(p - a, z)) < 2 * r:
        p = p + 3 * r * np.cross(z, rng.normal(size=3))
    geometry = kernel_cables.swivel_pulley(a, z, r, p)
    assert geometry[0] == pytest.approx(brute_force_length(a, z, r, p), abs=1e-9)


def test_pulley_exit_point_is_the_tangent_point(config_dir):
    robot = pulley_robot(config_dir, seed=4)
    rng = np.random.default_rng(5)
    poses = random_poses(robot, rng, 20)
    starts, ends = robot.exit_points(poses), robot.attachment_points(poses)
    r = robot.pulley_radii[0]
    for k in range(len(poses)):
        for i in range(robot.n):
            a, z, t, p = robot.frame_anchors[i], robot.pulley_axes[i], starts[k, i], ends[k, i]
            w = p - a
            u = w - (w @ z) * z
            u /= np.linalg.norm(u)
            centre = a + r * u
            assert np.linalg.norm(t - centre) == pytest.approx(r, abs=1e-12)
            # In the pulley plane, and the free segment tangent to the circle there.
            assert abs((t - a) @ np.cross(z, u)) < 1e-12
            assert abs((t - centre) @ (p - t)) < 1e-10
    free = np.linalg.norm(ends - starts, axis=-1)
    wrap = (robot.lengths(poses) - robot.length_offsets - free) / r
    assert np.all((wrap > 0) & (wrap < 2 * math.pi))


def perturbed(pose, theta):
    return dq.multiply(pose, dq.exp(theta))


@pytest.mark.parametrize('seed', [None, 6, 7])
def test_pulley_jacobian_and_hessians_against_central_differences(config_dir, seed):
    """Λ (eq. 66) and the length Hessians (eq. 75) of the pulley model, numerically."""
    robot = pulley_robot(config_dir, seed=seed)
    pose = random_poses(robot, np.random.default_rng(8), 3)
    step = 1e-6
    numeric = np.empty(pose.shape[:-1] + (robot.n, 6))
    for k in range(6):
        theta = np.zeros(6)
        theta[k] = step
        numeric[..., k] = (robot.lengths(perturbed(pose, theta))
                           - robot.lengths(perturbed(pose, -theta))) / (2 * step)
    np.testing.assert_allclose(robot.jacobian(pose), numeric, atol=1e-8)
    h = 1e-4
    hessians = robot.length_hessians(pose)
    for j in range(6):
        for k in range(6):
            tj, tk = np.zeros(6), np.zeros(6)
            tj[j], tk[k] = h, h
            # The second derivative along η exp(θ) for θ = tj ± tk (symmetrized, eq. 75).
            plus = robot.lengths(perturbed(pose, tj + tk)) \
                - robot.lengths(perturbed(pose, tj - tk))
            minus = robot.lengths(perturbed(pose, -tj + tk)) \
                - robot.lengths(perturbed(pose, -tj - tk))
            np.testing.assert_allclose(hessians[..., j, k], (plus - minus) / (4 * h * h),
                                       atol=2e-5)


def test_point_anchors_are_the_zero_radius_limit(config_dir):
    point = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    tiny = pulley_robot(config_dir, radius=1e-9, seed=9)
    pose = random_poses(point, np.random.default_rng(10), 5)
    np.testing.assert_allclose(tiny.lengths(pose), point.lengths(pose), atol=1e-8)
    np.testing.assert_allclose(tiny.jacobian(pose), point.jacobian(pose), atol=1e-8)
    zero = dataclasses.replace(point, pulley_radii=np.zeros(point.n))
    np.testing.assert_array_equal(zero.lengths(pose), point.lengths(pose))


def test_degenerate_pulley_cases_are_finite_limits():
    """An anchor on the swivel axis, or inside the pulley circle: defined limits, no NaN."""
    a, z, r = np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.05
    on_axis = kernel_cables.swivel_pulley(a, z, r, np.array([0.0, 0.0, -2.0]))
    near_axis = kernel_cables.swivel_pulley(a, z, r, np.array([1e-7, 0.0, -2.0]))
    assert np.all(np.isfinite(on_axis))
    assert on_axis[0] == pytest.approx(near_axis[0], abs=1e-6)
    curvature = np.empty((3, 3))
    kernel_cables.swivel_pulley_curvature(z, r, on_axis, curvature)
    assert np.all(np.isfinite(curvature))
    # Inside the circle: the cable lies on the pulley, f = 0, L = r β, continuous at f = 0.
    centre = np.array([r, 0.0, 0.0])
    inside = kernel_cables.swivel_pulley(a, z, r, centre + np.array([0.0, 0.0, 0.5 * r]))
    assert np.all(np.isfinite(inside)) and inside[1] == 0.0
    rim = kernel_cables.swivel_pulley(a, z, r, centre + np.array([0.0, 0.0, r * (1 + 1e-9)]))
    assert rim[0] == pytest.approx(r * math.pi / 2, rel=1e-6)
    kernel_cables.swivel_pulley_curvature(z, r, inside, curvature)
    assert np.all(np.isfinite(curvature))


@pytest.mark.parametrize('key,value,problem', [
    ('pulley_radii', [0.05] * 7 + [-0.01], 'negative'),
    ('pulley_axes', [0, 0, 1] * 7 + [0, 0, 0], 'zero length'),
    ('cable_stiffness', [1e5] * 7 + [-1.0], 'negative'),
    ('position_scales', [0.02] * 7 + [0.0], 'non-zero'),
])
def test_bad_cable_model_keys_name_the_key(config_dir, key, value, problem):
    parameters = CableRobot.from_yaml(config_dir / 'lab_frame.yaml').to_parameters()
    parameters.update({'pulley_radii': [0.05] * 8}, **{key: value})
    with pytest.raises(RobotConfigError, match=f'^{key}: .*{problem}'):
        CableRobot.from_parameters(parameters)
