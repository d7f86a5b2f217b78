"""
``sim_node`` (node ``cdpr_sim``): a simulated cable robot that follows pose setpoints.

Subscribes ``pose_setpoint`` (geometry_msgs/PoseStamped, world frame); publishes, every
1/``rate`` s, ``cable_states`` (sensor_msgs/JointState: cable names, lengths with
``length_noise`` m and rates with ``velocity_noise`` m/s of Gaussian noise), and the ground
truth ``true_pose`` (geometry_msgs/PoseStamped) and ``true_twist`` (geometry_msgs/TwistStamped,
platform frame).  The simulation is :class:`cdpr_dq.simulation.SimulatedRobot`; its motion
model is chosen by :func:`motion_model` (kinematic, first-order lag ``time_constant``; or,
with ``dynamics: true``, the platform dynamics under cable-length-controlled tensions,
:class:`cdpr_dq.tensions.DynamicFollower`, which needs the mass parameters).
Run::

    ros2 run cdpr_dq sim_node --ros-args --params-file config/lab_frame.yaml
"""

from __future__ import annotations

import sys
from typing import Any, Mapping, Optional

from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from cdpr_dq import dualquat as dq
from cdpr_dq.estimator import EstimatorSettings
from cdpr_dq.nodes import conversions
from cdpr_dq.nodes.dynamics_parameters import DYNAMICS_PARAMETERS, model_from_values
from cdpr_dq.nodes.params import ParameterError, ParameterSpec, ROBOT_PARAMETERS, declare
from cdpr_dq.nodes.params import robot_from_values
from cdpr_dq.nodes.spin import run_node
from cdpr_dq.simulation import KinematicFollower, SimulatedRobot
from cdpr_dq.tensions import DynamicFollower

NODE_NAME = 'cdpr_sim'
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

SIM_PARAMETERS = (
    ParameterSpec('rate', 100.0, 'Publishing rate of cable_states, Hz.', low=0.1, high=10000.0,
                  read_only=True),
    ParameterSpec('length_noise', 0.0, 'Standard deviation of the length noise, m.',
                  low=0.0, high=1.0, read_only=True),
    ParameterSpec('velocity_noise', 0.0, 'Standard deviation of the length-rate noise, m/s.',
                  low=0.0, high=10.0, read_only=True),
    ParameterSpec('seed', -1, 'Noise seed; -1 for fresh entropy.', low=-1, high=2 ** 63 - 1,
                  read_only=True),
    ParameterSpec('time_constant', 0.0,
                  'First-order lag of the platform behind the setpoint, s (0: none).',
                  low=0.0, high=100.0, read_only=True),
    ParameterSpec('dynamics', False,
                  'Integrate the platform dynamics instead of following kinematically.',
                  read_only=True),
    ParameterSpec('initial_pose', None,
                  'Start pose x, y, z (m, world), qx, qy, qz, qw; default: the middle of the '
                  'workspace (or of the frame anchors), level.', read_only=True),
    ParameterSpec('world_frame', 'world', 'frame_id of true_pose.', read_only=True),
    ParameterSpec('platform_frame', 'platform', 'frame_id of true_twist.', read_only=True),
)
ALL_PARAMETERS = ROBOT_PARAMETERS + SIM_PARAMETERS + DYNAMICS_PARAMETERS


def motion_model(values: Mapping[str, Any], robot: Any = None) -> object:
    """
    Return the platform motion model the parameters ask for.

    Raises
    ------
    ParameterError
        ``dynamics: true`` without the robot or its mass parameters.

    """
    if values['dynamics']:
        if robot is None:
            raise ParameterError('dynamics', 'needs the robot geometry')
        return DynamicFollower(model_from_values(values, robot))
    return KinematicFollower(values['time_constant'])


def initial_pose(values: Mapping[str, Any], robot) -> Any:
    """Return the start pose (unit dual quaternion) from ``initial_pose`` or the default."""
    if values.get('initial_pose') is not None:
        try:
            return EstimatorSettings.pose_from_xyz_quaternion(values['initial_pose'])
        except ValueError as error:
            raise ParameterError('initial_pose', str(error).split(': ', 1)[-1]) from None
    if robot.workspace_min is not None and robot.workspace_max is not None:
        centre = (robot.workspace_min + robot.workspace_max) / 2
    else:
        centre = robot.frame_anchors.mean(axis=0)
    return dq.from_quaternion_translation([1.0, 0.0, 0.0, 0.0], centre)


class SimNode(Node):
    """The simulated robot node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build the simulation, publishers, subscription and timer."""
        super().__init__(NODE_NAME, **kwargs)
        values = declare(self, ALL_PARAMETERS)
        self.robot = robot_from_values(values)
        seed = values['seed']
        self.simulation = SimulatedRobot(
            self.robot, initial_pose(values, self.robot), motion_model(values, self.robot),
            values['length_noise'], values['velocity_noise'], None if seed < 0 else seed)
        self.world_frame = values['world_frame']
        self.platform_frame = values['platform_frame']
        self.period_s = 1.0 / values['rate']
        self.cable_publisher = self.create_publisher(JointState, 'cable_states', QOS)
        self.pose_publisher = self.create_publisher(PoseStamped, 'true_pose', QOS)
        self.twist_publisher = self.create_publisher(TwistStamped, 'true_twist', QOS)
        self.create_subscription(PoseStamped, 'pose_setpoint', self._on_setpoint, QOS)
        self.setpoints_received = 0
        self.create_timer(self.period_s, self._tick)

    def _on_setpoint(self, message: PoseStamped) -> None:
        position, orientation = message.pose.position, message.pose.orientation
        try:
            pose = EstimatorSettings.pose_from_xyz_quaternion(
                [position.x, position.y, position.z, orientation.x, orientation.y,
                 orientation.z, orientation.w])
        except ValueError as error:
            self.get_logger().warning(f'pose_setpoint ignored: {error}',
                                      throttle_duration_sec=5.0)
            return
        self.setpoints_received += 1
        self.simulation.set_setpoint(pose)

    def _tick(self) -> None:
        self.simulation.step(self.period_s)
        lengths, rates = self.simulation.measure()
        stamp_ns = self.get_clock().now().nanoseconds
        self.cable_publisher.publish(conversions.joint_state(
            self.robot.cable_names, lengths, rates, (), stamp_ns))
        quaternion, translation = dq.to_quaternion_translation(self.simulation.pose)
        pose = PoseStamped()
        pose.header.stamp = conversions.ns_to_stamp(stamp_ns)
        pose.header.frame_id = self.world_frame
        point, rotation = pose.pose.position, pose.pose.orientation
        point.x, point.y, point.z = (float(v) for v in translation)
        rotation.w, rotation.x, rotation.y, rotation.z = (float(v) for v in quaternion)
        self.pose_publisher.publish(pose)
        angular, linear = dq.velocities_from_twist(self.simulation.twist)
        twist = TwistStamped()
        twist.header.stamp = pose.header.stamp
        twist.header.frame_id = self.platform_frame
        twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = (
            float(v) for v in linear)
        twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = (
            float(v) for v in angular)
        self.twist_publisher.publish(twist)


def main(args: Optional[list] = None) -> int:
    """Run the node until Ctrl-C; exit code 0 on a clean stop, 1 on bad parameters."""
    return run_node(SimNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
