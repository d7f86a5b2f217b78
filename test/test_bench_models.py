"""
Tests of ``cdpr-dq bench models``: a tiny run of every part, whose numbers must be real.

No timing is checked. The run must find the kernel's pulley lengths equal to the brute-force
search, Λ and the Hessians equal to central differences, the round trips exact, the
point-rigid model clearly wrong on CoGiRo, and the noisy case's errors the size of the
covariance the estimator reports.
"""

import argparse

import numpy as np
import pytest

from cdpr_dq.bench import models as bench_models
from cdpr_dq.cli.bench import TOPICS


def _arguments(*options: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_models.add_arguments(parser)
    return parser.parse_args(list(options))


@pytest.fixture(scope='module')
def results() -> dict:
    return bench_models.run(_arguments(
        '--pulley-poses', '1', '--jacobian-poses', '5', '--round-trip-poses', '12',
        '--workspace-poses', '60', '--noisy-poses', '60', '--duration', '0.6'))


def test_pulley_lengths_equal_the_brute_force_search(results):
    for name, row in results['pulley_ik'].items():
        assert row['lengths'] == 8, name
        assert row['max_error_m'] < 1e-9, name


def test_derivatives_equal_central_differences(results):
    for name, row in results['derivatives'].items():
        assert row['jacobian_max_relative_error'] < 1e-6, name
        assert row['hessian_max_relative_error'] < 1e-5, name


def test_round_trips_through_the_full_model_are_exact(results):
    rows = results['round_trip']
    assert {(row['robot'], row['fk'], row['start']) for row in rows} == {
        (robot, fk, start) for robot in ('cogiro', 'random')
        for fk in ('measured tensions', 'elasto-geometric') for start in ('warm', 'cold')}
    for row in rows:
        if row['fk'] == 'measured tensions':
            assert row['published'] == row['poses'], row
        # The elasto-geometric solve drops some poses near CoGiRo's upper bound (see the
        # README's "Cable models" figures); the others must come back exactly.
        assert row['published'] >= row['poses'] // 2, row
        assert row['max_position_error_m'] < 1e-10, row
        assert row['max_angle_error_rad'] < 1e-10, row


def test_point_rigid_model_is_clearly_wrong_on_cogiro(results):
    table = results['point_rigid_error']
    overall = table['point_rigid_by_height']['all']
    assert overall['published'] >= 0.9 * overall['poses']
    # Pulleys of 5 cm and 35 GPa steel: centimetres, far above the 0.1 mm noise level.
    assert overall['median_position_mm'] > 10.0
    assert overall['max_position_mm'] >= overall['median_position_mm']
    parts = table['by_part_left_out']
    assert set(parts) == {'point-rigid', 'no pulleys', 'no stretch'}
    for name, row in parts.items():
        assert row['median_position_mm'] > 1.0, name
    bands = [row['poses'] for key, row in table['point_rigid_by_height'].items()
             if key != 'all']
    assert sum(bands) == overall['poses']


def test_noisy_case_errors_match_the_reported_covariance(results):
    models = results['noisy_case']['models']
    full, rigid = models['full model'], models['point-rigid']
    assert full['within_1cm_1deg_pct'] > rigid['within_1cm_1deg_pct'] + 20.0
    assert rigid['rms_position_mm'] > 5 * full['rms_position_mm']
    for name in ('full model', 'full model, tensions measured'):
        row = models[name]
        # Errors of the size the covariance claims: NEES near 6 for a 6-dof pose.
        assert 3.0 < row['median_nees'] < 10.0, name
        assert 0.5 < row['rms_position_mm'] / row['crlb_rms_position_mm'] < 2.0, name
        assert 0.5 < row['rms_angle_deg'] / row['crlb_rms_angle_deg'] < 2.0, name


def test_cost_part_tracks_every_model_and_targets_are_reported(results):
    rows = results['cost']['models']
    assert set(rows) == {'full, elasto-geometric', 'full, measured tensions',
                         'pulleys, rigid cables', 'point model'}
    assert rows['point model']['ratio_to_point'] == 1.0
    for name, row in rows.items():
        assert row['published_pct'] == 100.0, name
        # 0.1 mm noise on the lengths: errors of millimetres at most.
        assert row['max_position_error_mm'] < 5.0, name
        assert 0 < row['median_us'] <= row['p99_us'], name
        assert row['stream_us_per_message'] > 0, name
    assert all(set(check) == {'measured', 'target', 'pass'}
               for check in results['targets'].values())


def test_random_robot_is_reproducible_and_uses_every_cable_model():
    robot = bench_models.random_pulley_robot(3)
    again = bench_models.random_pulley_robot(3)
    np.testing.assert_array_equal(robot.frame_anchors, again.frame_anchors)
    np.testing.assert_array_equal(robot.pulley_axes, again.pulley_axes)
    assert not np.array_equal(robot.frame_anchors,
                              bench_models.random_pulley_robot(4).frame_anchors)
    assert np.all(robot.pulley_radii > 0) and np.all(robot.cable_stiffness > 0)
    assert np.all(robot.position_scales != 1.0)
    rigid = bench_models.point_rigid(robot)
    assert rigid.pulley_radii is None and rigid.cable_stiffness is None
    np.testing.assert_array_equal(rigid.position_scales, robot.position_scales)


def test_topic_is_registered_and_options_are_checked():
    assert 'models' in TOPICS
    with pytest.raises(SystemExit):
        _arguments('--noisy-poses', '0')
    with pytest.raises(SystemExit):
        _arguments('--duration', 'nan')
