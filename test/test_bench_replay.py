"""
Tests of ``cdpr-dq bench replay``: a short run, and its check against fk_node's path.

No timing is checked. The bench must replay a generated bag end to end and find every pose
of the output equal to one ``CableStateEstimator.process`` call a message, and its check must
fail when the poses or their count differ.
"""

import argparse

import pytest

from cdpr_dq.bench import replay as bench_replay
from cdpr_dq.cli.bench import TOPICS
from cdpr_dq.estimation.estimator import EstimatorSettings
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.resources import config_path


def _arguments(*options: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_replay.add_arguments(parser)
    return parser.parse_args(list(options))


def test_a_short_run_checks_every_pose_against_the_per_message_path():
    assert 'replay' in TOPICS
    results = bench_replay.run(_arguments('--seconds', '0.4', '--repeat', '1'))
    assert results['messages'] == 400
    assert results['poses_equal_to_per_message_path'] == 400
    assert results['replay_msgs_per_s'] > 0.0
    assert set(results['stages_s']) == {'read_s', 'decode_s', 'estimate_s', 'write_s'}


@pytest.fixture(scope='module')
def replayed(tmp_path_factory) -> tuple:
    """Return (input bag, output bag, robot) of a 0.2 s replay with the default settings."""
    from cdpr_dq.bags.replay import replay
    robot = CableRobot.from_yaml(config_path('lab_frame.yaml'))
    directory = tmp_path_factory.mktemp('bench_replay')
    source, output = directory / 'input', directory / 'output'
    bench_replay.make_bag(source, 0.2, robot)
    replay(source, output, robot, EstimatorSettings())
    return source, output, robot


def test_the_check_fails_on_poses_that_differ_in_the_last_bits(replayed):
    source, output, robot = replayed
    assert bench_replay.node_equal_poses(source, output, robot, EstimatorSettings()) == 200
    # A looser tolerance stops the Newton iteration a step earlier: the poses move by at most
    # 3e-9 m here, and the check must still see it.
    with pytest.raises(RuntimeError, match='differs from the per-message path'):
        bench_replay.node_equal_poses(source, output, robot, EstimatorSettings(tolerance=1e-4))


def test_the_check_fails_when_the_counts_differ(replayed):
    source, output, robot = replayed
    with pytest.raises(RuntimeError, match='replay wrote 200 poses, the per-message path 0'):
        bench_replay.node_equal_poses(source, output, robot,
                                      EstimatorSettings(residual_threshold=1e-12))
