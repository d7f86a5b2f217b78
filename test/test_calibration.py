"""Calibration core: parameter derivatives, the Schur-complement step, identifiability, fits."""

import dataclasses

import numpy as np
import pytest
import yaml

from cdpr_dq.estimation import calibration as cal
from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.kernel import calibration as kernel_calibration
from cdpr_dq.kernel import kernel_input
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.simulation import measured_readings, stretching_tensions

ALL = ('length_offsets', 'frame_anchors', 'platform_anchors')


@pytest.fixture(scope='module')
def lab(config_dir):
    """Return the lab robot."""
    return CableRobot.from_yaml(config_dir / 'lab_frame.yaml')


@pytest.fixture(scope='module')
def cogiro(config_dir):
    """Return CoGiRo."""
    return CableRobot.from_yaml(config_dir / 'cogiro.yaml')


def random_poses(robot, count, seed, max_angle=0.35, fraction=0.9):
    """Return ``count`` poses uniform in the shrunk workspace, rotation vectors up to max."""
    rng = np.random.default_rng(seed)
    centre = 0.5 * (robot.workspace_min + robot.workspace_max)
    half = 0.5 * (robot.workspace_max - robot.workspace_min) * fraction
    positions = rng.uniform(centre - half, centre + half, (count, 3))
    rotations = rng.uniform(-max_angle, max_angle, (count, 3))
    return dq.from_quaternion_translation(dq.quaternion_from_rotation_vector(rotations),
                                          positions)


def perturbed(robot, seed, anchors=5e-3, offsets=0.02):
    """Return the robot with anchors moved by up to ±anchors and offsets by up to ±offsets."""
    rng = np.random.default_rng(seed)
    n = robot.n
    return dataclasses.replace(
        robot, frame_anchors=robot.frame_anchors + rng.uniform(-anchors, anchors, (n, 3)),
        platform_anchors=robot.platform_anchors + rng.uniform(-anchors, anchors, (n, 3)),
        length_offsets=robot.length_offsets + rng.uniform(-offsets, offsets, n))


def kernel_rows(robot, poses, positions, tensions=None):
    """Return (residual, Λ, derivative blocks) of the kernel's calibration rows."""
    count, n = positions.shape
    residual = np.empty((count, n))
    lam = np.empty((count, n, 6))
    blocks = np.empty((count, n, kernel_calibration.DERIVATIVE_COLUMNS))
    tensions = np.zeros((count, n)) if tensions is None else tensions
    kernel_calibration.calibration_rows(
        kernel_input(robot.kernel_model), kernel_input(poses), kernel_input(positions),
        kernel_input(tensions), residual, lam, blocks)
    return residual, lam, blocks


def static_readings(robot, poses, noise, seed):
    """Return (winch readings, tensions) of ``robot`` held still at ``poses``, noisy lengths."""
    tensions = stretching_tensions(robot, poses, np.zeros((len(poses), 6)))
    readings, _ = measured_readings(robot, poses, np.zeros((len(poses), 6)), tensions, noise,
                                    0.0, np.random.default_rng(seed))
    return readings, tensions


def pulley_robot(robot, radius=0.05):
    """Return ``robot`` with swivelling pulleys, axes up at the top anchors, down below."""
    axes = np.where(robot.frame_anchors[:, 2:] > 1.0, 1.0, -1.0) * np.array([0, 0, 1.0])
    return dataclasses.replace(robot, pulley_radii=np.full(robot.n, radius), pulley_axes=axes)


# ----------------------------------------------------------------------------------------------
# Derivatives against finite differences


@pytest.mark.parametrize('name, pulleys, elastic', [
    ('lab', False, False), ('cogiro', False, False), ('lab', True, False),
    ('cogiro', False, True)])
def test_parameter_derivatives_match_central_differences(name, pulleys, elastic, request):
    robot = perturbed(request.getfixturevalue(name), 3)
    robot = pulley_robot(robot) if pulleys else robot
    if not elastic:
        robot = dataclasses.replace(robot, cable_stiffness=None)
    poses = random_poses(robot, 7, 4)
    rng = np.random.default_rng(5)
    positions = robot.lengths(poses) + rng.normal(0.0, 0.01, (7, robot.n))
    tensions = rng.uniform(100.0, 2000.0, (7, robot.n)) if elastic else None
    scales = 1.0 + rng.uniform(-0.01, 0.01, robot.n)
    robot = dataclasses.replace(robot, position_scales=scales)
    residual, lam, blocks = kernel_rows(robot, poses, positions, tensions)
    # The measured length s q (1 + T/EA), written out independently of the kernel.
    stretch = 1.0 if tensions is None else 1.0 + tensions / robot.cable_stiffness
    np.testing.assert_allclose(residual, robot.lengths(poses) - scales * positions * stretch,
                               atol=1e-12)
    np.testing.assert_allclose(lam, robot.jacobian(poses), atol=1e-14)
    step = 1e-6
    for name, (start, stop) in (('frame_anchors', kernel_calibration.FRAME_ANCHOR_COLUMNS),
                                ('platform_anchors',
                                 kernel_calibration.PLATFORM_ANCHOR_COLUMNS)):
        for i in range(robot.n):
            for axis in range(3):
                moved = []
                for sign in (1.0, -1.0):
                    points = getattr(robot, name).copy()
                    points[i, axis] += sign * step
                    moved.append(dataclasses.replace(robot, **{name: points}).lengths(poses))
                numeric = (moved[0] - moved[1])[:, i] / (2 * step)
                np.testing.assert_allclose(blocks[:, i, start + axis], numeric, atol=1e-8)
    for i in range(robot.n):
        offsets = robot.length_offsets.copy()
        offsets[i] += step
        numeric = (dataclasses.replace(robot, length_offsets=offsets).lengths(poses)
                   - robot.lengths(poses))[:, i] / step
        np.testing.assert_allclose(blocks[:, i, kernel_calibration.OFFSET_COLUMN], numeric,
                                   atol=1e-8)
    if robot.pulley_radii is not None:
        for i in range(robot.n):
            moved = []
            for sign in (1.0, -1.0):
                radii = robot.pulley_radii.copy()
                radii[i] += sign * step
                moved.append(dataclasses.replace(robot, pulley_radii=radii).lengths(poses))
            numeric = (moved[0] - moved[1])[:, i] / (2 * step)
            np.testing.assert_allclose(blocks[:, i, kernel_calibration.RADIUS_COLUMN], numeric,
                                       atol=1e-8)
    # r_i = L_i + offset_i − s_i q_i (1 + T_i/EA_i) is linear in s_i: a finite difference is
    # exact.
    bumped, _, _ = kernel_rows(dataclasses.replace(robot, position_scales=scales + step), poses,
                               positions, tensions)
    np.testing.assert_allclose(blocks[:, :, kernel_calibration.SCALE_COLUMN],
                               (bumped - residual) / step, atol=1e-8)


def test_layout_jacobian_is_the_derivative_of_the_residual_vector(lab):
    robot = perturbed(lab, 8)
    layout = cal.ParameterLayout(cal.free_kinds(ALL), robot.cable_names)
    poses = random_poses(robot, 5, 9)
    positions = robot.lengths(poses) + 0.003
    p = layout.values(robot)
    positions = cal.Readings.of(positions)
    point = cal._evaluate(layout, robot, p, kernel_input(poses), positions)
    assert point.jacobian.shape == (5, robot.n, layout.size)
    step = 1e-6
    for k in range(layout.size):
        delta = np.zeros(layout.size)
        delta[k] = step
        ahead = cal._evaluate(layout, robot, p + delta, poses, positions).residual
        behind = cal._evaluate(layout, robot, p - delta, poses, positions).residual
        np.testing.assert_allclose(point.jacobian[:, :, k], (ahead - behind) / (2 * step),
                                   atol=1e-8, err_msg=layout.labels()[k])
    assert layout.labels()[:2] == ['length_offsets[c1]', 'length_offsets[c2]']
    assert layout.labels()[8:11] == ['frame_anchors[c1].x', 'frame_anchors[c1].y',
                                     'frame_anchors[c1].z']


def test_schur_step_equals_the_dense_damped_solve(lab):
    robot = perturbed(lab, 10)
    layout = cal.ParameterLayout(cal.free_kinds(ALL), robot.cable_names)
    poses = random_poses(robot, 12, 11)
    positions = cal.Readings.of(robot.lengths(poses) + np.random.default_rng(12).normal(
        0, 1e-3, (12, robot.n)))
    point = cal._evaluate(layout, lab, layout.values(lab), kernel_input(poses), positions)
    mu = 0.3
    dp, theta, predicted = cal._step(point, mu, np.eye(layout.size), False)
    # Dense: unknowns (p, θ_1..θ_N), J = [J_p | blockdiag(Λ_k)], Marquardt-damped per block.
    count, n, size = point.jacobian.shape
    dense = np.zeros((count * n, size + 6 * count))
    dense[:, :size] = point.jacobian.reshape(-1, size)
    for k in range(count):
        dense[k * n:(k + 1) * n, size + 6 * k:size + 6 * (k + 1)] = point.lam[k]
    normal = dense.T @ dense
    damped = normal + mu * np.diag(np.diag(normal))
    solution = np.linalg.solve(damped, -dense.T @ point.residual.ravel())
    np.testing.assert_allclose(dp, solution[:size], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(theta.ravel(), solution[size:], rtol=1e-7, atol=1e-12)
    change = dense @ solution
    assert predicted == pytest.approx(-(point.residual.ravel() @ change) - 0.5 * change @ change,
                                      rel=1e-8)


def test_reduced_jacobian_is_blind_to_pose_changes(lab):
    layout = cal.ParameterLayout(cal.free_kinds(ALL), lab.cable_names)
    poses = random_poses(lab, 6, 13)
    point = cal._evaluate(layout, lab, layout.values(lab), kernel_input(poses),
                          cal.Readings.of(lab.lengths(poses)))
    reduced = cal.reduced_jacobian(point, with_truth=False).reshape(6, lab.n, -1)
    assert np.abs(np.einsum('kia,kip->kap', point.lam, reduced)).max() < 1e-12
    np.testing.assert_array_equal(cal.reduced_jacobian(point, with_truth=True),
                                  point.jacobian.reshape(6 * lab.n, -1))


# ----------------------------------------------------------------------------------------------
# Identifiability on constructed cases


def _identifiability(robot, poses, names, with_truth):
    layout = cal.ParameterLayout(cal.free_kinds(names), robot.cable_names)
    point = cal._evaluate(layout, robot, layout.values(robot), kernel_input(poses),
                          cal.Readings.of(robot.lengths(poses)))
    gauges = [] if with_truth else cal.gauges(layout, robot)
    return layout, cal.identifiability(cal.reduced_jacobian(point, with_truth), layout, gauges)


def test_common_frame_anchor_motion_is_unobservable_without_truth(lab):
    layout, report = _identifiability(lab, random_poses(lab, 100, 14),
                                      ('length_offsets', 'frame_anchors'), False)
    assert report.rank == layout.size - 6
    assert report.undetermined == []
    assert report.unobservable == [
        'a common shift of all frame anchors is unobservable without a truth topic (it only '
        'moves the world frame)',
        'a common rotation of all frame anchors is unobservable without a truth topic (it '
        'only turns the world frame)']
    # The same parameters with the poses known: everything is determined.
    _, known = _identifiability(lab, random_poses(lab, 100, 14),
                                ('length_offsets', 'frame_anchors'), True)
    assert (known.rank, known.unobservable, known.undetermined) == (layout.size, [], [])
    assert np.isfinite(known.condition) and known.condition >= 1.0


def test_both_anchor_sets_have_twelve_gauges_without_truth(lab):
    layout, report = _identifiability(lab, random_poses(lab, 150, 15), ALL, False)
    assert report.rank == layout.size - 12
    assert len(report.unobservable) == 4
    assert report.undetermined == []
    assert any('platform anchors' in text and 'shift' in text for text in report.unobservable)
    assert report.singular_values[report.rank - 1] > 1e3 * report.singular_values[report.rank]


def test_pulleys_see_the_tilt_of_the_frame_anchors_weakly_and_it_is_held(cogiro):
    # CoGiRo's swivel axes are all vertical and not calibrated: a turn of every frame anchor
    # about the vertical is still a gauge, a tilt changes the lengths over the pulleys (by
    # their arcs, weakly). Ten exact gauges, and the whole turn held all the same.
    layout, report = _identifiability(cogiro, random_poses(cogiro, 150, 15, fraction=0.5),
                                      ALL, False)
    assert report.rank == layout.size - 10
    assert report.undetermined == []
    assert len(report.unobservable) == 4
    assert report.unobservable[1].startswith('a common rotation of all frame anchors is '
                                             'nearly unobservable without a truth topic')
    tilts = [g for g in cal.gauges(layout, cogiro) if 'nearly' in g.description]
    assert len(tilts) == 1 and tilts[0].always and tilts[0].vectors.shape == (layout.size, 3)


def test_offsets_alone_are_identifiable_without_truth(lab):
    layout, report = _identifiability(lab, random_poses(lab, 60, 16), ('length_offsets',),
                                      False)
    assert (report.rank, report.unobservable, report.undetermined) == (8, [], [])
    assert 'length_offsets' in report.weakest
    assert report.weakest_vector.shape == (8,)


def test_one_orientation_cannot_separate_frame_from_platform_anchors(lab):
    # With R constant, L_i = |t + R b_i − a_i| sees a_i − R b_i only: for every cable the
    # three combinations δa_i = R δb_i are undetermined, even with the poses known.
    rng = np.random.default_rng(17)
    positions = rng.uniform([-1, -0.7, 0.7], [1, 0.7, 1.8], (80, 3))
    poses = dq.from_quaternion_translation(np.tile([1.0, 0, 0, 0], (80, 1)), positions)
    layout, report = _identifiability(lab, poses, ('frame_anchors', 'platform_anchors'), True)
    assert report.rank == layout.size - 3 * lab.n
    assert len(report.undetermined) == 3 * lab.n
    assert sorted(report.drop) == ['frame_anchors', 'platform_anchors']
    with pytest.raises(cal.CalibrationError) as error:
        cal.calibrate(lab, lab.lengths(poses), cal.free_kinds(('frame_anchors',
                                                               'platform_anchors')), poses)
    message = str(error.value)
    assert message.startswith('rank-deficient: the data cannot determine 24 combinations')
    assert 'drop frame_anchors or platform_anchors from --free' in message
    assert '\n' not in message


def test_describe_names_the_leading_terms():
    text = cal.describe(np.array([0.0, -0.7, 0.7, 0.05]), ['a', 'b', 'c', 'd'])
    assert text in ('-1 b + 1 c', '1 c - 1 b')


# ----------------------------------------------------------------------------------------------
# Pose selection


def test_well_spread_picks_the_extremes_first():
    features = np.linspace(0.0, 1.0, 101)[:, None] * np.ones((1, 3))
    chosen = cal.well_spread(features, 3)
    np.testing.assert_array_equal(chosen, [0, 50, 100])
    np.testing.assert_array_equal(cal.well_spread(features, 500), np.arange(101))
    rng = np.random.default_rng(18)
    cloud = rng.normal(size=(2000, 7))
    subset = cal.well_spread(cloud, 50)
    assert len(set(subset.tolist())) == 50

    def coverage(rows):
        # The largest distance from any point to the subset.
        return np.max(np.min(np.linalg.norm(cloud[:, None] - cloud[rows][None], axis=2),
                             axis=1))
    assert coverage(subset) < coverage(rng.choice(2000, 50, replace=False))


def test_pose_features_measure_rotation_at_the_characteristic_length():
    pose = dq.from_quaternion_translation([1.0, 0, 0, 0], [0.0, 0.0, 1.0])
    turned = dq.from_quaternion_translation(dq.quaternion_from_rotation_vector([0, 0, 0.01]),
                                            [0.0, 0.0, 1.0])
    features = cal.pose_features(np.stack([pose, turned, -turned]), 0.5)
    assert np.linalg.norm(features[1] - features[0]) == pytest.approx(0.5 * 0.01, rel=1e-4)
    np.testing.assert_allclose(features[1], features[2])


# ----------------------------------------------------------------------------------------------
# Fits on simulated recordings


def test_truth_recovers_every_perturbed_parameter_within_its_stddev(lab):
    true_robot = perturbed(lab, 19)
    poses = random_poses(lab, 300, 20)
    rng = np.random.default_rng(21)
    positions = true_robot.lengths(poses) + rng.normal(0.0, 1e-4, (300, lab.n))
    result = cal.calibrate(lab, positions, cal.free_kinds(ALL), truth=poses)
    error = result.values - result.layout.values(true_robot)
    assert result.with_truth and result.held.shape[1] == 0
    assert result.identifiability.rank == result.layout.size
    # Estimation errors of a Gaussian fit: within 4.5 standard deviations, and its noise.
    assert np.max(np.abs(error) / result.stddev) < 4.5
    assert result.noise == pytest.approx(1e-4, rel=0.1)
    assert np.all(result.rms_after < 1.3e-4) and np.all(result.rms_before > 1e-3)
    anchors = result.layout.slices()
    assert np.max(np.abs(error[anchors['frame_anchors']])) < 1e-3
    assert np.max(np.abs(error[anchors['platform_anchors']])) < 1e-3
    loaded = result.robot
    np.testing.assert_allclose(loaded.frame_anchors.ravel(),
                               result.values[anchors['frame_anchors']])


def test_offsets_alone_are_recovered_without_truth(cogiro):
    # CoGiRo's full model: pulleys, winch readings in radians, cables stretched by their
    # tensions (centimetres), which the recording holds as efforts.
    true_robot = perturbed(cogiro, 22, anchors=0.0)
    poses = random_poses(cogiro, 200, 23, max_angle=0.25, fraction=0.5)
    positions, tensions = static_readings(true_robot, poses, 1e-4, 24)
    stretch = true_robot.lengths(poses) * (1.0 - 1.0 / (1.0 + tensions / cogiro.cable_stiffness))
    assert np.max(stretch) > 0.01
    result = cal.calibrate(cogiro, positions, cal.default_free(with_truth=False),
                           tensions=tensions)
    # Forward kinematics with the nominal robot puts three of these poses 60-80 cm off; the
    # re-seeded fit brings every one back (none is left out as an outlier).
    np.testing.assert_array_equal(result.kept, np.arange(200))
    error = result.values - true_robot.length_offsets
    assert np.max(np.abs(error)) < 0.2e-3
    assert np.max(np.abs(error) / result.stddev) < 4.5
    assert result.identifiability.unobservable == []
    # The fitted poses are the true ones to the noise level.
    assert np.max(np.linalg.norm(dq.translation(result.poses) - dq.translation(poses),
                                 axis=1)) < 2e-3


def test_a_glitch_is_left_out(lab):
    true_robot = perturbed(lab, 31)
    poses = random_poses(lab, 200, 32)
    positions = true_robot.lengths(poses) + np.random.default_rng(33).normal(
        0.0, 1e-4, (200, lab.n))
    positions[17, 3] += 0.05  # an encoder glitch: one cable 5 cm off in one message
    result = cal.calibrate(lab, positions, cal.free_kinds(ALL), truth=poses)
    np.testing.assert_array_equal(result.kept, np.delete(np.arange(200), 17))
    assert result.count == 200
    error = result.values - result.layout.values(true_robot)
    assert np.max(np.abs(error) / result.stddev) < 4.5


def test_whole_geometry_without_truth_is_recovered_up_to_the_gauges(lab):
    true_robot = perturbed(lab, 25)
    poses = random_poses(lab, 400, 26)
    positions = true_robot.lengths(poses) + np.random.default_rng(27).normal(
        0.0, 1e-4, (400, lab.n))
    result = cal.calibrate(lab, positions, cal.free_kinds(ALL))
    assert len(result.identifiability.unobservable) == 4
    assert result.held.shape == (result.layout.size, 12)
    change = result.values - result.initial
    # Held at the nominal values: the steps never move along the (nominal) gauge directions.
    assert np.abs(result.held.T @ change).max() < 1e-9
    error = result.identifiable_part(result.values - result.layout.values(true_robot))
    assert np.max(np.abs(error) / result.stddev) < 4.5
    assert result.noise == pytest.approx(1e-4, rel=0.1)


def test_position_scales_and_pulley_anchors_are_recovered_with_truth(lab):
    nominal = pulley_robot(lab)
    rng = np.random.default_rng(34)
    true_robot = dataclasses.replace(
        perturbed(nominal, 35), position_scales=1.0 + rng.uniform(-0.002, 0.002, lab.n))
    poses = random_poses(lab, 300, 36)
    # What the winches read: lengths over the scales.
    positions = (true_robot.lengths(poses) + rng.normal(0.0, 1e-4, (300, lab.n))) \
        / true_robot.position_scales
    names = ALL + ('position_scales',)
    result = cal.calibrate(nominal, positions, cal.free_kinds(names), truth=poses)
    error = result.values - result.layout.values(true_robot)
    assert np.max(np.abs(error) / result.stddev) < 4.5
    scales = result.layout.slices()['position_scales']
    assert np.max(np.abs(error[scales])) < 1e-4
    np.testing.assert_array_equal(result.robot.pulley_radii, nominal.pulley_radii)


def test_pulley_radii_are_recovered_with_the_offsets(lab):
    nominal = pulley_robot(lab, radius=0.05)
    rng = np.random.default_rng(43)
    true_robot = dataclasses.replace(
        perturbed(nominal, 44, anchors=0.0),
        pulley_radii=0.05 + rng.uniform(-0.01, 0.01, lab.n))
    poses = random_poses(lab, 300, 45)
    positions = true_robot.lengths(poses) + rng.normal(0.0, 1e-4, (300, lab.n))
    result = cal.calibrate(nominal, positions,
                           cal.free_kinds(('length_offsets', 'pulley_radii')), truth=poses)
    error = result.values - result.layout.values(true_robot)
    assert np.max(np.abs(error) / result.stddev) < 4.5
    radii = result.layout.slices()['pulley_radii']
    assert np.max(np.abs(error[radii])) < 1e-3
    np.testing.assert_allclose(result.robot.pulley_radii, result.values[radii], rtol=0)


def test_the_common_scale_is_held_without_truth(lab):
    true_robot = perturbed(lab, 37)
    poses = random_poses(lab, 300, 38)
    positions = true_robot.lengths(poses) + np.random.default_rng(39).normal(
        0.0, 1e-4, (300, lab.n))
    result = cal.calibrate(lab, positions, cal.free_kinds(ALL + ('position_scales',)))
    assert result.identifiability.unobservable[-1].startswith(
        'a common scale of the anchors, offsets and position scales is unobservable')
    assert result.held.shape[1] == 13
    # Held: the robot does not shrink to fit the noise (the scales stay near 1).
    scales = result.values[result.layout.slices()['position_scales']]
    assert np.max(np.abs(scales - 1.0)) < 1e-3
    assert result.noise == pytest.approx(1e-4, rel=0.15)


def test_too_few_poses_and_a_non_redundant_robot_are_refused(lab):
    poses = random_poses(lab, 20, 28)
    with pytest.raises(cal.CalibrationError, match='too few poses: 20 for 56 free parameters '
                                                   'on 8 cables; need at least 56'):
        cal.calibrate(lab, lab.lengths(poses), cal.free_kinds(ALL))
    assert cal.minimum_poses(8, 56, with_truth=True) == 14
    six = lab.subset(np.arange(8) < 6)
    with pytest.raises(cal.CalibrationError, match='no redundant cable'):
        cal.calibrate(six, six.lengths(poses), cal.default_free(False))


def test_a_fit_that_cannot_finish_says_so(lab):
    poses = random_poses(lab, 100, 29)
    positions = perturbed(lab, 30).lengths(poses)
    with pytest.raises(cal.CalibrationError, match='did not converge in 1 iterations'):
        cal.calibrate(lab, positions, cal.free_kinds(ALL), truth=poses, max_iterations=1)


def test_elastic_cables_need_their_tensions(config_dir):
    robot = CableRobot.from_yaml(config_dir / 'lab_pulleys.yaml')
    true_robot = perturbed(robot, 40, anchors=0.0)
    poses = random_poses(robot, 150, 41)
    positions, tensions = static_readings(true_robot, poses, 1e-4, 42)
    offsets = cal.free_kinds(('length_offsets',))
    with pytest.raises(cal.CalibrationError, match=r'^the readings: no tensions '
                       r'\(JointState.effort\) but the robot.s cables are elastic'):
        cal.calibrate(robot, positions, offsets, truth=poses)
    result = cal.calibrate(robot, positions, offsets, truth=poses, tensions=tensions)
    error = result.values - true_robot.length_offsets
    assert np.max(np.abs(error)) < 0.1e-3
    assert np.max(np.abs(error) / result.stddev) < 4.5
    # Why: the same fit with the stretch left out puts it into the offsets.
    rigid = dataclasses.replace(robot, cable_stiffness=None)
    ignored = cal.calibrate(rigid, positions, offsets, truth=poses)
    assert np.max(np.abs(ignored.values - true_robot.length_offsets)) > 1e-3


def test_free_parameters_the_robot_lacks_are_refused(lab):
    with pytest.raises(cal.CalibrationError, match='--free pulley_radii: lab.yaml has no '
                                                   'pulley_radii'):
        cal.check_free(lab, cal.free_kinds(('pulley_radii',)), 'lab.yaml')
    cal.check_free(pulley_robot(lab), cal.free_kinds(('pulley_radii',)), 'lab.yaml')
    # A file without scales means scales of 1: they may be calibrated (and the key added).
    cal.check_free(lab, cal.free_kinds(('position_scales',)), 'lab.yaml')
    np.testing.assert_array_equal(
        cal.current_values(lab, cal.KINDS_BY_NAME['position_scales']), np.ones((8, 1)))
    with pytest.raises(cal.CalibrationError, match='unknown parameter anchors'):
        cal.free_kinds(('anchors',))
    assert [k.name for k in cal.default_free(True)] == ['length_offsets', 'frame_anchors']
    assert [k.name for k in cal.default_free(False)] == ['length_offsets']


# ----------------------------------------------------------------------------------------------
# The calibrated file


@pytest.mark.parametrize('name', ['lab_frame.yaml', 'cogiro.yaml'])
def test_calibrated_file_keeps_everything_but_the_calibrated_values(name, config_dir, tmp_path):
    path = config_dir / name
    original = path.read_text(encoding='utf-8')
    robot = CableRobot.from_yaml(path)
    updates = {'length_offsets': np.linspace(-0.02, 0.02, robot.n),
               'frame_anchors': robot.frame_anchors + 1.234567e-3}
    text = cal.calibrated_file_text(original, str(path), updates, ['Calibrated', 'by test'])
    cal.check_calibrated_text(original, text, 'out.yaml', updates)
    assert text.startswith('# Calibrated\n# by test\n')
    assert original.splitlines()[0] in text  # the file's own comments are kept
    out = tmp_path / 'out.yaml'
    out.write_text(text, encoding='utf-8')
    loaded = CableRobot.from_yaml(out, strict=True)
    np.testing.assert_allclose(loaded.length_offsets, updates['length_offsets'], atol=1e-7)
    np.testing.assert_allclose(loaded.frame_anchors, updates['frame_anchors'], atol=1e-7)
    before = yaml.safe_load(original)['/**']['ros__parameters']
    after = yaml.safe_load(text)['/**']['ros__parameters']
    assert set(after) == set(before) | {'length_offsets'}
    for key in set(before) - set(updates):
        assert after[key] == before[key], key
    assert max(len(line) for line in text.splitlines()) <= 99


def test_block_sequences_and_tiny_numbers_are_written_as_numbers():
    original = ('/**:\n  ros__parameters:\n    cable_names: [a, b, c, d, e, f]\n'
                '    length_offsets:\n    - 0.0\n    - 0.0\n    - 0.0\n    - 0.0\n    - 0.0\n'
                '    - 0.0\n    frame_anchors: ['
                + ', '.join(str(float(k)) for k in range(18)) + ']\n'
                '    platform_anchors: [' + ', '.join(str(0.1 * k) for k in range(18)) + ']\n')
    updates = {'length_offsets': np.array([1e-8, -1e-8, 2e-7, -0.0, 3.0, 1e-4])}
    text = cal.calibrated_file_text(original, 'x.yaml', updates, [])
    cal.check_calibrated_text(original, text, 'x.yaml', updates)
    values = yaml.safe_load(text)['/**']['ros__parameters']['length_offsets']
    assert all(isinstance(v, float) for v in values)
    np.testing.assert_allclose(values, [0.0, 0.0, 2e-7, 0.0, 3.0, 1e-4])
    assert cal.number_text(1e-7) == '0.0000001' and cal.number_text(-2.5) == '-2.5'


def test_a_changed_key_is_caught(config_dir):
    original = (config_dir / 'lab_frame.yaml').read_text(encoding='utf-8')
    broken = original.replace('characteristic_length: 0.3', 'characteristic_length: 0.4')
    with pytest.raises(cal.CalibrationError, match='changed characteristic_length'):
        cal.check_calibrated_text(original, broken, 'out.yaml', {})
