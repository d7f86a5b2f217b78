"""``cdpr-dq play`` onto a live fk_node: the poses come out; bad arguments fail cleanly."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cdpr_dq.bags import cdr, reader as bag
from cdpr_dq.cli import main

WAYPOINTS = {'waypoints': [{'time': 0.0, 'position': [0.0, 0.0, 1.2]},
                           {'time': 1.0, 'position': [0.2, 0.1, 1.3]}]}


@pytest.fixture(scope='module')
def simulated(tmp_path_factory, request):
    """Simulate a 1 s, 100 Hz bag; return (bag path, params path)."""
    root = tmp_path_factory.mktemp('play')
    params = Path(request.config.rootpath) / 'config' / 'lab_frame.yaml'
    waypoints = root / 'wp.yaml'
    waypoints.write_text(yaml.safe_dump(WAYPOINTS))
    out = root / 'sim'
    assert main(['simulate', '--params', str(params), '--waypoints', str(waypoints),
                 '--output', str(out), '--rate', '100', '--noise', '0.0001']) == 0
    return out, params


def test_play_into_a_live_fk_node(simulated, subprocess_env, capsys):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from cdpr_dq.nodes.fk_node import FkNode
    from cdpr_dq.nodes.params import ROBOT_PARAMETERS
    from cdpr_dq.model.robot import CableRobot
    path, params = simulated
    capsys.readouterr()
    robot = CableRobot.from_yaml(params)
    geometry = [Parameter(k, value=v) for k, v in robot.to_parameters().items()
                if k in {s.name for s in ROBOT_PARAMETERS}]
    context = Context()
    rclpy.init(args=[], context=context)
    received = []
    try:
        fk = FkNode(context=context, parameter_overrides=geometry)
        listener = rclpy.create_node('play_listener', context=context)
        listener.create_subscription(
            PoseStamped, 'pose', lambda m: received.append(m),
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        clock = []
        listener.create_subscription(
            Clock, '/clock', lambda m: clock.append(m.clock.sec * cdr.NS + m.clock.nanosec),
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(fk)
        executor.add_node(listener)
        process = subprocess.Popen(
            [sys.executable, '-m', 'cdpr_dq.cli', 'play', str(path), '--rate', '2',
             '--topics', '/cable_states', '--delay', '0.5', '--wait-for-subscribers', '20',
             '--clock'],
            env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60.0
        while process.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        linger = time.monotonic() + 2.0
        while len(received) < 101 and time.monotonic() < linger:
            executor.spin_once(timeout_sec=0.05)
        stdout, stderr = process.communicate(timeout=10)
        messages_received = fk.messages_received
        executor.shutdown()
        fk.destroy_node()
        listener.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert process.returncode == 0, stderr
    assert 'published 101 messages' in stdout
    assert len(received) >= 95, (messages_received, stdout)
    truth = bag.read_raw(path, '/true_pose', cdr.POSE_STAMPED)
    from cdpr_dq.cli.report import read_poses
    true_poses = read_poses(path, '/true_pose')
    by_stamp = dict(zip(true_poses.stamps.tolist(), true_poses.positions))
    errors = [np.linalg.norm([m.pose.position.x, m.pose.position.y, m.pose.position.z]
                             - by_stamp[m.header.stamp.sec * cdr.NS + m.header.stamp.nanosec])
              for m in received]
    assert len(truth[0]) == 101
    # /clock runs in bag time, never backwards, over the bag's span.
    assert len(clock) > 101 and np.all(np.diff(clock) >= 0)
    assert true_poses.stamps[0] <= clock[0] and clock[-1] == true_poses.stamps[-1]
    assert max(errors) < 2e-3


def test_play_bad_arguments(simulated, tmp_path, capsys):
    path, _ = simulated
    cases = [
        ([str(tmp_path / 'missing')], 'no such file'),
        ([str(path), '--topics', '/nope'], 'topic /nope not in the bag'),
        ([str(path), '--remap', 'nonsense'], 'OLD:=NEW'),
        ([str(path), '--remap', '/cable_states:=1abc'],
         "--remap '/cable_states:=1abc': Invalid topic name: topic name must not have a token "
         'that starts with a number'),
    ]
    for args, reason in cases:
        assert main(['play', *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and reason in err[0], err
    for option, value in (('--rate', '0'), ('--delay', '1e300'), ('--start-offset', 'nan'),
                          ('--wait-for-subscribers', '-1')):
        with pytest.raises(SystemExit) as exited:
            main(['play', str(path), option, value])
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert exited.value.code == 2 and f'argument {option}: must be a number in' in last
