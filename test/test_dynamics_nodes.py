"""
Tests of the node side of the dynamics: parameters of the mass properties and tension bounds.

``cdpr_dq.nodes.dynamics_parameters`` is shared by trajectory_node (``publish_tensions``) and
sim_node (``dynamics: true``); its model must be the one the robot file describes.
"""

import numpy as np
import pytest

from cdpr_dq.motion import dynamics as dyn
from cdpr_dq.nodes.dynamics_parameters import DYNAMICS_PARAMETERS, model_from_values
from cdpr_dq.nodes.params import ParameterError
from cdpr_dq.model.robot import CableRobot


def values_of(robot):
    """Return node parameter values as a parameter file gives them (unset ones None)."""
    parameters = robot.to_parameters()
    return {spec.name: parameters.get(spec.name) for spec in DYNAMICS_PARAMETERS}


def test_parameters_give_the_model_of_the_robot_file(config_dir):
    for name in ('cogiro', 'lab_frame'):
        robot = CableRobot.from_yaml(config_dir / f'{name}.yaml')
        geometry = CableRobot(robot.cable_names, robot.frame_anchors, robot.platform_anchors)
        model = model_from_values(values_of(robot), geometry)
        expected = dyn.PlatformModel.from_robot(robot)
        assert model.mass == expected.mass
        np.testing.assert_array_equal(model.inertia, expected.inertia)
        np.testing.assert_array_equal(model.com, expected.com)
        assert (model.robot.min_tension, model.robot.max_tension) == (
            robot.min_tension, robot.max_tension)
        if expected.actuator_inertia is not None:
            np.testing.assert_array_equal(model.actuator_inertia, expected.actuator_inertia)


def test_missing_or_bad_parameters_are_named(config_dir):
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    values = values_of(robot)
    with pytest.raises(ParameterError, match="parameter 'platform_mass'"):
        model_from_values({**values, 'platform_mass': None}, robot)
    with pytest.raises(ParameterError, match="parameter 'platform_inertia'"):
        model_from_values({**values, 'platform_inertia': [1.0, 2.0, 3.0]}, robot)
    with pytest.raises(ParameterError, match="parameter 'max_tension'"):
        model_from_values({**values, 'max_tension': 50.0}, robot)


# -- end to end: trajectory_node publish_tensions, sim_node dynamics ---------------------------


def _spin_until(executor, condition, timeout=10.0):
    import time
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, 'timed out waiting'
        executor.spin_once(timeout_sec=0.01)


def _multi_dof(times, positions):
    """Return a MultiDOFJointTrajectory through level poses at ``positions`` (m)."""
    from geometry_msgs.msg import Transform
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
    message = MultiDOFJointTrajectory()
    message.header.frame_id = 'world'
    message.joint_names = ['platform']
    for time, (x, y, z) in zip(times, positions):
        point = MultiDOFJointTrajectoryPoint()
        point.time_from_start.sec = int(time)
        point.time_from_start.nanosec = round((time - int(time)) * 1e9)
        transform = Transform()
        transform.translation.x, transform.translation.y, transform.translation.z = x, y, z
        transform.rotation.w = 1.0
        point.transforms = [transform]
        message.points.append(point)
    return message


def _overrides(parameters):
    from rclpy.parameter import Parameter
    return [Parameter(name, value=value) for name, value in parameters.items()]


def test_trajectory_node_publishes_feedforward_tensions_and_rejects_infeasible_motion(
        ros_context, config_dir):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from cdpr_dq.motion import feedforward
    from cdpr_dq.nodes.conversions import stamp_to_ns
    from cdpr_dq.nodes.trajectory_node import TrajectoryNode
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    node = TrajectoryNode(context=ros_context, parameter_overrides=_overrides({
        **robot.to_parameters(), 'rate': 100.0, 'publish_tensions': True,
        'waypoints_file': str(config_dir / 'waypoints' / 'demo.yaml')}))
    tester = Node('tensions_tester', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(tester)
    received = []
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    tester.create_subscription(JointState, 'cable_setpoints', received.append, reliable)
    waypoints = tester.create_publisher(MultiDOFJointTrajectory, 'waypoints', reliable)
    try:
        _spin_until(executor, lambda: len(received) >= 5)
        message = received[-1]
        stamp = stamp_to_ns(message.header.stamp)
        sample = node.runner.trajectory.sample(node._seconds(stamp) - node.runner.origin)
        expected, feasible = feedforward.feedforward_tensions(robot, *sample)
        assert feasible
        assert len(message.effort) == robot.n
        np.testing.assert_allclose(message.effort, expected, atol=1e-9)
        np.testing.assert_allclose(message.position, robot.lengths(sample.pose), atol=1e-9)
        assert min(message.effort) >= robot.min_tension - 1e-9
        # 0.6 m and back in 0.1 s needs thousands of newtons: rejected, the demo goes on
        running = node.runner.trajectory
        _spin_until(executor, lambda: waypoints.get_subscription_count() > 0)
        handled = node.messages_handled
        waypoints.publish(_multi_dof([0.0, 0.05, 0.1],
                                     [[0.0, 0.0, 1.2], [0.6, 0.3, 1.4], [0.0, 0.0, 1.2]]))
        _spin_until(executor, lambda: node.messages_handled > handled)
        assert 'no cable tensions within [5, 300] N' in node.last_rejection
        assert node.runner.trajectory is running
    finally:
        executor.shutdown()
        node.destroy_node()
        tester.destroy_node()


def test_trajectory_node_publish_tensions_needs_the_mass(ros_context, config_dir):
    from cdpr_dq.nodes.trajectory_node import TrajectoryNode
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    geometry = CableRobot(robot.cable_names, robot.frame_anchors, robot.platform_anchors)
    with pytest.raises(ParameterError, match="parameter 'platform_mass'"):
        TrajectoryNode(context=ros_context, parameter_overrides=_overrides({
            **geometry.to_parameters(), 'publish_tensions': True}))


def test_sim_node_with_dynamics_moves_the_platform_to_the_setpoint(ros_context, config_dir):
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from cdpr_dq.algebra import dualquat as dq
    from cdpr_dq.nodes.sim_node import SimNode
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    sim = SimNode(context=ros_context, parameter_overrides=_overrides({
        **robot.to_parameters(), 'rate': 50.0, 'dynamics': True}))
    tester = Node('dynamics_tester', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sim)
    executor.add_node(tester)
    truths, twists = [], []
    tester.create_subscription(PoseStamped, 'true_pose', truths.append, 100)
    tester.create_subscription(TwistStamped, 'true_twist', twists.append, 100)
    publisher = tester.create_publisher(PoseStamped, 'pose_setpoint', 10)
    target = PoseStamped()
    target.pose.position.x, target.pose.position.y, target.pose.position.z = 0.1, -0.05, 1.3
    target.pose.orientation.z, target.pose.orientation.w = np.sin(0.05), np.cos(0.05)
    goal = dq.from_quaternion_translation([np.cos(0.05), 0.0, 0.0, np.sin(0.05)],
                                          [0.1, -0.05, 1.3])
    try:
        _spin_until(executor, lambda: publisher.get_subscription_count() > 0)
        publisher.publish(target)
        _spin_until(executor, lambda: sim.setpoints_received > 0)
        start = len(truths)
        _spin_until(executor, lambda: len(truths) >= start + 75, timeout=30.0)
    finally:
        executor.shutdown()
        sim.destroy_node()
        tester.destroy_node()
    poses = [dq.from_quaternion_translation(
        [m.pose.orientation.w, m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z],
        [m.pose.position.x, m.pose.position.y, m.pose.position.z]) for m in truths[start:]]
    errors = [np.abs(robot.lengths(pose) - robot.lengths(goal)).max() for pose in poses]
    # it moves by dynamics, not a jump: the first step is far, the last ones close
    assert errors[0] > 1e-2 and errors[-1] < 2e-3
    speeds = [abs(m.twist.linear.x) + abs(m.twist.linear.z) for m in twists[start:]]
    assert max(speeds) > 0.05
