"""Tests of cdpr_dq.model.robot: parameter files, inverse kinematics, Λ, Hessians and wrenches."""

import warnings

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.algebra import lie
from cdpr_dq.model.robot import (CableRobot, RobotConfigError, UnknownParameterWarning,
                                 rotation_translation)

ROBOTS = ('lab_frame', 'cogiro')


@pytest.fixture(scope='module', params=ROBOTS)
def robot(request, config_dir):
    return CableRobot.from_yaml(config_dir / f'{request.param}.yaml')


def random_poses(robot, rng, count, max_angle=0.5):
    """Poses with positions inside the workspace and rotation vectors up to max_angle rad."""
    t = rng.uniform(robot.workspace_min, robot.workspace_max, (count, 3))
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    q = dq.quaternion_from_rotation_vector(axis * rng.uniform(0, max_angle, (count, 1)))
    return dq.from_quaternion_translation(q, t)


def perturbed(pose, theta):
    return dq.multiply(pose, dq.exp(theta))


# -- parameter files ------------------------------------------------------------------------------


def good_parameters():
    return {
        'cable_names': [f'c{i}' for i in range(6)],
        'frame_anchors': [float(v) for v in np.arange(18) * 0.7 % 5 + np.repeat(np.arange(6), 3)],
        'platform_anchors': [0.1 * ((k * 7) % 5) + 0.02 * k for k in range(18)],
    }


def write_params(tmp_path, params, section='/**'):
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump({section: {'ros__parameters': params}}))
    return path


def test_shipped_files_load(config_dir):
    lab = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    cogiro = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    assert lab.n == cogiro.n == 8
    assert cogiro.frame_anchors[5].tolist() == [7.5208, 5.0851, 5.4200]
    assert cogiro.platform_anchors[6].tolist() == [0.5021, 0.2750, -0.0007]
    # The bounds exclude the mirror image above CoGiRo's (nearly planar) anchors.
    assert cogiro.workspace_max[2] < cogiro.frame_anchors[:, 2].min()


def test_parameters_round_trip(robot):
    again = CableRobot.from_parameters(robot.to_parameters())
    for key in ('frame_anchors', 'platform_anchors', 'length_offsets', 'workspace_min'):
        np.testing.assert_array_equal(getattr(again, key), getattr(robot, key))
    assert again.cable_names == robot.cable_names
    assert again.characteristic_length == robot.characteristic_length


def test_defaults_and_frozen():
    robot = CableRobot.from_parameters(good_parameters())
    assert robot.n == 6
    np.testing.assert_array_equal(robot.length_offsets, np.zeros(6))
    assert robot.characteristic_length == 1.0 and robot.workspace_min is None
    with pytest.raises(ValueError):
        robot.frame_anchors[0, 0] = 1.0
    assert robot.in_workspace(np.array(dq.IDENTITY))


def test_node_name_sections(tmp_path):
    params = good_parameters()
    other = dict(params, characteristic_length=2.0)
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params},
                                    '/fk_node': {'ros__parameters': other}}))
    assert CableRobot.from_yaml(path).characteristic_length == 1.0
    assert CableRobot.from_yaml(path, 'fk_node').characteristic_length == 2.0
    assert CableRobot.from_yaml(path, '/other').characteristic_length == 1.0
    single = write_params(tmp_path, other, section='my_node')
    assert CableRobot.from_yaml(single).characteristic_length == 2.0


BAD_FILES = [
    ('cable_names', 'missing', lambda p: p.pop('cable_names')),
    ('frame_anchors', 'missing', lambda p: p.pop('frame_anchors')),
    ('platform_anchors', 'missing', lambda p: p.pop('platform_anchors')),
    ('cable_names', 'at least 6', lambda p: p.update(
        cable_names=p['cable_names'][:5], frame_anchors=p['frame_anchors'][:15],
        platform_anchors=p['platform_anchors'][:15])),
    ('cable_names', 'duplicate', lambda p: p['cable_names'].__setitem__(3, 'c1')),
    ('cable_names', 'not a non-empty string', lambda p: p['cable_names'].__setitem__(2, 7)),
    ('frame_anchors', 'expected 18', lambda p: p['frame_anchors'].pop()),
    ('platform_anchors', 'expected 18', lambda p: p['platform_anchors'].append(0.0)),
    ('frame_anchors', 'non-finite', lambda p: p['frame_anchors'].__setitem__(4, float('nan'))),
    ('platform_anchors', 'non-finite',
     lambda p: p['platform_anchors'].__setitem__(0, float('inf'))),
    ('frame_anchors', 'not a number', lambda p: p['frame_anchors'].__setitem__(1, 'x')),
    ('frame_anchors', 'coincident', lambda p: p['frame_anchors'].__setitem__(
        slice(3, 6), p['frame_anchors'][0:3])),
    ('platform_anchors', 'coincident', lambda p: p['platform_anchors'].__setitem__(
        slice(15, 18), p['platform_anchors'][6:9])),
    ('length_offsets', 'expected 6', lambda p: p.update(length_offsets=[0.0] * 5)),
    ('length_offsets', 'non-finite', lambda p: p.update(length_offsets=[0.0] * 5 + [np.nan])),
    ('characteristic_length', 'must be within', lambda p: p.update(characteristic_length=0.0)),
    ('characteristic_length', 'must be within [1e-06, 1000] m, got 1e+200',
     lambda p: p.update(characteristic_length=1e200)),
    ('characteristic_length', 'must be within', lambda p: p.update(characteristic_length=1e-170)),
    ('frame_anchors', 'element 4 1e+200 is beyond the sane magnitude 10000',
     lambda p: p['frame_anchors'].__setitem__(4, 1e200)),
    ('platform_anchors', 'non-finite', lambda p: p['platform_anchors'].__setitem__(0, 10 ** 400)),
    ('length_offsets', 'beyond the sane magnitude',
     lambda p: p.update(length_offsets=[0.0] * 5 + [-2e4])),
    ('workspace_min', 'beyond the sane magnitude', lambda p: p.update(
        workspace_min=[-1e300, 0, 0], workspace_max=[1, 1, 1])),
    ('characteristic_length', 'non-finite',
     lambda p: p.update(characteristic_length=float('inf'))),
    ('workspace_max', 'go together', lambda p: p.update(workspace_min=[0, 0, 0])),
    ('workspace_max', 'must exceed', lambda p: p.update(workspace_min=[0, 0, 0],
                                                        workspace_max=[1, 0, 1])),
    ('workspace_min', 'expected 3', lambda p: p.update(workspace_min=[0, 0],
                                                       workspace_max=[1, 1, 1])),
]


@pytest.mark.parametrize('key, problem, damage', BAD_FILES,
                         ids=[f'{k}-{p}' for k, p, _ in BAD_FILES])
def test_bad_file_names_key_and_problem(tmp_path, key, problem, damage):
    params = good_parameters()
    CableRobot.from_parameters(params)
    damage(params)
    path = write_params(tmp_path, params)
    with pytest.raises(RobotConfigError) as caught:
        CableRobot.from_yaml(path)
    assert caught.value.key == key
    assert problem in str(caught.value) and str(caught.value).startswith(key)


def test_bad_file_structure(tmp_path):
    with pytest.raises(RobotConfigError, match='cannot read'):
        CableRobot.from_yaml(tmp_path / 'absent.yaml')
    path = tmp_path / 'broken.yaml'
    path.write_text('/**: [unclosed')
    with pytest.raises(RobotConfigError, match='invalid YAML'):
        CableRobot.from_yaml(path)
    path.write_text(yaml.safe_dump({'/**': {'parameters': good_parameters()}}))
    with pytest.raises(RobotConfigError, match='ros__parameters'):
        CableRobot.from_yaml(path)
    path.write_text(yaml.safe_dump({'a': {'ros__parameters': good_parameters()},
                                    'b': {'ros__parameters': good_parameters()}}))
    with pytest.raises(RobotConfigError, match='no section'):
        CableRobot.from_yaml(path, 'c')


def test_unknown_keys_warn_naming_each_and_fail_when_strict(tmp_path):
    params = dict(good_parameters(), workspace_mins=[0, 0, 0], pulley_radius=[0.05] * 6)
    path = write_params(tmp_path, params)
    with pytest.warns(UnknownParameterWarning) as caught:
        robot = CableRobot.from_yaml(path)
    assert robot.workspace_min is None
    message = str(caught[0].message)
    assert str(path) in message and "'workspace_mins'" in message and "'pulley_radius'" in message
    with pytest.raises(RobotConfigError, match="'pulley_radius', 'workspace_mins': unknown"):
        CableRobot.from_yaml(path, strict=True)
    with pytest.warns(UnknownParameterWarning, match='workspace_mins'):
        CableRobot.from_parameters(params)


def test_keys_of_any_cdpr_dq_node_are_known(config_dir, tmp_path):
    # fk_node.yaml keeps solver settings beside the geometry, cogiro.yaml the dynamics.
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        for name in ('lab_frame', 'cogiro', 'fk_node'):
            CableRobot.from_yaml(config_dir / f'{name}.yaml', 'cdpr_fk', strict=True)
        params = dict(good_parameters(), tolerance=1e-9, waypoints_file='', seed=3,
                      max_waypoints=10, use_sim_time=True)
        CableRobot.from_yaml(write_params(tmp_path, params), strict=True)


def test_non_utf8_file_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / 'binary.yaml'
    path.write_bytes(b'/**:\n  ros__parameters:\n    cable_names: [\xff\xfe]\n')
    with pytest.raises(RobotConfigError, match='not UTF-8') as caught:
        CableRobot.from_yaml(path)
    assert caught.value.key == str(path)


def test_error_messages_quote_a_bounded_part_of_the_value(tmp_path):
    params = good_parameters()
    params['cable_names'][2] = 7
    params['cable_names'].append(['x' * 10_000_000])
    params['frame_anchors'][0] = 'y' * 10_000_000
    for damaged in (dict(params, frame_anchors='z' * 10_000_000),
                    dict(good_parameters(), frame_anchors=['y' * 10_000_000] * 18),
                    dict(good_parameters(), cable_names=['a'] * 5 + ['b' * 10_000_000] * 2)):
        with pytest.raises(RobotConfigError) as caught:
            CableRobot.from_parameters(damaged)
        assert len(str(caught.value)) < 200


def test_subset(robot):
    mask = np.ones(robot.n, dtype=bool)
    mask[[1, 4]] = False
    small = robot.subset(mask)
    assert small.n == robot.n - 2
    assert small.cable_names == tuple(np.array(robot.cable_names)[mask])
    pose = random_poses(robot, np.random.default_rng(1), 3)
    np.testing.assert_allclose(small.lengths(pose), robot.lengths(pose)[:, mask])
    np.testing.assert_allclose(small.jacobian(pose), robot.jacobian(pose)[:, mask])
    mask[[0, 2]] = False
    with pytest.raises(RobotConfigError, match='at least 6'):
        robot.subset(mask)


# -- kinematics -----------------------------------------------------------------------------------


def test_pose_helpers_match_algebra(robot):
    pose = random_poses(robot, np.random.default_rng(2), 20, max_angle=3.0)
    rot, trans = rotation_translation(pose)
    np.testing.assert_allclose(rot, dq.to_matrix(pose)[..., :3, :3], atol=1e-14)
    np.testing.assert_allclose(trans, dq.translation(pose), atol=1e-14)


def test_lengths_against_matrices(robot):
    # Straight cables from point anchors (CoGiRo's pulleys: test_cable_models.py).
    robot = robot.point_model()
    rng = np.random.default_rng(3)
    pose = random_poses(robot, rng, 50, max_angle=3.0)
    offsets = CableRobot.from_parameters(dict(robot.to_parameters(),
                                              length_offsets=rng.normal(size=robot.n).tolist()))
    matrix = dq.to_matrix(pose)
    points = np.einsum('kij,nj->kni', matrix[:, :3, :3], robot.platform_anchors) \
        + matrix[:, None, :3, 3]
    expected = np.linalg.norm(points - robot.frame_anchors, axis=-1)
    np.testing.assert_allclose(robot.lengths(pose), expected, rtol=1e-14)
    np.testing.assert_allclose(offsets.lengths(pose), expected + offsets.length_offsets,
                               rtol=1e-14)
    np.testing.assert_allclose(robot.lengths(pose[7]), expected[7], rtol=1e-14)
    u = robot.unit_vectors(pose)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0)
    np.testing.assert_allclose(points + expected[..., None] * u,
                               np.broadcast_to(robot.frame_anchors, points.shape), atol=1e-12)
    np.testing.assert_allclose(robot.attachment_points(pose), points, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(robot.attachment_points(pose)
                                              - robot.exit_points(pose), axis=-1),
                               expected, rtol=1e-14)


def central_jacobian(robot, pose, step=1e-6):
    out = np.empty(pose.shape[:-1] + (robot.n, 6))
    for k in range(6):
        theta = np.zeros(6)
        theta[k] = step
        out[..., k] = (robot.lengths(perturbed(pose, theta))
                       - robot.lengths(perturbed(pose, -theta))) / (2 * step)
    return out


def test_jacobian_against_central_differences(robot):
    pose = random_poses(robot, np.random.default_rng(4), 10, max_angle=2.0)
    jac = robot.jacobian(pose)
    assert jac.shape == (10, robot.n, 6)
    np.testing.assert_allclose(jac, central_jacobian(robot, pose), atol=2e-8)


def test_jacobian_gives_length_rates(robot):
    """ℓ̇ = Λφ (eq. 67) along η(t) = η₀ exp(tφ) with a constant twist φ = ½w + ½εv."""
    rng = np.random.default_rng(5)
    pose = random_poses(robot, rng, 5)
    phi = dq.twist_from_velocities(rng.normal(size=(5, 3)), rng.normal(size=(5, 3)))
    dt = 1e-6
    rate = (robot.lengths(perturbed(pose, phi * dt))
            - robot.lengths(perturbed(pose, -phi * dt))) / (2 * dt)
    np.testing.assert_allclose(np.einsum('kni,ki->kn', robot.jacobian(pose), phi), rate,
                               atol=1e-7)


def central_hessian(f, step=1e-4):
    out = np.empty((6, 6))
    eye = np.eye(6) * step
    for i in range(6):
        for j in range(6):
            out[i, j] = (f(eye[i] + eye[j]) - f(eye[i] - eye[j]) - f(eye[j] - eye[i])
                         + f(-eye[i] - eye[j])) / (4 * step * step)
    return out


@settings(max_examples=10)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(ROBOTS), noise=st.floats(0, 0.3))
def test_loss_hessian_against_central_differences(config_dir, seed, name, noise):
    """Eq. 75: the Hessian of b(η ⋅ (1 + θ)^) equals the symmetrized second Lie derivatives."""
    robot = CableRobot.from_yaml(config_dir / f'{name}.yaml')
    rng = np.random.default_rng(seed)
    pose = random_poses(robot, rng, 1, max_angle=2.0)[0]
    measured = robot.lengths(pose) + rng.normal(scale=noise, size=robot.n)
    hess = robot.loss_hessian(pose, measured)
    numeric = central_hessian(lambda th: robot.loss(dq.multiply(pose, dq.normalize(
        dq.IDENTITY + dq.from_pure(th))), measured))
    np.testing.assert_allclose(hess, numeric, atol=1e-6 * max(1.0, np.abs(hess).max()))
    np.testing.assert_allclose(hess, hess.T, atol=1e-12)
    grad = robot.loss_gradient(pose, measured)
    np.testing.assert_allclose(grad, robot.jacobian(pose).T @ (robot.lengths(pose) - measured))


def test_length_hessians_against_central_differences(robot):
    pose = random_poses(robot, np.random.default_rng(6), 1, max_angle=2.0)[0]
    hess = robot.length_hessians(pose)
    for i in (0, robot.n - 1):
        numeric = central_hessian(lambda th: robot.lengths(perturbed(pose, th))[i])
        np.testing.assert_allclose(hess[i], numeric, atol=1e-6)


def test_length_hessians_against_second_lie_derivatives(robot):
    """Eq. 72-75 with the 8×8 Euclidean Hessian of the lengths extended off the unit poses."""
    pose = random_poses(robot, np.random.default_rng(7), 1, max_angle=2.0)[0]
    second = lie.second_numeric(robot.lengths, pose)
    np.testing.assert_allclose(robot.length_hessians(pose), lie.hessian_from_second(second),
                               atol=1e-5)
    np.testing.assert_allclose(robot.jacobian(pose), lie.full_numeric(robot.lengths, pose),
                               atol=1e-6)


# -- statics --------------------------------------------------------------------------------------


def test_wrench_against_static_force_balance(robot):
    """T = Λᵀ (eq. 69) against the sum of cable forces and of their moments."""
    rng = np.random.default_rng(8)
    pose = random_poses(robot, rng, 10, max_angle=2.0)
    tensions = rng.uniform(0, 100, (10, robot.n))
    u = robot.unit_vectors(pose)
    rot, _ = rotation_translation(pose)
    arm = np.einsum('kij,nj->kni', rot, robot.platform_anchors)
    force_world = np.sum(tensions[..., None] * u, axis=-2)
    torque_world = np.sum(np.cross(arm, tensions[..., None] * u), axis=-2)
    force, torque = robot.force_torque(pose, tensions, frame='world')
    np.testing.assert_allclose(force, force_world, atol=1e-10)
    np.testing.assert_allclose(torque, torque_world, atol=1e-10)
    force_p, torque_p = robot.force_torque(pose, tensions)
    np.testing.assert_allclose(np.einsum('kij,ki->kj', rot, force_world), force_p, atol=1e-10)
    np.testing.assert_allclose(np.einsum('kij,ki->kj', rot, torque_world), torque_p, atol=1e-10)
    tau = robot.wrench(pose, tensions)
    np.testing.assert_allclose(tau, dq.wrench_from_torque_force(torque_p, force_p), atol=1e-10)
    with pytest.raises(ValueError, match='frame'):
        robot.force_torque(pose, tensions, frame='body')


def test_wrench_power_balance(robot):
    """τ·φ (eq. 36) equals the power of the tensions, −Σ t_i ℓ̇_i (they resist lengthening)."""
    rng = np.random.default_rng(9)
    pose = random_poses(robot, rng, 5)
    tensions = rng.uniform(0, 100, (5, robot.n))
    phi = dq.twist_from_velocities(rng.normal(size=(5, 3)), rng.normal(size=(5, 3)))
    rate = np.einsum('kni,ki->kn', central_jacobian(robot, pose), phi)
    np.testing.assert_allclose(dq.work_rate(robot.wrench(pose, tensions), phi),
                               -np.sum(tensions * rate, axis=-1), rtol=1e-6)


def test_measured_lengths_invert_the_winch_readings(robot):
    # s q (1 + T/EA) written out, and the round trip through winch_readings (CoGiRo: scales
    # and elastic cables; the lab robot: readings in metres, rigid).
    rng = np.random.default_rng(44)
    poses = random_poses(robot, rng, 6)
    tensions = rng.uniform(10.0, 3000.0, (6, robot.n))
    readings = robot.winch_readings(poses, tensions)
    np.testing.assert_allclose(robot.measured_lengths(readings, tensions), robot.lengths(poses),
                               rtol=1e-14, atol=1e-14)
    scales = 1.0 if robot.position_scales is None else robot.position_scales
    stiffness = robot.cable_stiffness
    stretch = 1.0 if stiffness is None else 1.0 + tensions / stiffness
    np.testing.assert_allclose(robot.measured_lengths(readings, tensions),
                               scales * readings * stretch, rtol=1e-15)
    np.testing.assert_allclose(robot.measured_lengths(readings), scales * readings, rtol=1e-15)
    assert robot.measured_lengths(readings[0], tensions[0]).shape == (robot.n,)
    with pytest.raises(ValueError, match='readings must have shape'):
        robot.measured_lengths(readings[:, :3])
