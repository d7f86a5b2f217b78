"""
``trajectory_node`` (node ``cdpr_trajectory``): waypoints in; pose, twist and cable setpoints out.

Waypoints come from the YAML file of parameter ``waypoints_file`` (loaded at start-up), from
``waypoints`` (trajectory_msgs/MultiDOFJointTrajectory) and from ``waypoint_path``
(nav_msgs/Path).  Publishes ``pose_setpoint`` (PoseStamped), ``twist_setpoint``
(TwistStamped, platform frame) at ``rate`` Hz, ``planned_path`` (nav_msgs/Path, transient
local) and, with ``publish_cable_setpoints``, ``cable_setpoints`` (JointState: lengths and
rates; with ``publish_tensions`` also the feed-forward cable tensions in ``effort``, N, and
trajectories no admissible tensions can drive are rejected).  Services ``~/start`` and
``~/stop`` (std_srvs/Trigger, node-private: ``/cdpr_trajectory/start``).  Incoming waypoints
are counted in the serialized message and more than ``max_waypoints`` are refused before any
work; the rest are converted, built and checked on a worker thread, so that setpoints keep
coming on time while a large trajectory is built, and the new trajectory replaces the
running one only when it passed every check.  A thin layer:
parameters, QoS and messages; the trajectories, their checks and the run state are in
:mod:`cdpr_dq.motion.trajectory` and :mod:`cdpr_dq.motion.waypoints` (tensions in
:mod:`cdpr_dq.motion.tensions`).
Run::

    ros2 run cdpr_dq trajectory_node --ros-args --params-file config/trajectory_node.yaml
"""

import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Mapping, Optional

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from cdpr_dq.algebra import dualquat

from cdpr_dq.bags import cdr
from cdpr_dq.motion import waypoints as wp
from cdpr_dq.model.inputs import shortened
from cdpr_dq.nodes import conversions
from cdpr_dq.nodes.conversions import joint_state, ns_to_stamp, stamp_to_ns
from cdpr_dq.nodes.dynamics_parameters import DYNAMICS_PARAMETERS, model_from_values
from cdpr_dq.nodes.params import ParameterError, ParameterSpec, ROBOT_PARAMETERS, declare
from cdpr_dq.nodes.params import robot_from_values
from cdpr_dq.nodes.qos import profile
from cdpr_dq.nodes.spin import run_node
from cdpr_dq.qos import PLANNED_PATH, SETPOINTS
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.feedforward import FeedforwardRunner
from cdpr_dq.motion.trajectory import BOUNDARIES, MODES, TrajectoryError, TrajectoryRunner

NODE_NAME = 'cdpr_trajectory'
NS_PER_S = 1_000_000_000

PARAMETERS = (
    ParameterSpec('waypoints_file', '', 'Waypoint YAML file loaded at start-up (format: '
                  'docs/trajectory_node.md); a relative path that does not exist is '
                  "looked up in the package's config/ (e.g. waypoints/demo.yaml); empty for "
                  'none.', read_only=True),
    ParameterSpec('autostart', True, 'Run the waypoints_file trajectory at start-up; false: '
                  'wait for the start service.', read_only=True),
    ParameterSpec('rate', 200.0, 'Setpoint publishing rate, Hz.', low=0.1, high=10000.0,
                  read_only=True),
    ParameterSpec('mode', 'separate', 'Interpolation: separate (rotation and translation), '
                  'dual_quaternion (all 8 components) or screw (piecewise slerp).',
                  choices=MODES, read_only=True),
    ParameterSpec('boundary', 'natural', 'Cubic spline end condition: natural or '
                  'zero_velocity.', choices=BOUNDARIES, read_only=True),
    ParameterSpec('ramp', True, 'Ramp up and down (eq. 38-40): start and end at rest with '
                  'bounded jerk.', read_only=True),
    ParameterSpec('start_from_current', False, 'Begin every new trajectory at the current '
                  'setpoint (prepended at time 0, or replacing a waypoint at time 0).',
                  read_only=True),
    ParameterSpec('frame_id', 'world', 'frame_id of pose_setpoint and planned_path; incoming '
                  'waypoints must be in it (or leave frame_id empty).', read_only=True),
    ParameterSpec('child_frame_id', 'platform', 'frame_id of twist_setpoint (body twist).',
                  read_only=True),
    ParameterSpec('planned_path_samples', 200, 'Poses in each planned_path message.',
                  low=2, high=100000, read_only=True),
    ParameterSpec('publish_cable_setpoints', False, 'Publish cable_setpoints (needs the robot '
                  'geometry parameters).', read_only=True),
    ParameterSpec('publish_tensions', False, 'Publish cable_setpoints with the feed-forward '
                  'cable tensions of the motion in effort, N, and reject trajectories no '
                  'tensions within min_tension..max_tension can drive (needs the robot '
                  'geometry and platform_mass, platform_inertia).', read_only=True),
    ParameterSpec('min_cable_length', 0.0, 'Reject trajectories with a shorter cable, m; 0: '
                  'no limit (needs the robot geometry).', low=0.0, high=1e4, read_only=True),
    ParameterSpec('max_cable_length', 0.0, 'Reject trajectories with a longer cable, m; 0: '
                  'no limit (needs the robot geometry).', low=0.0, high=1e4, read_only=True),
    ParameterSpec('max_waypoints', 10000, 'Reject waypoint messages and files with more '
                  'waypoints, before reading them.', low=2, high=1_000_000, read_only=True),
) + ROBOT_PARAMETERS + DYNAMICS_PARAMETERS

RELIABLE = profile(SETPOINTS)
LATCHED = profile(PLANNED_PATH)


def optional_robot(values: Mapping[str, Any]) -> Optional[CableRobot]:
    """Return the robot of the geometry parameters, None if ``cable_names`` is unset."""
    if values.get('cable_names') is None:
        return None
    return robot_from_values(values)


def runner_from_values(values: Mapping[str, Any]) -> TrajectoryRunner:
    """Return the TrajectoryRunner of the parameters (raises ParameterError naming one)."""
    robot = optional_robot(values)
    limits = [values[name] or None for name in ('min_cable_length', 'max_cable_length')]
    needs_robot = [name for name, wanted in (
        ('publish_cable_setpoints', values['publish_cable_setpoints']),
        ('publish_tensions', values['publish_tensions']),
        ('min_cable_length', limits[0] is not None),
        ('max_cable_length', limits[1] is not None)) if wanted]
    if robot is None and needs_robot:
        raise ParameterError(needs_robot[0], 'needs the robot geometry (cable_names, '
                             'frame_anchors, platform_anchors)')
    if None not in limits and limits[0] >= limits[1]:
        raise ParameterError('max_cable_length', f'must exceed min_cable_length {limits[0]}')
    settings = (values['mode'], values['boundary'], values['ramp'], values['start_from_current'],
                robot, *limits)
    # Elastic cables stretch under their tensions: the winches must pay out less, by the
    # feed-forward tensions of the motion.
    stretch = values['publish_cable_setpoints'] and robot is not None \
        and robot.cable_stiffness is not None and bool(np.any(robot.cable_stiffness > 0))
    if values['publish_tensions'] or stretch:
        try:
            model = model_from_values(values, robot)
        except ParameterError as error:
            if values['publish_tensions']:
                raise
            raise ParameterError('cable_stiffness', 'elastic cables need the feed-forward '
                                 f'tensions of the motion for their stretch ({error})') from None
        return FeedforwardRunner(model, *settings)
    return TrajectoryRunner(*settings)


def waypoint_file_path(name: str) -> str:
    """Return ``name`` if it exists or is absolute, else the shipped config file of that name."""
    if os.path.isabs(name) or os.path.exists(name):
        return name
    try:
        return str(config_path(name))
    except (FileNotFoundError, ValueError):
        return name


def _seconds(duration: Any) -> float:
    return duration.sec + duration.nanosec / NS_PER_S


def waypoints_from_multi_dof(message: MultiDOFJointTrajectory) -> wp.Waypoints:
    """Return the waypoints of a one-joint MultiDOFJointTrajectory (times: time_from_start)."""
    if len(message.joint_names) != 1:
        raise wp.WaypointError(None, 'joint_names',
                               f'expected one joint, got {len(message.joint_names)}')
    for index, point in enumerate(message.points):
        if len(point.transforms) != 1:
            raise wp.WaypointError(index, 'transforms',
                                   f'expected one transform, got {len(point.transforms)}')
    transforms = [point.transforms[0] for point in message.points]
    return wp.make_waypoints(
        [_seconds(point.time_from_start) for point in message.points],
        [[t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z] for t in transforms],
        [[t.translation.x, t.translation.y, t.translation.z] for t in transforms],
        message.header.frame_id)


def waypoints_from_path(message: Path) -> wp.Waypoints:
    """Return the waypoints of a Path; times are pose stamps minus the header stamp."""
    start = stamp_to_ns(message.header.stamp)
    poses = [stamped.pose for stamped in message.poses]
    return wp.make_waypoints(
        [(stamp_to_ns(stamped.header.stamp) - start) / NS_PER_S for stamped in message.poses],
        [[p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z] for p in poses],
        [[p.position.x, p.position.y, p.position.z] for p in poses],
        message.header.frame_id)


class TrajectoryNode(Node):
    """The trajectory node; see the module docstring and docs/trajectory_node.md."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._epoch_ns = self._now_ns()
        values = declare(self, PARAMETERS)
        self.runner = runner_from_values(values)
        self.frame_id, self.child_frame_id = values['frame_id'], values['child_frame_id']
        self.path_samples = values['planned_path_samples']
        self.max_waypoints = values['max_waypoints']
        # Observable outcome of the incoming messages (for tests and introspection).
        self.messages_handled = 0
        self.last_rejection = ''
        self._handled_lock = threading.Lock()
        self._builder = ThreadPoolExecutor(1, thread_name_prefix='trajectory_builder')
        self.pose_publisher = self.create_publisher(PoseStamped, 'pose_setpoint', RELIABLE)
        self.twist_publisher = self.create_publisher(TwistStamped, 'twist_setpoint', RELIABLE)
        self.path_publisher = self.create_publisher(Path, 'planned_path', LATCHED)
        self.cable_publisher = None
        self.publish_tensions = values['publish_tensions']
        if values['publish_cable_setpoints'] or self.publish_tensions:
            self.cable_publisher = self.create_publisher(JointState, 'cable_setpoints', RELIABLE)
        if values['waypoints_file']:
            self._load_file(waypoint_file_path(values['waypoints_file']), values['autostart'])
        self.create_subscription(MultiDOFJointTrajectory, 'waypoints', self._on_multi_dof,
                                 RELIABLE, raw=True)
        self.create_subscription(Path, 'waypoint_path', self._on_path, RELIABLE, raw=True)
        self.create_service(Trigger, '~/start', self._on_start)
        self.create_service(Trigger, '~/stop', self._on_stop)
        # Compile or load the kernels before the first setpoint needs them.
        seconds = dualquat.prepare()
        if self.cable_publisher is not None:
            seconds += self.runner.robot.prepare()
        self.get_logger().info(f'compiled kernels ready in {seconds:.2f} s')
        self.timer = self.create_timer(1.0 / values['rate'], self._publish_setpoint)

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _seconds(self, stamp_ns: int) -> float:
        # Seconds since the node started: converting whole epoch times to float would round
        # them to a quarter of a microsecond.
        return (stamp_ns - self._epoch_ns) / NS_PER_S

    def _load_file(self, path: str, autostart: bool) -> None:
        try:
            waypoints = wp.load(path, self.max_waypoints)
            self._check_frame(waypoints)
            if autostart:
                now = self._now_ns()
                self._started(self.runner.run(waypoints, self._seconds(now), self._seconds(now)),
                              now, f'file {path}')
            else:
                self.runner.load(waypoints)
                self.get_logger().info(f'loaded {len(waypoints)} waypoints from {path}; '
                                       'waiting for the start service')
        except (wp.WaypointError, TrajectoryError) as error:
            raise ParameterError('waypoints_file', str(error)) from None

    def _check_frame(self, waypoints: wp.Waypoints) -> None:
        if waypoints.frame_id and waypoints.frame_id != self.frame_id:
            raise wp.WaypointError(None, 'frame_id', f'{shortened(repr(waypoints.frame_id))} '
                                   f'is not the node frame_id {self.frame_id!r}')

    def _on_multi_dof(self, raw: bytes) -> None:
        self._receive(raw, 1, MultiDOFJointTrajectory, waypoints_from_multi_dof,
                      "topic 'waypoints'")

    def _on_path(self, raw: bytes) -> None:
        self._receive(raw, 0, Path, waypoints_from_path, "topic 'waypoint_path'")

    def _receive(self, raw: bytes, string_lists: int, message_type: Any, convert: Any,
                 source: str) -> None:
        """Count the waypoints of a serialized message; hand the usable ones to the builder."""
        now = self._now_ns()
        try:
            wp.check_count(cdr.header_sequence_length(raw, string_lists), self.max_waypoints)
        except ValueError as error:
            self._reject(source, error)
        else:
            self._builder.submit(self._build, raw, message_type, convert, source,
                                 now).add_done_callback(self._log_failure)

    def _build(self, raw: bytes, message_type: Any, convert: Any, source: str,
               now: int) -> None:
        """Convert, build and check on the builder thread; then switch to the trajectory."""
        try:
            message = deserialize_message(raw, message_type)
        except RuntimeError as error:
            self._reject(source, f'malformed message ({error})')
            return
        # A zero header stamp means "start now".
        origin = stamp_to_ns(message.header.stamp) or now
        try:
            waypoints = convert(message)
            self._check_frame(waypoints)
            trajectory = self.runner.prepare(waypoints, self._seconds(now))
        except (wp.WaypointError, TrajectoryError) as error:
            self._reject(source, error)
        else:
            self.runner.switch(waypoints, trajectory, self._seconds(origin))
            self._started(trajectory, origin, source)
            self._count_handled()

    def _log_failure(self, future: Any) -> None:
        # An exception on the builder thread would otherwise vanish with its future.
        if not future.cancelled() and future.exception() is not None:
            self.get_logger().error(f'building a trajectory failed: {future.exception()!r}')

    def _reject(self, source: str, error: Any) -> None:
        self.last_rejection = f'rejected waypoints from {source}: {error}'
        self.get_logger().error(f'{self.last_rejection}; the running trajectory goes on')
        self._count_handled()

    def _count_handled(self) -> None:
        with self._handled_lock:
            self.messages_handled += 1

    def destroy_node(self) -> None:
        """Let the builder finish the trajectory it is building, then destroy the node."""
        self._builder.shutdown(cancel_futures=True)
        super().destroy_node()

    def _started(self, trajectory: Any, origin_ns: int, source: str) -> None:
        self.get_logger().info(
            f'new trajectory from {source}: {len(trajectory.waypoints)} waypoints, '
            f'{trajectory.duration:.3f} s, mode {trajectory.mode}')
        self._publish_path(trajectory, origin_ns)

    def _publish_path(self, trajectory: Any, origin_ns: int) -> None:
        times = trajectory.sample_times(self.path_samples)
        message = Path()
        message.header.frame_id = self.frame_id
        message.header.stamp = ns_to_stamp(max(origin_ns, 0))
        for time, pose in zip(times.tolist(), trajectory.pose(times)):
            stamped = PoseStamped()
            stamped.header.frame_id = self.frame_id
            message.poses.append(conversions.fill_pose_stamped(
                stamped, max(origin_ns + round(time * NS_PER_S), 0),
                *conversions.pose_fields(pose)))
        self.path_publisher.publish(message)

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        now = self._now_ns()
        try:
            trajectory = self.runner.start(self._seconds(now))
        except (wp.WaypointError, TrajectoryError) as error:
            response.success, response.message = False, f'cannot start: {error}'
            self.get_logger().error(response.message)
            return response
        self._started(trajectory, now, 'start service')
        response.success, response.message = True, (
            f'started {len(trajectory.waypoints)} waypoints over {trajectory.duration:.3f} s')
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        self.runner.stop(self._seconds(self._now_ns()))
        response.success, response.message = True, 'stopped: holding the current pose'
        self.get_logger().info(response.message)
        return response

    def _publish_setpoint(self) -> None:
        now = self._now_ns()
        setpoint = self.runner.setpoint(self._seconds(now))
        if setpoint is None:
            return
        cables = None
        if self.cable_publisher is not None:
            cables = self.runner.cable_setpoints(setpoint)
            efforts = self.runner.tensions(setpoint) if self.publish_tensions else ()
            cables = (*cables, efforts)
        values = [setpoint.pose, setpoint.twist] + ([] if cables is None else list(cables))
        if not all(np.all(np.isfinite(value)) for value in values):
            self.get_logger().error('setpoint is not finite; not published',
                                    throttle_duration_sec=5.0)
            return
        pose = PoseStamped()
        pose.header.frame_id = self.frame_id
        self.pose_publisher.publish(conversions.fill_pose_stamped(
            pose, now, *conversions.pose_fields(setpoint.pose)))
        twist = TwistStamped()
        twist.header.frame_id = self.child_frame_id
        self.twist_publisher.publish(conversions.fill_twist_stamped(
            twist, now, *dualquat.velocities_from_twist(setpoint.twist)))
        if cables is not None:
            self.cable_publisher.publish(joint_state(self.runner.robot.cable_names, cables[0],
                                                     cables[1], cables[2], stamp_ns=now))


def main(args: Optional[list] = None) -> int:
    """Run the node until Ctrl-C; exit code 0 on a clean stop, 1 on bad parameters."""
    return run_node(TrajectoryNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
