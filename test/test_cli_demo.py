"""``cdpr-dq demo`` (short run, bounds hold, outputs written) and ``cdpr-dq report``."""

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from cdpr_dq.algebra import dualquat as dq

from cdpr_dq.bags import reader as bag
from cdpr_dq.cli import demo, main, report


@pytest.fixture(scope='module')
def demo_run(tmp_path_factory):
    """Run a 3 s demo; return (exit code, stdout, output directory)."""
    root = tmp_path_factory.mktemp('demo')
    out = root / 'run'
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(['demo', '--duration', '3', '--output-dir', str(out)])
    return code, buffer.getvalue(), out


def test_demo_runs_and_its_bounds_hold(demo_run):
    code, stdout, out = demo_run
    assert code == 0, stdout
    assert 'demo: all bounds hold' in stdout
    for label in ('poses estimated', 'position error RMS / max', 'orientation error RMS / max',
                  'solve time median / p99', 'iterations mean / max'):
        assert label in stdout
    assert sorted(p.name for p in out.iterdir()) == ['bag', 'demo.png', 'summary.txt']
    assert (out / 'demo.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert not [p for p in out.parent.iterdir() if p.name.startswith('.')]
    # Recompute the errors from the recorded bag independently of the demo's own numbers.
    estimated = report.read_poses(out / 'bag', '/pose')
    truth = report.read_poses(out / 'bag', '/true_pose')
    cable_states = bag.read_joint_states(out / 'bag', '/cable_states')
    assert len(estimated.stamps) >= 0.9 * len(cable_states) > 150
    truth_by_stamp = dict(zip(truth.stamps.tolist(), truth.positions))
    errors = [np.linalg.norm(p - truth_by_stamp[s])
              for s, p in zip(estimated.stamps.tolist(), estimated.positions)]
    assert np.sqrt(np.mean(np.square(errors))) * 1e3 <= demo.BOUNDS['position error RMS (mm)']
    assert max(errors) * 1e3 <= demo.BOUNDS['position error max (mm)']


def test_demo_bag_replays_and_reports(demo_run, tmp_path, capsys, request):
    _, _, out = demo_run
    params = Path(request.config.rootpath) / 'config' / 'lab_frame.yaml'
    replayed = tmp_path / 'replayed'
    assert main(['replay', str(out / 'bag'), '--output', str(replayed), '--params',
                 str(params)]) == 0
    plot = tmp_path / 'report.png'
    assert main(['report', str(replayed), '--truth', str(out / 'bag'), '--plot',
                 str(plot)]) == 0
    text = capsys.readouterr().out
    assert 'position error RMS / max' in text and plot.read_bytes()[:4] == b'\x89PNG'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['replayed', 'report.png']


def test_demo_bag_records_what_the_live_publishers_offered(demo_run):
    """The offers come from the demo's graph, as ros2 bag record takes them; the table's."""
    import yaml

    from cdpr_dq import qos
    _, _, out = demo_run
    metadata = yaml.safe_load((out / 'bag' / 'metadata.yaml').read_text())
    topics = metadata['rosbag2_bagfile_information']['topics_with_message_count']
    recorded = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
                for t in topics}
    assert sorted(recorded) == sorted(['/' + topic for topic, _ in demo.RECORDED]
                                      + ['/fk_stats'])
    for topic, offers in recorded.items():
        assert offers == qos.topic_offers(topic), topic
    assert recorded['/planned_path'][0]['durability'] == 'transient_local'
    counts = {t['topic_metadata']['name']: t['message_count'] for t in topics}
    assert counts['/planned_path'] == 1


def test_the_pulley_robot_demo_estimates_pose_and_tensions(tmp_path, config_dir):
    # lab_pulleys: swivelling pulleys, drum angles, elastic cables and no tension sensors, so
    # fk_node solves the elasto-geometric forward kinematics from the lengths alone.
    out = tmp_path / 'run'
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(['demo', '--duration', '3', '--output-dir', str(out),
                     '--params', str(config_dir / 'lab_pulleys.yaml')])
    assert code == 0 and 'demo: all bounds hold' in buffer.getvalue(), buffer.getvalue()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([out / 'bag'], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic.endswith('wrench')]
        forces = [reader.deserialize(raw, c.msgtype).wrench.force
                  for c, _, raw in reader.messages(connections=connections)]
    assert len(forces) > 100
    # The estimated tensions carry the 2.5 kg platform: |force| = m g, give or take the
    # accelerations of the slow demo tour.
    magnitudes = [np.linalg.norm([f.x, f.y, f.z]) for f in forces]
    assert np.median(magnitudes) == pytest.approx(2.5 * 9.81, rel=0.05)


def test_demo_and_report_refuse_bad_arguments(demo_run, tmp_path, capsys):
    _, _, out = demo_run
    assert main(['demo', '--output-dir', str(out), '--duration', '1']) == 2
    assert 'exists' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exited:
        main(['demo', '--duration', '0', '--output-dir', str(tmp_path / 'x')])
    assert exited.value.code == 2 and '--duration' in capsys.readouterr().err
    assert main(['report', str(tmp_path / 'nothing'), '--plot', str(tmp_path / 'a.png')]) == 2
    assert 'no such file' in capsys.readouterr().err
    assert main(['report', str(out / 'bag'), '--plot', str(tmp_path / 'a.txt')]) == 2
    assert '.png' in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_bounds_check_reports_each_violation():
    values = {name: bound * 2 for name, bound in demo.BOUNDS.items()}
    values['coverage'] = 0.5
    problems = demo.check(values)
    assert len(problems) == len(demo.BOUNDS) + 1
    values = {name: bound / 2 for name, bound in demo.BOUNDS.items()}
    values['coverage'] = 1.0
    assert demo.check(values) == []


def test_sim_node_follows_the_setpoint_and_reports_lengths(request):
    import time

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from cdpr_dq.nodes.params import ROBOT_PARAMETERS
    from cdpr_dq.nodes.params import ParameterError
    from cdpr_dq.nodes.sim_node import SimNode
    from cdpr_dq.model.robot import CableRobot
    robot = CableRobot.from_yaml(Path(request.config.rootpath) / 'config' / 'lab_frame.yaml')
    geometry = [Parameter(k, value=v) for k, v in robot.to_parameters().items()
                if k in {s.name for s in ROBOT_PARAMETERS}]
    context = Context()
    rclpy.init(args=[], context=context)
    try:
        with pytest.raises(ParameterError, match='dynamics'):
            SimNode(context=context, parameter_overrides=geometry + [
                Parameter('dynamics', value=True)])
        sim = SimNode(context=context, parameter_overrides=geometry + [
            Parameter('rate', value=50.0), Parameter('time_constant', value=0.05)])
        helper = rclpy.create_node('sim_helper', context=context)
        states, truths = [], []
        helper.create_subscription(JointState, 'cable_states', states.append, 100)
        helper.create_subscription(PoseStamped, 'true_pose', truths.append, 100)
        setpoint = helper.create_publisher(PoseStamped, 'pose_setpoint', 10)
        target = PoseStamped()
        target.pose.position.x, target.pose.position.y, target.pose.position.z = 0.2, -0.1, 1.3
        target.pose.orientation.z, target.pose.orientation.w = np.sin(0.1), np.cos(0.1)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(sim)
        executor.add_node(helper)
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            setpoint.publish(target)
            executor.spin_once(timeout_sec=0.02)
        received = sim.setpoints_received
        executor.shutdown()
        sim.destroy_node()
        helper.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert received > 0 and len(states) > 20 and len(truths) > 20
    last = truths[-1].pose
    assert abs(last.position.x - 0.2) < 1e-6 and abs(last.orientation.z - np.sin(0.1)) < 1e-6
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in states}
    message = by_stamp[(truths[-1].header.stamp.sec, truths[-1].header.stamp.nanosec)]
    pose = dq.from_quaternion_translation(
        [last.orientation.w, last.orientation.x, last.orientation.y, last.orientation.z],
        [last.position.x, last.position.y, last.position.z])
    assert list(message.name) == list(robot.cable_names)
    np.testing.assert_allclose(message.position, robot.lengths(pose), atol=1e-12)
    np.testing.assert_allclose(message.velocity, 0.0, atol=1e-6)


def test_progress_bar_draws_only_on_a_terminal():
    from cdpr_dq.cli.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal, pipe = Terminal(), io.StringIO()
    for stream in (terminal, pipe):
        with Progress(10, 'replay', stream) as bar:
            for _ in range(10):
                bar.update()
    assert pipe.getvalue() == ''
    assert '10/10' in terminal.getvalue() and '#' * 30 in terminal.getvalue()
