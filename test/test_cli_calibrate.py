"""``cdpr-dq calibrate`` end to end on simulated bags, and what it refuses."""

import numpy as np
import pytest
import yaml

from cdpr_dq.algebra import dualquat as dq

from cdpr_dq.bags import cdr, mcap_writer
from cdpr_dq.bench import calibrate as bench
from cdpr_dq.cli import main
from cdpr_dq.cli.simulate import write_bag
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.simulation import simulate_trajectory
from cdpr_dq.motion.trajectory import Trajectory
from cdpr_dq.motion.waypoints import make_waypoints

ALL = 'length_offsets,frame_anchors,platform_anchors'


@pytest.fixture(scope='module')
def lab(config_dir):
    """Return the lab robot."""
    return CableRobot.from_yaml(config_dir / 'lab_frame.yaml')


@pytest.fixture(scope='module')
def true_robot(lab):
    """Return the lab robot with anchors moved by up to 5 mm and offsets by up to 20 mm."""
    return bench.perturbed(lab, 5e-3, 0.02, 7)


@pytest.fixture(scope='module')
def recording(tmp_path_factory, lab, true_robot):
    """Return a bag of the perturbed robot along a 40-waypoint tour (5 Hz, 0.1 mm noise)."""
    path = tmp_path_factory.mktemp('calibrate') / 'tour'
    bench._simulate(true_robot, bench.tour(lab, 40, 0.95, 20.0, 8), 5.0, 1e-4, 9, path)
    return path


def run(capsys, *argv):
    """Return (exit code, stdout, stderr) of ``cdpr-dq calibrate argv``."""
    code = main(['calibrate', *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_with_truth_every_parameter_is_calibrated(capsys, recording, lab, true_robot,
                                                  config_dir, tmp_path):
    output = tmp_path / 'calibrated.yaml'
    code, out, err = run(capsys, recording, '--params', config_dir / 'lab_frame.yaml',
                         '--output', output, '--truth-topic', '/true_pose', '--free', ALL,
                         '--poses', 300)
    assert code == 0, err
    calibrated = CableRobot.from_yaml(output, strict=True)
    assert np.abs(calibrated.length_offsets - true_robot.length_offsets).max() < 1e-3
    assert np.abs(calibrated.frame_anchors - true_robot.frame_anchors).max() < 1e-3
    assert np.abs(calibrated.platform_anchors - true_robot.platform_anchors).max() < 1e-3
    text = output.read_text(encoding='utf-8')
    assert text.startswith('# Calibrated by cdpr-dq calibrate on ')
    assert f'from the bag {recording} (300 well-spread poses of ' in text
    assert '# lab_frame: a lab-scale' in text  # the input's own comments follow
    assert yaml.safe_load(text)['/**']['ros__parameters']['platform_mass'] == 2.5
    assert (tmp_path / 'calibrated.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'identifiability: rank 56 of 56' in out
    assert 'residual RMS per cable (mm):' in out and 'length_offsets[c8]' in out
    assert f'wrote {output} and {tmp_path / "calibrated.png"}' in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ['calibrated.png', 'calibrated.yaml']


def test_without_truth_the_common_anchor_motion_is_named(capsys, recording, config_dir,
                                                         tmp_path):
    output = tmp_path / 'out.yaml'
    plot = tmp_path / 'report.png'
    code, out, err = run(capsys, recording, '--params', config_dir / 'lab_frame.yaml',
                         '--output', output, '--free', 'length_offsets,frame_anchors',
                         '--plot', plot)
    assert code == 0, err
    assert ('unobservable, held at the nominal values: a common shift of all frame anchors is '
            'unobservable without a truth topic') in out
    assert 'a common rotation of all frame anchors' in out
    assert 'rank 26 of 32' in out
    calibrated = CableRobot.from_yaml(output, strict=True)
    nominal = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    # The held gauge: the anchors' centroid stays where the drawing puts it.
    np.testing.assert_allclose(calibrated.frame_anchors.mean(axis=0),
                               nominal.frame_anchors.mean(axis=0), atol=1e-7)
    assert plot.is_file()


def test_default_free_without_truth_is_the_offsets(capsys, tmp_path, lab, config_dir):
    offsets_only = bench.perturbed(lab, 0.0, 0.02, 10)
    bag = tmp_path / 'offsets'
    bench._simulate(offsets_only, bench.tour(lab, 30, 0.95, 20.0, 11), 5.0, 1e-4, 12, bag)
    output = tmp_path / 'out.yaml'
    code, out, err = run(capsys, bag, '--params', config_dir / 'lab_frame.yaml', '--output',
                         output, '--poses', 100)
    assert code == 0, err
    assert 'free length_offsets (8 parameters)' in out
    calibrated = CableRobot.from_yaml(output, strict=True)
    assert np.abs(calibrated.length_offsets - offsets_only.length_offsets).max() < 0.2e-3
    np.testing.assert_array_equal(calibrated.frame_anchors, lab.frame_anchors)


def test_elastic_cables_are_stretched_by_the_recorded_efforts(capsys, tmp_path, config_dir):
    # lab_pulleys: pulleys, winch readings in radians, 50 kN cables stretched millimetres by
    # the motion's tensions, which the bag records as efforts.
    nominal = CableRobot.from_yaml(config_dir / 'lab_pulleys.yaml')
    true_robot = bench.perturbed(nominal, 0.0, 0.02, 15)
    waypoints = bench.tour(nominal, 30, 0.95, 20.0, 16)
    measurements = simulate_trajectory(true_robot, Trajectory(waypoints), 5.0, 1e-4, 0.0, 17)
    assert measurements.tensions is not None
    with_efforts, without = tmp_path / 'with', tmp_path / 'without'
    write_bag(with_efforts, nominal.cable_names, measurements, with_efforts=True)
    write_bag(without, nominal.cable_names, measurements)
    output = tmp_path / 'out' / 'calibrated.yaml'
    output.parent.mkdir()
    code, out, err = run(capsys, without, '--params', config_dir / 'lab_pulleys.yaml',
                         '--output', output)
    assert code == 2
    assert err.count('\n') == 1
    assert (f'{without}: /cable_states: no tensions (JointState.effort) but the robot\'s '
            'cables are elastic (cable_stiffness)') in err
    assert list(output.parent.iterdir()) == []
    code, out, err = run(capsys, with_efforts, '--params', config_dir / 'lab_pulleys.yaml',
                         '--output', output, '--poses', 100)
    assert code == 0, err
    assert 'elastic cables stretched by the recorded tensions' in out
    calibrated = CableRobot.from_yaml(output, strict=True)
    assert np.abs(calibrated.length_offsets - true_robot.length_offsets).max() < 0.2e-3


def test_odometry_truth_at_other_stamps_is_interpolated(capsys, tmp_path, lab, true_robot,
                                                        config_dir):
    trajectory = Trajectory(bench.tour(lab, 30, 0.95, 20.0, 13))
    measurements = simulate_trajectory(true_robot, trajectory, 5.0, 1e-4, 0.0, 14)
    bag = tmp_path / 'mocap'
    start = int(measurements.stamps_ns[0])
    # Motion capture at 50 Hz on its own clock phase (3 ms after the cable states' grid).
    times = np.arange(3e-3, trajectory.duration, 0.02)
    poses = trajectory.pose(trajectory.start + times)
    quaternion, position = dq.to_quaternion_translation(poses)
    values = np.zeros((len(times), cdr.VALUE_COUNTS[cdr.ODOMETRY]))
    values[:, :3] = position
    values[:, 3:6], values[:, 6] = quaternion[:, 1:], quaternion[:, 0]
    stamps = start + np.round(times * 1e9).astype(np.int64)
    with mcap_writer.BagWriter(bag) as writer:
        writer.write_blocks([
            mcap_writer.Block(writer.add_topic('/cable_states', cdr.JOINT_STATE),
                              np.arange(len(measurements.stamps_ns)), measurements.stamps_ns,
                              cdr.serialize_joint_states(lab.cable_names, measurements.stamps_ns,
                                                         measurements.lengths)),
            mcap_writer.Block(writer.add_topic('/mocap/odom', cdr.ODOMETRY),
                              np.arange(len(stamps)), stamps,
                              cdr.serialize_fixed(cdr.fixed_layout(['world', 'platform'],
                                                                   values.shape[1]),
                                                  stamps, values))])
    output = tmp_path / 'out.yaml'
    code, out, err = run(capsys, bag, '--params', config_dir / 'lab_frame.yaml', '--output',
                         output, '--truth-topic', '/mocap/odom', '--free', ALL)
    assert code == 0, err
    calibrated = CableRobot.from_yaml(output, strict=True)
    assert np.abs(calibrated.frame_anchors - true_robot.frame_anchors).max() < 1e-3
    assert np.abs(calibrated.length_offsets - true_robot.length_offsets).max() < 1e-3


@pytest.fixture(scope='module')
def one_orientation(tmp_path_factory, lab):
    """Return a bag of translations only (the platform never turns)."""
    rng = np.random.default_rng(15)
    waypoints = make_waypoints(np.arange(30) * 2.0, np.tile([1.0, 0, 0, 0], (30, 1)),
                               rng.uniform([-1, -0.7, 0.7], [1, 0.7, 1.8], (30, 3)))
    path = tmp_path_factory.mktemp('flat') / 'flat'
    write_bag(path, lab.cable_names, simulate_trajectory(lab, Trajectory(waypoints), 5.0,
                                                         1e-4, 0.0, 16))
    return path


@pytest.mark.parametrize('extra, reason', [
    (['--input-topic', '/nope'], 'topic /nope not in the bag'),
    (['--truth-topic', '/nope'], 'topic /nope not in the bag'),
    (['--truth-topic', '/cable_states'], 'has type sensor_msgs/msg/JointState, expected '
                                         'geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry'),
    (['--free', ALL, '--poses', '20'], 'too few poses: 20 for 56 free parameters on 8 cables; '
                                       'need at least 56 without a truth topic'),
    (['--free', 'length_offsets,pulley_radii'], '--free pulley_radii: '),
    (['--free', 'offsets'], '--free: unknown parameter offsets'),
    (['--free', ' , '], '--free: no parameter to calibrate'),
])
def test_bad_input_gets_one_line_and_writes_nothing(capsys, recording, config_dir, tmp_path,
                                                    extra, reason):
    output = tmp_path / 'out.yaml'
    code, out, err = run(capsys, recording, '--params', config_dir / 'lab_frame.yaml',
                         '--output', output, *extra)
    assert code == 2
    assert err.count('\n') == 1 and err.startswith('cdpr-dq: error: ')
    assert reason in err
    assert list(tmp_path.iterdir()) == []


def test_rank_deficient_recording_names_what_to_drop(capsys, one_orientation, config_dir,
                                                     tmp_path):
    code, out, err = run(capsys, one_orientation, '--params', config_dir / 'lab_frame.yaml',
                         '--output', tmp_path / 'out.yaml', '--truth-topic', '/true_pose',
                         '--free', 'frame_anchors,platform_anchors')
    assert code == 2
    assert err.count('\n') == 1
    assert 'rank-deficient: the data cannot determine 24 combinations' in err
    assert 'drop frame_anchors or platform_anchors from --free' in err
    assert list(tmp_path.iterdir()) == []


def test_existing_output_is_kept(capsys, recording, config_dir, tmp_path):
    output = tmp_path / 'out.yaml'
    output.write_text('mine\n', encoding='utf-8')
    code, out, err = run(capsys, recording, '--params', config_dir / 'lab_frame.yaml',
                         '--output', output)
    assert code == 2 and 'output exists (use --overwrite to replace it)' in err
    assert output.read_text(encoding='utf-8') == 'mine\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out.yaml']
    code, out, err = run(capsys, recording, '--params', config_dir / 'lab_frame.yaml',
                         '--output', output, '--overwrite', '--poses', 100)
    assert code == 0, err
    assert CableRobot.from_yaml(output, strict=True).n == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out.png', 'out.yaml']


def test_bench_reports_every_case(lab):
    parser = __import__('argparse').ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(['--robots', 'lab_frame', '--poses', '120', '--waypoints', '25',
                              '--rate', '5', '--repeat', '1'])
    results = bench.run(args)
    rows = results['calibrate']
    assert [(row['perturbed'], row['case']) for row in rows] == [
        ('anchors+offsets', 'truth, all perturbed free'),
        ('anchors+offsets', 'truth, default free'),
        ('anchors+offsets', 'no truth, all perturbed free'),
        ('anchors+offsets', 'no truth, default free'),
        ('offsets', 'truth, default free'), ('offsets', 'no truth, default free')]
    full = rows[0]
    assert full['rank'] == '56/56' and full['frame_anchor_max_error_mm'] < 1.5
    assert full['position_ratio'] > 10.0
    assert rows[2]['rank'] == '44/56'
    assert rows[5]['offset_max_error_mm'] < 0.2
