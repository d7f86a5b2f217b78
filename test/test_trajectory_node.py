"""
End-to-end tests of trajectory_node with a second, in-process node.

A tester node publishes waypoints (MultiDOFJointTrajectory, Path), calls the start/stop
services and records every output; both spin in one executor on a private rclpy context
(test/conftest.py gives the session its own ROS_DOMAIN_ID).  Expected setpoints come from the
core library sampled at the message stamps, cable setpoints from the robot model.
"""

import math
import os
import select
import signal
import subprocess
import time
from collections import defaultdict

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped, Transform, TwistStamped
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.motion import waypoints as wp
from cdpr_dq.nodes.conversions import ns_to_stamp, stamp_to_ns
from cdpr_dq.nodes.params import ParameterError
from cdpr_dq.nodes.trajectory_node import TrajectoryNode
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.trajectory import Trajectory

LAB = config_path('lab_frame.yaml')
ROBOT = CableRobot.from_yaml(LAB)
GEOMETRY = ROBOT.to_parameters()
DEMO = str(config_path('waypoints/demo.yaml'))
RELIABLE = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
OUTPUTS = (('pose_setpoint', PoseStamped, RELIABLE), ('twist_setpoint', TwistStamped, RELIABLE),
           ('cable_setpoints', JointState, RELIABLE), ('planned_path', Path, LATCHED))
# A short move near the centre of the lab frame (s, m, quaternion w x y z).
TIMES = [0.0, 0.6, 1.2]
POSITIONS = [[0.0, 0.0, 1.2], [0.2, 0.1, 1.3], [0.1, -0.1, 1.25]]
QUATERNIONS = dq.quaternion_from_rpy(*np.radians([[0, 0, 0], [5, -5, 10], [0, 5, -10]]).T)


class Harness:
    """trajectory_node plus a tester node that feeds it and records what it publishes."""

    def __init__(self, ros_context, **parameters):
        values = {'rate': 100.0, **parameters}
        self.node = TrajectoryNode(context=ros_context, parameter_overrides=[
            Parameter(name, value=value) for name, value in values.items()])
        self.tester = Node('trajectory_node_tester', context=ros_context)
        self.executor = SingleThreadedExecutor(context=ros_context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester)
        self.received = defaultdict(list)
        for topic, kind, qos in OUTPUTS:
            self.tester.create_subscription(
                kind, topic, lambda message, topic=topic: self.received[topic].append(message),
                qos)
        self.multi_dof = self.tester.create_publisher(MultiDOFJointTrajectory, 'waypoints',
                                                      RELIABLE)
        self.path = self.tester.create_publisher(Path, 'waypoint_path', RELIABLE)
        self.clients = {name: self.tester.create_client(Trigger, f'/cdpr_trajectory/{name}')
                        for name in ('start', 'stop')}
        self.spin_until(lambda: self.multi_dof.get_subscription_count() > 0
                        and self.path.get_subscription_count() > 0
                        and self.node.pose_publisher.get_subscription_count() > 0
                        and all(client.service_is_ready() for client in self.clients.values()))

    def spin_until(self, condition, timeout=10.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, 'timed out waiting'
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def count(self, topic):
        return len(self.received[topic])

    def wait_for(self, topic, more=1):
        target = self.count(topic) + more
        self.spin_until(lambda: self.count(topic) >= target)
        return self.received[topic][-1]

    def call(self, name):
        future = self.clients[name].call_async(Trigger.Request())
        self.spin_until(future.done)
        return future.result()

    def send(self, publisher, message):
        """Publish and spin until the node has taken the message (accepted or rejected)."""
        handled = self.node.messages_handled
        publisher.publish(message)
        self.spin_until(lambda: self.node.messages_handled > handled)

    def planned_after(self, action, *args):
        """Run ``action(*args)`` and return (its result, the planned_path it caused)."""
        before = self.count('planned_path')
        result = action(*args)
        self.spin_until(lambda: self.count('planned_path') > before)
        return result, self.received['planned_path'][before]

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.tester.destroy_node()


@pytest.fixture
def harness(ros_context, request):
    instance = Harness(ros_context, **getattr(request, 'param', {}))
    yield instance
    instance.close()


def multi_dof(times=TIMES, quaternions=QUATERNIONS, positions=POSITIONS, stamp_ns=0,
              frame_id='world', transforms_per_point=1, joints=('platform',)):
    message = MultiDOFJointTrajectory()
    message.header.stamp, message.header.frame_id = ns_to_stamp(stamp_ns), frame_id
    message.joint_names = list(joints)
    for t, (w, x, y, z), (px, py, pz) in zip(times, quaternions, positions):
        point = MultiDOFJointTrajectoryPoint()
        seconds = math.floor(t)
        point.time_from_start.sec = seconds
        point.time_from_start.nanosec = round((t - seconds) * 1e9)
        transform = Transform()
        transform.translation.x, transform.translation.y, transform.translation.z = px, py, pz
        transform.rotation.w, transform.rotation.x = float(w), float(x)
        transform.rotation.y, transform.rotation.z = float(y), float(z)
        point.transforms = [transform] * transforms_per_point
        message.points.append(point)
    return message


def path(times=TIMES, quaternions=QUATERNIONS, positions=POSITIONS, frame_id='world'):
    message = Path()
    message.header.frame_id = frame_id
    for t, (w, x, y, z), (px, py, pz) in zip(times, quaternions, positions):
        stamped = PoseStamped()
        stamped.header.stamp = ns_to_stamp(round(t * 1e9))
        pose = stamped.pose
        pose.position.x, pose.position.y, pose.position.z = px, py, pz
        pose.orientation.w, pose.orientation.x = float(w), float(x)
        pose.orientation.y, pose.orientation.z = float(y), float(z)
        message.poses.append(stamped)
    return message


def pose_of(message):
    p, o = message.position, message.orientation
    return dq.from_quaternion_translation([o.w, o.x, o.y, o.z], [p.x, p.y, p.z])


def same_pose(a, b):
    return min(np.abs(a - b).max(), np.abs(a + b).max())


def assert_setpoints_follow(harness, trajectory, origin_ns, count=5):
    """Check the next ``count`` pose/twist setpoints against the core trajectory."""
    start = harness.count('pose_setpoint')
    harness.spin_until(lambda: harness.count('pose_setpoint') >= start + count
                       and harness.count('twist_setpoint') >= start + count)
    poses = harness.received['pose_setpoint'][start:start + count]
    twists = {stamp_to_ns(m.header.stamp): m for m in harness.received['twist_setpoint']}
    for message in poses:
        stamp = stamp_to_ns(message.header.stamp)
        assert message.header.frame_id == 'world'
        expected = trajectory.sample((stamp - origin_ns) / 10 ** 9)
        assert same_pose(pose_of(message.pose), expected.pose) < 1e-9
        twist = twists[stamp]
        assert twist.header.frame_id == 'platform'
        w, v = dq.velocities_from_twist(expected.twist)
        angular, linear = twist.twist.angular, twist.twist.linear
        np.testing.assert_allclose([angular.x, angular.y, angular.z], w, atol=1e-9)
        np.testing.assert_allclose([linear.x, linear.y, linear.z], v, atol=1e-9)


def expected_trajectory(times=TIMES, quaternions=QUATERNIONS, positions=POSITIONS):
    return Trajectory(wp.make_waypoints(times, quaternions, positions))


@pytest.mark.parametrize('harness', [{'waypoints_file': DEMO, 'publish_cable_setpoints': True,
                                      **GEOMETRY}], indirect=True)
def test_file_trajectory_with_cable_setpoints(harness):
    harness.spin_until(lambda: harness.count('planned_path') >= 1)
    planned = harness.received['planned_path'][0]
    origin = stamp_to_ns(planned.header.stamp)
    demo = wp.load(DEMO)
    trajectory = Trajectory(demo)
    assert len(planned.poses) == 200 and planned.header.frame_id == 'world'
    assert same_pose(pose_of(planned.poses[0].pose), demo.poses[0]) < 1e-9
    assert same_pose(pose_of(planned.poses[-1].pose), demo.poses[-1]) < 1e-9
    assert stamp_to_ns(planned.poses[-1].header.stamp) - origin == 15 * 10 ** 9
    assert_setpoints_follow(harness, trajectory, origin)
    cables = harness.wait_for('cable_setpoints', 3)
    stamp = stamp_to_ns(cables.header.stamp)
    expected = trajectory.sample((stamp - origin) / 10 ** 9)
    assert list(cables.name) == list(ROBOT.cable_names)
    np.testing.assert_allclose(cables.position, ROBOT.lengths(expected.pose), atol=1e-9)
    np.testing.assert_allclose(cables.velocity, ROBOT.jacobian(expected.pose) @ expected.twist,
                               atol=1e-9)


def test_multi_dof_trajectory_replaces_nothing_and_then_runs(harness):
    assert harness.count('pose_setpoint') == 0
    harness.spin_for(0.1)
    assert harness.count('pose_setpoint') == 0
    _, planned = harness.planned_after(harness.send, harness.multi_dof, multi_dof())
    assert_setpoints_follow(harness, expected_trajectory(), stamp_to_ns(planned.header.stamp))


def test_multi_dof_header_stamp_is_the_start_time(harness):
    start = harness.node.get_clock().now().nanoseconds + 300_000_000
    _, planned = harness.planned_after(harness.send, harness.multi_dof,
                                       multi_dof(stamp_ns=start))
    assert stamp_to_ns(planned.header.stamp) == start
    assert_setpoints_follow(harness, expected_trajectory(), start)


def test_path_input_and_replacement(harness):
    harness.planned_after(harness.send, harness.multi_dof, multi_dof())
    times = [0.0, 0.5, 1.5, 2.0]
    positions = [[0.1, 0.1, 1.1], [0.0, 0.2, 1.2], [-0.2, 0.0, 1.3], [0.0, 0.0, 1.2]]
    quaternions = dq.quaternion_from_rpy(*np.radians([[0, 0, 5], [0, 5, 0], [5, 0, 0],
                                                      [0, 0, 0]]).T)
    _, planned = harness.planned_after(harness.send, harness.path,
                                       path(times, quaternions, positions))
    assert len(planned.poses) == 200
    assert_setpoints_follow(harness, expected_trajectory(times, quaternions, positions),
                            stamp_to_ns(planned.header.stamp))


def test_services_are_node_private(harness):
    services = dict(harness.tester.get_service_names_and_types())
    assert services['/cdpr_trajectory/start'] == ['std_srvs/srv/Trigger']
    assert services['/cdpr_trajectory/stop'] == ['std_srvs/srv/Trigger']
    assert '/start' not in services and '/stop' not in services


def test_stop_holds_and_start_restarts(harness):
    assert not harness.call('start').success
    harness.planned_after(harness.send, harness.multi_dof, multi_dof())
    harness.wait_for('pose_setpoint', 5)
    response = harness.call('stop')
    assert response.success and 'holding' in response.message
    # Setpoints published before the stop may still be on their way: skip a few.
    held = harness.wait_for('pose_setpoint', 3)
    for _ in range(3):
        message = harness.wait_for('pose_setpoint')
        assert same_pose(pose_of(message.pose), pose_of(held.pose)) < 1e-12
        twist = harness.received['twist_setpoint'][-1].twist
        assert [twist.linear.x, twist.linear.y, twist.angular.z] == [0.0, 0.0, 0.0]
    response, planned = harness.planned_after(harness.call, 'start')
    assert response.success and 'started' in response.message
    assert_setpoints_follow(harness, expected_trajectory(), stamp_to_ns(planned.header.stamp))


@pytest.mark.parametrize('harness', [{'start_from_current': True}], indirect=True)
def test_start_from_current_begins_at_the_current_setpoint(harness):
    harness.send(harness.multi_dof, multi_dof())
    harness.wait_for('pose_setpoint', 10)
    harness.call('stop')
    held = pose_of(harness.wait_for('pose_setpoint', 3).pose)
    later = [t + 0.5 for t in TIMES]
    _, planned = harness.planned_after(harness.send, harness.multi_dof, multi_dof(times=later))
    assert same_pose(pose_of(planned.poses[0].pose), held) < 1e-9
    current = wp.starting_from(wp.make_waypoints(later, QUATERNIONS, POSITIONS), held)
    assert_setpoints_follow(harness, Trajectory(current), stamp_to_ns(planned.header.stamp))


BAD_INPUTS = [
    (multi_dof(times=[0.0]), 'at least 2 waypoints'),
    (multi_dof(times=[0.0, 0.6, 0.6]), 'waypoint 2: time'),
    (multi_dof(quaternions=[[1, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0]]),
     'waypoint 1: orientation: quaternion is zero'),
    (multi_dof(quaternions=[[1, 0, 0, 0], [1, 0, 0, 0], [float('nan'), 0, 0, 1]]),
     'waypoint 2: orientation'),
    (multi_dof(positions=[[0, 0, 1], [0, float('nan'), 1], [0, 0, 1]]),
     'waypoint 1: position'),
    (multi_dof(transforms_per_point=2), 'waypoint 0: transforms: expected one transform'),
    (multi_dof(joints=('a', 'b')), 'joint_names: expected one joint, got 2'),
    (multi_dof(frame_id='map'), "'map' is not the node frame_id"),
    (path(times=[0.0, 1.0, 0.5]), 'waypoint 2: time'),
    (path(positions=[[0, 0, 1], [0, 0, float('inf')], [0, 0, 1]]), 'waypoint 1: position'),
]


def test_bad_input_is_rejected_and_the_running_trajectory_goes_on(harness, capfd):
    _, planned = harness.planned_after(harness.send, harness.multi_dof, multi_dof())
    origin = stamp_to_ns(planned.header.stamp)
    for message, reason in BAD_INPUTS:
        publisher = harness.path if isinstance(message, Path) else harness.multi_dof
        harness.send(publisher, message)
        assert reason in harness.node.last_rejection, (reason, harness.node.last_rejection)
    harness.spin_for(0.05)
    assert harness.count('planned_path') == 1
    assert_setpoints_follow(harness, expected_trajectory(), origin)
    logged = capfd.readouterr().err
    assert logged.count('rejected waypoints from topic') == len(BAD_INPUTS)
    assert 'the running trajectory goes on' in logged


@pytest.mark.parametrize('harness,reason', [
    ({'max_cable_length': 3.5, **GEOMETRY}, 'above max_cable_length 3.5 m'),
    ({'min_cable_length': 2.0, **GEOMETRY}, 'below min_cable_length 2 m'),
], indirect=['harness'])
def test_cable_length_limits_reject_trajectories(harness, reason):
    _, planned = harness.planned_after(harness.send, harness.multi_dof, multi_dof())
    far = [[0.0, 0.0, 1.2], [1.2, 0.8, 1.9], [0.0, 0.0, 1.2]]
    harness.send(harness.multi_dof, multi_dof(positions=far))
    assert reason in harness.node.last_rejection
    harness.spin_for(0.05)
    assert harness.received['planned_path'][-1] is planned
    assert 'cable_setpoints' not in harness.received
    assert_setpoints_follow(harness, expected_trajectory(), stamp_to_ns(planned.header.stamp),
                            count=2)


def test_shipped_parameter_file_starts_the_demo(ros_context):
    shipped = yaml.safe_load(config_path('trajectory_node.yaml').read_text())
    parameters = {**GEOMETRY, **shipped['cdpr_trajectory']['ros__parameters']}
    assert parameters['waypoints_file'] == 'waypoints/demo.yaml'
    instance = Harness(ros_context, **parameters)
    try:
        instance.spin_until(lambda: instance.count('planned_path') >= 1)
        planned = instance.received['planned_path'][0]
        assert_setpoints_follow(instance, Trajectory(wp.load(DEMO)),
                                stamp_to_ns(planned.header.stamp), count=2)
        cables = instance.wait_for('cable_setpoints')
        assert len(cables.position) == len(cables.velocity) == ROBOT.n
    finally:
        instance.close()


def test_file_that_is_not_started_until_the_start_service(ros_context):
    instance = Harness(ros_context, waypoints_file=DEMO, autostart=False)
    try:
        instance.spin_for(0.1)
        assert instance.count('pose_setpoint') == 0
        response, planned = instance.planned_after(instance.call, 'start')
        assert response.success
        assert_setpoints_follow(instance, Trajectory(wp.load(DEMO)),
                                stamp_to_ns(planned.header.stamp))
    finally:
        instance.close()


@pytest.mark.parametrize('parameters,name', [
    ({'mode': 'spline'}, 'mode'),
    ({'boundary': 'clamped'}, 'boundary'),
    ({'rate': 0.0}, 'rate'),
    ({'planned_path_samples': 1}, 'planned_path_samples'),
    ({'publish_cable_setpoints': True}, 'publish_cable_setpoints'),
    ({'min_cable_length': 1.0}, 'min_cable_length'),
    ({'min_cable_length': 3.0, 'max_cable_length': 2.0, **GEOMETRY}, 'max_cable_length'),
    ({'publish_cable_setpoints': True, **dict(GEOMETRY, frame_anchors=[1.0, 2.0])},
     'frame_anchors'),
    ({'waypoints_file': '/nonexistent/waypoints.yaml'}, 'waypoints_file'),
])
def test_bad_parameters_stop_start_up_naming_the_parameter(ros_context, parameters, name):
    with pytest.raises(ParameterError) as caught:
        TrajectoryNode(context=ros_context, parameter_overrides=[
            Parameter(key, value=value) for key, value in parameters.items()])
    assert caught.value.name == name and f"'{name}'" in str(caught.value)


def test_unknown_orientation_key_in_the_file_stops_start_up(ros_context, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('waypoints:\n  - {time: 0, position: [0, 0, 1]}\n'
                   '  - {time: 1, position: [0, 0, 1], orientation: {heading: 3}}\n')
    with pytest.raises(ParameterError, match='waypoint 1: orientation.heading: unknown'):
        TrajectoryNode(context=ros_context,
                       parameter_overrides=[Parameter('waypoints_file', value=str(bad))])


def test_ctrl_c_stops_the_node_cleanly(python_executable, subprocess_env, repo_root):
    process = subprocess.Popen(
        [python_executable, '-m', 'cdpr_dq.nodes.trajectory_node', '--ros-args',
         '--params-file', str(LAB), '-p', f'waypoints_file:={DEMO}',
         '-p', 'publish_cable_setpoints:=true'],
        cwd=repo_root, env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30.0
        started = b''
        while b'new trajectory' not in started:
            assert time.monotonic() < deadline and process.poll() is None, started
            ready, _, _ = select.select([process.stderr], [], [], 0.5)
            if ready:
                started += os.read(process.stderr.fileno(), 4096)
        process.send_signal(signal.SIGINT)
        _, errors = process.communicate(timeout=20.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, errors
    assert b'Traceback' not in errors
