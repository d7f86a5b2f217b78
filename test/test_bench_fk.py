"""
Tests of ``cdpr-dq bench fk``: protocol data, baselines, and a tiny run of every code path.

No timing is checked: the benchmark reports times, the tests check that what it measures is
right (feasibility against scipy's LP and QP solvers, Jacobians against central differences,
every solver recovering known poses) and that the results have the documented structure.
"""

import argparse
import math

import numpy as np
import pytest

from cdpr_dq.algebra import dualquat
from cdpr_dq.bench import fk as bench_fk
from cdpr_dq.bench import fk_baselines, fk_protocol
from cdpr_dq.cli.errors import CliError
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot

scipy_optimize = pytest.importorskip('scipy.optimize')


@pytest.fixture(scope='module')
def cogiro() -> CableRobot:
    return CableRobot.from_yaml(config_path('cogiro.yaml')).point_model()


@pytest.fixture(scope='module')
def geometry(cogiro) -> fk_baselines.CableGeometry:
    return fk_baselines.CableGeometry(np.asarray(cogiro.frame_anchors),
                                      np.asarray(cogiro.platform_anchors),
                                      np.asarray(cogiro.length_offsets))


def _central_difference(function, x, step=1e-6):
    return np.stack([(function(x + step * e) - function(x - step * e)) / (2 * step)
                     for e in np.eye(len(x))], axis=-1)


def _random_poses(rng, count):
    position = rng.uniform(fk_protocol.POSITION_LOW, fk_protocol.POSITION_HIGH, (count, 3))
    euler = rng.uniform(-fk_protocol.EULER_LIMIT, fk_protocol.EULER_LIMIT, (count, 3))
    return position, euler


# ----------------------------------------------------------------------------------------------
# Rotations


def test_euler_matrix_and_quaternion_are_the_same_rotation():
    rng = np.random.default_rng(1)
    euler = rng.uniform(-1.5, 1.5, (50, 3))
    matrix = fk_protocol.rotation_from_euler_zyx(euler)
    quaternion = fk_protocol.quaternion_from_euler_zyx(euler)
    np.testing.assert_allclose(matrix, dualquat.rotation_matrix_from_quaternion(quaternion),
                               atol=1e-14)
    axis = np.eye(3)
    single = [(math.cos(a) * (np.eye(3) - np.outer(k, k)) + np.outer(k, k)
               + math.sin(a) * np.cross(np.eye(3), k)) for a, k in
              zip(euler[0], (axis[2], axis[1], axis[0]))]
    np.testing.assert_allclose(matrix[0], single[0] @ single[1] @ single[2], atol=1e-14)


def test_quaternion_angle_against_rotation_matrices():
    rng = np.random.default_rng(2)
    q_a = fk_protocol.quaternion_from_euler_zyx(rng.uniform(-1, 1, (40, 3)))
    q_b = fk_protocol.quaternion_from_euler_zyx(rng.uniform(-1, 1, (40, 3)))
    relative = np.einsum('nji,njk->nik', dualquat.rotation_matrix_from_quaternion(q_a),
                         dualquat.rotation_matrix_from_quaternion(q_b))
    expected = np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1))
    np.testing.assert_allclose(fk_protocol.quaternion_angle(q_a, -q_b), expected, atol=1e-7)
    assert fk_protocol.quaternion_angle(q_a[0], q_a[0]) == 0.0


def test_rotation_vector_round_trip_and_rodrigues():
    rng = np.random.default_rng(3)
    rotvec = rng.uniform(-1.7, 1.7, (30, 3)) * np.array([[1.0]] * 29 + [[1e-9]])
    quaternion = fk_baselines.quaternion_from_rotation_vector(rotvec)
    np.testing.assert_allclose(fk_baselines.rotation_vector_from_quaternion(-quaternion),
                               rotvec, atol=1e-12)
    np.testing.assert_allclose(fk_baselines.rotation_from_rotation_vector(rotvec),
                               dualquat.rotation_matrix_from_quaternion(quaternion), atol=1e-14)


@pytest.mark.parametrize('scale', [1.0, 1e-6])
def test_left_jacobian_moves_rotation_in_world_frame(scale):
    rng = np.random.default_rng(4)
    rotvec, direction = scale * rng.normal(size=3), rng.normal(size=3)
    step = 1e-6
    rotation = fk_baselines.rotation_from_rotation_vector(rotvec)
    derivative = (fk_baselines.rotation_from_rotation_vector(rotvec + step * direction)
                  - fk_baselines.rotation_from_rotation_vector(rotvec - step * direction)) / (
        2 * step)
    omega = fk_baselines.left_jacobian(rotvec) @ direction
    np.testing.assert_allclose(derivative, np.cross(omega, rotation.T).T, atol=1e-8)


# ----------------------------------------------------------------------------------------------
# Protocol: feasibility, tensions, lengths


def test_minimum_norm_tensions_match_scipy_lp_and_qp(cogiro):
    rng = np.random.default_rng(5)
    position, euler = _random_poses(rng, 40)
    matrix = fk_protocol.equilibrium_matrix(np.asarray(cogiro.frame_anchors),
                                            np.asarray(cogiro.platform_anchors),
                                            fk_protocol.rotation_from_euler_zyx(euler), position)
    gravity = fk_protocol.gravity_wrench()
    tensions, feasible = fk_protocol.minimum_norm_tensions(matrix, gravity)
    bounds = [(fk_protocol.TENSION_MIN, fk_protocol.TENSION_MAX)] * 8
    assert 0 < np.count_nonzero(feasible) < len(feasible)
    for k in range(len(feasible)):
        lp = scipy_optimize.linprog(np.zeros(8), A_eq=matrix[k], b_eq=-gravity, bounds=bounds,
                                    method='highs')
        assert (lp.status == 0) == feasible[k], k
        if not feasible[k]:
            assert np.all(np.isnan(tensions[k]))
            continue
        np.testing.assert_allclose(matrix[k] @ tensions[k], -gravity, atol=1e-6)
        assert np.all(tensions[k] >= fk_protocol.TENSION_MIN - 1e-9)
        assert np.all(tensions[k] <= fk_protocol.TENSION_MAX + 1e-9)
        if k >= 15:
            continue
        qp = scipy_optimize.minimize(
            lambda f: f @ f, lp.x, jac=lambda f: 2 * f, bounds=bounds, method='SLSQP',
            constraints=[{'type': 'eq', 'fun': lambda f, k=k: matrix[k] @ f + gravity,
                          'jac': lambda f, k=k: matrix[k]}],
            options={'ftol': 1e-16, 'maxiter': 1000})
        np.testing.assert_allclose(tensions[k], qp.x, atol=1e-3)


def test_equilibrium_matrix_is_minus_cable_wrench_of_the_robot(cogiro):
    rng = np.random.default_rng(6)
    position, euler = _random_poses(rng, 5)
    poses = dualquat.from_quaternion_translation(fk_protocol.quaternion_from_euler_zyx(euler),
                                                 position)
    tensions = rng.uniform(10, 1000, (5, 8))
    matrix = fk_protocol.equilibrium_matrix(np.asarray(cogiro.frame_anchors),
                                            np.asarray(cogiro.platform_anchors),
                                            fk_protocol.rotation_from_euler_zyx(euler), position)
    force, torque = np.split(np.einsum('bij,bj->bi', matrix, tensions), 2, axis=-1)
    expected_force = np.zeros((5, 3))
    expected_torque = np.zeros((5, 3))
    for k in range(5):
        for i in range(8):
            arm = fk_protocol.rotation_from_euler_zyx(euler[k]) @ cogiro.platform_anchors[i]
            pull = cogiro.frame_anchors[i] - (position[k] + arm)
            pull *= tensions[k, i] / np.linalg.norm(pull)
            expected_force[k] += pull
            expected_torque[k] += np.cross(arm, pull)
    np.testing.assert_allclose(force, expected_force, atol=1e-9)
    np.testing.assert_allclose(torque, expected_torque, atol=1e-9)
    assert np.all(np.isfinite(poses))


def test_sampled_poses_follow_the_protocol(cogiro):
    rng = np.random.default_rng(7)
    sample = fk_protocol.sample_feasible_poses(
        np.asarray(cogiro.frame_anchors), np.asarray(cogiro.platform_anchors),
        np.asarray(cogiro.length_offsets), 50, rng, chunk=64)
    assert sample.position.shape == (50, 3) and sample.drawn >= 50
    assert np.all(sample.position >= fk_protocol.POSITION_LOW)
    assert np.all(sample.position <= fk_protocol.POSITION_HIGH)
    assert np.all(np.abs(sample.euler) <= fk_protocol.EULER_LIMIT)
    poses = dualquat.from_quaternion_translation(sample.quaternion, sample.position)
    np.testing.assert_allclose(sample.lengths, cogiro.lengths(poses), atol=1e-12)
    matrix = fk_protocol.equilibrium_matrix(
        np.asarray(cogiro.frame_anchors), np.asarray(cogiro.platform_anchors),
        fk_protocol.rotation_from_euler_zyx(sample.euler), sample.position)
    np.testing.assert_allclose(np.einsum('bij,bj->bi', matrix, sample.tensions),
                               -np.broadcast_to(fk_protocol.gravity_wrench(), (50, 6)),
                               atol=1e-6)


def test_sampling_stops_when_nothing_is_feasible(cogiro):
    # Frame anchors below the whole box: the cables cannot hold the payload up.
    low_anchors = np.asarray(cogiro.frame_anchors) - [0.0, 0.0, 20.0]
    with pytest.raises(RuntimeError, match='no statically feasible pose'):
        fk_protocol.sample_feasible_poses(low_anchors, np.asarray(cogiro.platform_anchors),
                                          np.zeros(8), 5, np.random.default_rng(0), chunk=32)


def test_noisy_lengths_are_stretched_and_noisy():
    rng = np.random.default_rng(8)
    count = 4000
    tensions = rng.uniform(10, 6000, (count, 8))
    geometric = rng.uniform(2, 12, (count, 8))
    sample = fk_protocol.PoseSample(position=np.zeros((count, 3)), euler=np.zeros((count, 3)),
                                    quaternion=np.tile([1.0, 0, 0, 0], (count, 1)),
                                    tensions=tensions, lengths=geometric + 0.5, drawn=count)
    noisy = fk_protocol.noisy_lengths(sample, np.full(8, 0.5), rng)
    strain = tensions / (35e9 * 8.205e-6)
    residual = noisy - 0.5 - geometric / (1 + strain)
    assert abs(np.mean(residual)) < 4 * 0.005 / math.sqrt(residual.size)
    assert abs(np.std(residual) / 0.005 - 1) < 0.03


# ----------------------------------------------------------------------------------------------
# Baselines


def test_baseline_jacobians_against_central_differences(geometry):
    rng = np.random.default_rng(9)
    lm = fk_baselines.EulerLM(geometry)
    problem = fk_baselines.RotationVectorProblem(geometry)
    for _ in range(5):
        state = np.concatenate([rng.uniform(-3, 3, 3) + [0, 0, 2.5], rng.uniform(-0.6, 0.6, 3)])
        np.testing.assert_allclose(
            lm.jacobian(state), _central_difference(lambda x: lm.residuals(x, 0.0), state),
            atol=1e-8)
        state = np.concatenate([rng.uniform(-0.6, 0.6, 3), rng.uniform(-3, 3, 3) + [0, 0, 2.5]])
        np.testing.assert_allclose(problem.jacobian(state),
                                   _central_difference(problem.residuals, state), atol=1e-8)
    small = np.array([1e-7, -2e-7, 5e-8, 0.5, -0.2, 2.0])
    np.testing.assert_allclose(problem.jacobian(small),
                               _central_difference(problem.residuals, small), atol=1e-8)


def test_euler_lm_recovers_known_poses(cogiro, geometry):
    rng = np.random.default_rng(10)
    position, euler = _random_poses(rng, 30)
    position[:, 2] = np.clip(position[:, 2], 1.0, 4.0)
    lengths = fk_protocol.rigid_lengths(geometry.frame_anchors, geometry.platform_anchors,
                                        geometry.length_offsets,
                                        fk_protocol.rotation_from_euler_zyx(euler), position)
    start = np.concatenate([position + rng.uniform(-0.05, 0.05, (30, 3)),
                            euler + rng.uniform(-0.03, 0.03, (30, 3))], axis=1)
    result = fk_baselines.EulerLM(geometry, tolerance=1e-12).solve(lengths, start)
    assert np.all(result['converged'])
    np.testing.assert_allclose(result['state'][:, :3], position, atol=1e-9)
    np.testing.assert_allclose(result['state'][:, 3:], euler, atol=1e-9)
    single = fk_baselines.EulerLM(geometry).solve(lengths[:1], start[:1])
    np.testing.assert_allclose(single['state'], result['state'][:1], atol=1e-8)


@pytest.mark.parametrize('analytic', [False, True])
def test_scipy_baseline_recovers_known_pose(geometry, analytic):
    truth = np.array([0.2, -0.1, 0.3, 1.0, -0.5, 2.0])
    problem = fk_baselines.RotationVectorProblem(geometry)
    problem.measured = problem.residuals(truth)
    start = truth + np.array([0.02, -0.01, 0.02, 0.05, 0.05, -0.05])
    result = scipy_optimize.least_squares(
        problem.residuals, start, jac=problem.jacobian if analytic else '2-point', method='lm')
    np.testing.assert_allclose(result.x, truth, atol=1e-8)


# ----------------------------------------------------------------------------------------------
# Trajectory and the whole benchmark on tiny sizes


def test_trajectory_peaks_and_workspace(cogiro):
    times, position, euler = bench_fk.trajectory(60.0)
    assert len(times) == 60_000 and times[1] - times[0] == pytest.approx(1e-3)
    speed, rate = bench_fk.measured_peaks(times, position, euler)
    assert 0.9 <= speed <= 1.0 + 1e-3 and 0.9 <= rate <= 1.0 + 1e-3
    assert np.all(position >= cogiro.workspace_min) and np.all(position <= cogiro.workspace_max)
    _, longer, _ = bench_fk.trajectory(61.0)
    np.testing.assert_array_equal(longer[:60_000], position)


def _arguments(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_fk.add_arguments(parser)
    args = parser.parse_args(['--poses', '12', '--duration', '0.05', '--batch', '120',
                              '--loop-subset', '15', '--timing-subset', '2',
                              '--multistart-messages', '300', '--multistart-jumps', '40'])
    for key, value in overrides.items():
        setattr(args, key, value)
    return args


def test_tiny_run_has_every_part_and_recovers_the_truth(tmp_path):
    plot = tmp_path / 'success.png'
    results = bench_fk.run(_arguments(plot=str(plot)))
    track = results['tracking']
    assert track['samples'] == 50
    assert set(track['solvers']) == {'dq_newton', 'scipy_lm_fd', 'scipy_lm_analytic'}
    for row in track['solvers'].values():
        assert row['max_position_error_m'] < 1e-6 and row['max_angle_error_deg'] < 1e-5
        assert 0 < row['median_us'] <= row['p99_us']
    assert track['solvers']['dq_newton']['converged_pct'] == 100.0
    rows = results['robustness']['rows']
    thetas = fk_protocol.THETA_MAX_DEG
    assert len(rows) == 2 * len(thetas) * 3
    assert {(row['case'], row['theta_deg'], row['solver']) for row in rows} == {
        (case, theta, solver) for case in ('noise-free', 'noisy') for theta in thetas
        for solver in ('dq_newton', 'dq_newton+cold_start', 'euler_lm')}
    for row in rows:
        assert 0.0 <= row['success_pct'] <= 100.0
        inside = row['success_start_in_bounds_pct']
        assert math.isnan(inside) or 0.0 <= inside <= 100.0
        assert 1 <= row['mean_iterations'] <= row['p99_iterations'] <= 30
    assert results['robustness']['reference_success_pct']['noise-free'] == 100.0
    for row in rows:
        if row['case'] == 'noise-free':
            assert row['at_reference_pct'] <= row['success_pct']
    small = [row for row in rows if row['theta_deg'] == 2 and row['case'] == 'noise-free']
    assert all(row['success_pct'] >= 50.0 for row in small)
    for name, row in results['batch']['starts'].items():
        assert row['max_batch_vs_loop'] < 1e-9, name
        assert row['batch_poses_per_s'] > 0 and row['loop_poses_per_s'] > 0
    warm = results['batch']['starts']['previous_sample']
    assert warm['max_position_error_m'] < 1e-6 and warm['converged_pct'] == 100.0
    multistart = results['multistart']
    assert [row['robot'] for row in multistart['clean_streams']] == list(
        bench_fk.MULTISTART_ROBOTS)
    for row in multistart['clean_streams']:
        assert row['messages'] == 300 and row['dropped'] == 0
        # The exact Poisson bound: with k = 0 events, P(0 | λN) = 0.05 at λN = ln 20.
        if row['false_triggers'] == 0:
            assert row['false_trigger_rate_upper_95'] == pytest.approx(math.log(20.0) / 300)
    assert {(row['robot'], row['lengths']) for row in multistart['jump_streams']} == {
        (robot, case) for robot in bench_fk.MULTISTART_ROBOTS for case in ('exact', 'noisy')}
    for row in multistart['jump_streams']:
        assert row['published'] + row['dropped'] == 40
        assert row['wrong_pose_rate'] == row['wrong_poses'] / 40
        assert row['wrong_pose_rate_upper_95'] > row['wrong_pose_rate']
        if row['lengths'] == 'exact':
            assert row['max_right_position_error_m'] < 1e-6
    assert all(set(check) == {'measured', 'target', 'pass'}
               for check in results['targets'].values())
    assert 'wrong_poses_exact_jumps_lab_frame' in results['targets']
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert list(tmp_path.iterdir()) == [plot]


def test_bad_options_are_one_line_errors(tmp_path):
    with pytest.raises(CliError, match='--plot'):
        bench_fk.run(_arguments(plot=str(tmp_path / 'x.pdf')))
    with pytest.raises(CliError, match='--plot'):
        bench_fk.run(_arguments(plot=str(tmp_path / 'x.png'), skip_robustness=True))
    parser = argparse.ArgumentParser()
    bench_fk.add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(['--poses', '0'])


LAB = CableRobot.from_yaml(config_path('lab_frame.yaml'))
JUMP_FROM = np.array([0.9819627259380822, -0.12161007159402203, -0.13863980157082711,
                      -0.04170372615905642, 0.037914003518256155, 0.4582588356783041,
                      -0.3352825450925328, 0.6710372556552617])
JUMP_TO = np.array([0.9873654762103331, 0.10884333310900067, -0.10935574157798655,
                    0.036109098709241366, 0.05096187677007652, -0.34030979686687624,
                    0.3855105907153636, 0.7998053792861302])


def test_a_jump_into_a_wrong_minimum_under_5_sigma_is_caught_by_the_multistart():
    """
    Issue 15 item 10, the jump case: exact lengths, a warm start 1.9 m and 28° away.

    Newton from the previous pose converges to a wrong minimum 3.6 cm off whose residual
    (4.7 mm RMS) is under the 5σ limit of the solver's own fallback (σ = 1 mm), so that rule
    publishes it; it is far above the χ² bound of the 2 redundant lengths (σ √(χ²₂/8), about
    1.9 mm), so the estimator runs the multistart and publishes the truth.
    """
    from cdpr_dq.estimation.estimator import (CableStateEstimator, Estimate, EstimatorSettings,
                                              Event)
    from cdpr_dq.estimation.fk import ForwardKinematics
    lengths = LAB.lengths(JUMP_TO)
    old_rule = ForwardKinematics(LAB).solve(lengths, JUMP_FROM, stddev=0.001)
    assert old_rule.converged and 0.002 < old_rule.residual_rms < 0.005
    assert np.linalg.norm(dualquat.translation(old_rule.pose)
                          - dualquat.translation(JUMP_TO)) > 0.01
    estimator = CableStateEstimator(LAB, EstimatorSettings(initial_pose=JUMP_FROM))
    result = estimator.process(LAB.cable_names, lengths, stamp_ns=1)
    assert isinstance(result, Estimate) and result.cold_start
    np.testing.assert_allclose(result.position, dualquat.translation(JUMP_TO), atol=1e-9)
    assert estimator.counts[Event.MULTISTART] == 1


def test_the_multistart_statistic_is_chi2_on_clean_noisy_streams():
    """
    Issue 15 item 10, the false-trigger side: the trigger tests Σr²/σ² against χ²_{m−6}.

    On a clean stream with σ Gaussian noise that statistic must be χ² with m − 6 = 2 degrees
    of freedom: its tail beyond the 1 % quantile (ln 100 · 2 = 9.21) holds 1 % of 4,000
    messages (40, within ±4 binomial standard deviations), so the tail at 1 − 1e-6 the
    trigger uses gives about 1e-6 false triggers per message; and none here.
    """
    from cdpr_dq.estimation.estimator import Event
    rng = np.random.default_rng(15)
    poses = bench_fk.path_poses(LAB, 4001, rate=100.0)
    estimator, _, result = bench_fk._stream(LAB, poses, bench_fk.MULTISTART_STDDEV, rng)
    assert len(result.rows) == 4000
    statistic = LAB.n * result.residual_rms ** 2 / bench_fk.MULTISTART_STDDEV ** 2
    tail = int(np.sum(statistic > 2.0 * math.log(100.0)))
    assert abs(tail - 40) <= 4 * math.sqrt(4000 * 0.01 * 0.99)
    assert estimator.counts[Event.MULTISTART] == 0
