"""
``sim_node`` (node ``cdpr_sim``): a simulated cable robot that follows pose setpoints.

Subscribes ``pose_setpoint`` (geometry_msgs/PoseStamped, world frame); publishes, every
1/``rate`` s, ``cable_states`` (sensor_msgs/JointState: cable names, lengths with
``length_noise`` m and rates with ``velocity_noise`` m/s of Gaussian noise), the ground
truth ``true_pose`` (geometry_msgs/PoseStamped) and ``true_twist`` (geometry_msgs/TwistStamped,
platform frame), and RViz ``markers`` of the true robot (namespaces ``true_*``,
translucent).  The simulation is :class:`cdpr_dq.motion.simulation.SimulatedRobot`; its motion
model
is chosen by :func:`motion_model` (kinematic, first-order lag ``time_constant``; or, with
``dynamics: true``, the platform dynamics under cable-length-controlled tensions,
:class:`cdpr_dq.motion.control.DynamicFollower`, which needs the mass parameters).  Run::

    ros2 run cdpr_dq sim_node --ros-args --params-file config/lab_frame.yaml \
        --params-file config/sim_node.yaml
"""

from __future__ import annotations

import sys
from typing import Any, Mapping, Optional

from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.estimator import EstimatorSettings
from cdpr_dq.model.markers import RobotDrawing, cable_colours
from cdpr_dq.nodes import conversions
from cdpr_dq.nodes.dynamics_parameters import (DYNAMICS_PARAMETERS, model_from_values,
                                               robot_with_dynamics)
from cdpr_dq.nodes.markers import FRAME_MARKERS_PERIOD_S, MARKERS_QOS, MarkerMessages
from cdpr_dq.nodes.params import ParameterError, ParameterSpec, ROBOT_PARAMETERS, declare
from cdpr_dq.nodes.params import pose_from_parameter
from cdpr_dq.nodes.qos import profile
from cdpr_dq.nodes.spin import run_node
from cdpr_dq.nodes.throttle import RateLimit
from cdpr_dq.qos import SIMULATION
from cdpr_dq.motion.simulation import KinematicFollower, SimulatedRobot
from cdpr_dq.motion.control import DynamicFollower

NODE_NAME = 'cdpr_sim'
QOS = profile(SIMULATION)
TRUTH_ALPHA = 0.4
"""Opacity of the true robot's markers, so that the estimate shows through them."""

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
    ParameterSpec('publish_efforts', False, 'Put the true cable tensions (N) into '
                  'cable_states.effort (known for elastic cables or with dynamics).',
                  read_only=True),
    ParameterSpec('publish_markers', True, 'Publish RViz markers of the true robot on markers '
                  '(namespaces true_*).', read_only=True),
    ParameterSpec('markers_rate_hz', 30.0, 'Largest rate of the markers, Hz.',
                  low=0.1, high=1000.0, read_only=True),
    ParameterSpec('world_frame', 'world', 'frame_id of true_pose and the markers.',
                  read_only=True),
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
    pose = pose_from_parameter('initial_pose', values.get('initial_pose'))
    if pose is not None:
        return pose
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
        self.robot = robot_with_dynamics(values)
        seed = values['seed']
        self.simulation = SimulatedRobot(
            self.robot, initial_pose(values, self.robot), motion_model(values, self.robot),
            values['length_noise'], values['velocity_noise'], None if seed < 0 else seed)
        self.world_frame = values['world_frame']
        self.platform_frame = values['platform_frame']
        self.publish_efforts = values['publish_efforts']
        self.period_s = 1.0 / values['rate']
        self.cable_publisher = self.create_publisher(JointState, 'cable_states', QOS)
        self.pose_publisher = self.create_publisher(PoseStamped, 'true_pose', QOS)
        self.twist_publisher = self.create_publisher(TwistStamped, 'true_twist', QOS)
        self.create_subscription(PoseStamped, 'pose_setpoint', self._on_setpoint, QOS)
        self.marker_publisher = None
        if values['publish_markers']:
            self.marker_publisher = self.create_publisher(MarkerArray, 'markers', MARKERS_QOS)
            self._frame_rate = RateLimit(1.0 / FRAME_MARKERS_PERIOD_S)
            self._marker_rate = RateLimit(values['markers_rate_hz'])
            self._marker_colours = cable_colours(self.robot.n, alpha=TRUTH_ALPHA)
            self._drawing = RobotDrawing(self.robot)
            self._marker_messages = MarkerMessages(self._drawing, self.robot.cable_names,
                                                   self.world_frame, 'true_', TRUTH_ALPHA)
        self.setpoints_received = 0
        # Compile or load the kernels before the first tick needs them.
        seconds = dq.prepare() + self.robot.prepare()
        if self.marker_publisher is not None:
            seconds += self._drawing.prepare()
        self.create_timer(self.period_s, self._tick)
        x, y, z = dq.translation(self.simulation.pose).tolist()
        motion = ('dynamics under controlled cable tensions' if values['dynamics'] else
                  f"kinematic, time constant {values['time_constant']:g} s")
        self.get_logger().info(
            f"simulating {self.robot.n} cables ({', '.join(self.robot.cable_names)}) at "
            f"{values['rate']:g} Hz, length noise {values['length_noise']:g} m, velocity "
            f"noise {values['velocity_noise']:g} m/s, {motion}; platform at ({x:.3f}, "
            f"{y:.3f}, {z:.3f}) m, following pose_setpoint (compiled kernels ready in "
            f"{seconds:.2f} s)")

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
        readings, rates, tensions = self.simulation.measure()
        stamp_ns = self.get_clock().now().nanoseconds
        efforts = tensions if self.publish_efforts and tensions is not None else ()
        self.cable_publisher.publish(conversions.joint_state(
            self.robot.cable_names, readings, rates, efforts, stamp_ns))
        pose = PoseStamped()
        pose.header.frame_id = self.world_frame
        self.pose_publisher.publish(conversions.fill_pose_stamped(
            pose, stamp_ns, *conversions.pose_fields(self.simulation.pose)))
        twist = TwistStamped()
        twist.header.frame_id = self.platform_frame
        self.twist_publisher.publish(conversions.fill_twist_stamped(
            twist, stamp_ns, *dq.velocities_from_twist(self.simulation.twist)))
        if self.marker_publisher is not None and self._marker_rate.ready():
            self.marker_publisher.publish(self._marker_messages.fill(
                self._drawing.at(self.simulation.pose, self._marker_colours), stamp_ns,
                self._frame_rate.ready()))


def main(args: Optional[list] = None) -> int:
    """Run the node until Ctrl-C; exit code 0 on a clean stop, 1 on bad parameters."""
    return run_node(SimNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
