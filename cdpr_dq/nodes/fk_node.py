"""
``fk_node`` (node ``cdpr_fk``): cable lengths in; pose, twist, odometry, wrench out.

Subscribes ``cable_states`` (sensor_msgs/JointState); publishes ``pose``, ``twist``, ``odom``,
``wrench``, ``/diagnostics``, RViz ``markers`` (visualization_msgs/MarkerArray) and, when tf2_ros
is there, the transform world_frame → platform_frame on ``/tf``. A thin layer: parameters,
QoS, message conversion and diagnostics; the estimation itself is
:class:`cdpr_dq.estimation.estimator.CableStateEstimator`, shared with the offline replay, and the
markers' geometry :mod:`cdpr_dq.model.markers`. Run::

    ros2 run cdpr_dq fk_node --ros-args --params-file config/fk_node.yaml
"""

from __future__ import annotations

import os
import struct
import sys
import time
from collections import Counter
from typing import Any, Callable, Mapping, MutableMapping, Optional

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TransformStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from cdpr_dq.bags.cdr import EstimateMessages, JointStateDecoder, unstamped
from cdpr_dq.bags.cdr import prepare as cdr_prepare
from cdpr_dq.estimation.estimator import CableStateEstimator, Drop, DropReason
from cdpr_dq.estimation.estimator import EstimatorSettings, Event
from cdpr_dq.estimation.estimator import Estimate, Result, TWIST_SOURCES
from cdpr_dq.estimation.estimator import KERNEL_STATUS
from cdpr_dq.kernel import aot
from cdpr_dq.model.markers import RESIDUAL_SCALE_SIGMAS, RobotDrawing, cable_colours
from cdpr_dq.nodes import conversions
from cdpr_dq.nodes.diagnostics import SolveStatistics, left_out_cables, status_message
from cdpr_dq.nodes.markers import FRAME_MARKERS_PERIOD_S, MARKERS_QOS, MarkerMessages
from cdpr_dq.nodes.params import ParameterError, ParameterSpec, ROBOT_PARAMETERS, declare
from cdpr_dq.nodes.dynamics_parameters import DYNAMICS_PARAMETERS, robot_with_dynamics
from cdpr_dq.nodes.params import on_set_callback, pose_from_parameter
from cdpr_dq.nodes.qos import profile
from cdpr_dq.nodes.spin import run_node
from cdpr_dq.nodes.tf import tf_broadcaster
from cdpr_dq.nodes.throttle import KeyedThrottle, RateLimit
from cdpr_dq.qos import FK_OUTPUTS, SENSOR_INPUT

NODE_NAME = "cdpr_fk"
DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0
FAST_WINDOW_S = 0.05
FAST_WAIT_S = 0.005

SOLVER_PARAMETERS = (
    ParameterSpec("tolerance", 1e-10, "Newton-Raphson stop: size (eq. 11) of the step.",
                  low=1e-15, high=1e-2),
    ParameterSpec("max_iterations", 30, "Newton-Raphson iteration cap per solve.",
                  low=1, high=1000),
    ParameterSpec("residual_threshold", 0.01,
                  "Largest RMS cable-length residual of a published pose, m.",
                  low=1e-9, high=10.0),
    ParameterSpec("cable_length_stddev", 0.001,
                  "Standard deviation of a measured cable length, m (covariances).",
                  low=1e-9, high=1.0),
    ParameterSpec("cable_velocity_stddev", 0.001,
                  "Standard deviation of a measured cable length rate, m/s (twist covariance "
                  "from velocities).", low=1e-9, high=10.0),
    ParameterSpec("twist_source", "auto",
                  "Twist from JointState.velocity through Λ (velocity), from consecutive poses "
                  "(poses), or velocities when present, else poses (auto).",
                  choices=TWIST_SOURCES),
    ParameterSpec("fault_isolation", True,
                  "Test each solve's residual against cable_length_stddev and, with 8 or more "
                  "usable cables, exclude the one cable (two with 9 or more) that explains a "
                  "failed test."),
    ParameterSpec("fault_false_alarm_probability", 1e-9,
                  "Probability that the fault test flags a message whose lengths carry only "
                  "cable_length_stddev noise.", low=1e-15, high=0.01),
    ParameterSpec("fault_hold_s", 1.0,
                  "An exclusion lasting this long (s) is a persistent fault: an ERROR "
                  "diagnostic until the cable agrees again.", low=0.0, high=1e6),
)

INTERFACE_PARAMETERS = (
    ParameterSpec("input_reliable", False,
                  "Subscribe cable_states with reliable QoS instead of sensor data (best "
                  "effort).", read_only=True),
    ParameterSpec("world_frame", "world", "frame_id of pose and odom.", read_only=True),
    ParameterSpec("platform_frame", "platform",
                  "frame_id of twist and wrench, child_frame_id of odom.", read_only=True),
    ParameterSpec("spin_wait_s", 0.0,
                  "Poll cable_states this long (s) for the next message before sleeping; "
                  "spends a core while messages flow, saves the per-message wake-up cost.",
                  low=0.0, high=FAST_WINDOW_S, read_only=True),
    ParameterSpec("publish_markers", True,
                  "Publish RViz markers of the robot (cables coloured by tension or length "
                  "residual, platform, frame anchors) on markers.", read_only=True),
    ParameterSpec("markers_rate_hz", 30.0, "Largest rate of the markers, Hz.",
                  low=0.1, high=1000.0, read_only=True),
    ParameterSpec("publish_tf", True,
                  "Broadcast world_frame -> platform_frame on /tf (needs tf2_ros).",
                  read_only=True),
    ParameterSpec("initial_pose", None,
                  "Optional start of the first solve: x, y, z (m, world frame), qx, qy, qz, qw;"
                  " unset for a cold start.", read_only=True),
)

ALL_PARAMETERS = ROBOT_PARAMETERS + SOLVER_PARAMETERS + INTERFACE_PARAMETERS + \
    DYNAMICS_PARAMETERS
"""The mass properties come last: the elasto-geometric solve (elastic cables without measured
tensions) balances the platform's weight, and is off without ``platform_mass``."""

TRANSPORT_VARIABLE = "FASTDDS_BUILTIN_TRANSPORTS"
TRANSPORT_DEFAULT = "DEFAULT?sockets_size=4MB"
"""Fast DDS builtin transports (shared memory and UDP) with 4 MB socket buffers. With the
defaults a 1 kHz stream here loses samples on the shared-memory path, which the reliable
protocol repairs only after 100-340 ms; with this setting that became rare, not impossible
(docs/benchmarks.md "node"). UDP alone avoided it too but the echo baseline then lost
messages from 3 kHz on."""

USER_TRANSPORT_VARIABLES = (TRANSPORT_VARIABLE, "FASTDDS_DEFAULT_PROFILES_FILE",
                            "FASTRTPS_DEFAULT_PROFILES_FILE")
"""Any of these set means the user configures Fast DDS: :func:`configure_transport` keeps out."""

QUEUE_DEPTH = FK_OUTPUTS.depth
"""History depth of every topic: 0.1 s at 1 kHz, so a stream survives scheduling hiccups."""

INPUT_QOS = profile(SENSOR_INPUT)
"""Sensor-data QoS (best effort, volatile, keep last) with a deeper queue than its 5."""

INPUT_RELIABLE_QOS = QoSProfile(depth=QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
OUTPUT_QOS = profile(FK_OUTPUTS)


def configure_transport(environ: MutableMapping[str, str]) -> bool:
    """
    Set :data:`TRANSPORT_DEFAULT` in ``environ`` unless the user configures Fast DDS.

    Must run before the process's first rclpy context starts (Fast DDS reads the variable
    when it creates the participant). Only for rmw_fastrtps (the Jazzy default); returns
    whether it set the variable.
    """
    rmw = environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if not rmw.startswith("rmw_fastrtps") or any(
            environ.get(name) for name in USER_TRANSPORT_VARIABLES):
        return False
    environ[TRANSPORT_VARIABLE] = TRANSPORT_DEFAULT
    return True


def settings_from_values(values: Mapping[str, Any]) -> EstimatorSettings:
    """
    Return the EstimatorSettings of the solver parameters and ``initial_pose``.

    Raises
    ------
    ParameterError
        Naming the bad parameter.

    """
    pose = pose_from_parameter("initial_pose", values.get("initial_pose"))
    try:
        return EstimatorSettings(
            tolerance=values["tolerance"], max_iterations=values["max_iterations"],
            residual_threshold=values["residual_threshold"],
            cable_length_stddev=values["cable_length_stddev"],
            cable_velocity_stddev=values["cable_velocity_stddev"],
            twist_source=values["twist_source"], initial_pose=pose,
            fault_isolation=values["fault_isolation"],
            fault_false_alarm_probability=values["fault_false_alarm_probability"],
            fault_hold_s=values["fault_hold_s"])
    except ValueError as error:
        name, _, problem = str(error).partition(": ")
        raise ParameterError(name, problem) from None


def take_queued(subscription, message_type, on_message: Callable[[Any], None],
                wait_set, context_handle, poll_s: float = 0.0) -> None:
    """
    Pass each message queued on ``subscription`` to ``on_message``; with ``wait_set``, wait too.

    rclpy's executor rebuilds its wait set over every entity of the node (six parameter
    services, QoS event handlers, the timer) for each message, which costs about as much
    as a solve. So a subscription callback takes the messages queued behind its own here
    and, given a wait set (the node has its executor to itself), waits for the next one on
    the subscription alone (up to FAST_WAIT_S), after polling for it ``poll_s`` s first
    (``spin_wait_s``). After FAST_WINDOW_S at most this returns, so the timer and the
    parameter services wait no longer than that. Sharing an executor it must not wait
    (``wait_set`` None): the other nodes could not run meanwhile.

    rclpy has no public call to take a queued message or to wait on one subscription, so
    this uses its private layer: the subscription's C handle (``take_message``), a wait set
    from :func:`subscription_wait_set` and the context's handle. These two functions are
    the only users. Measured worth it (``cdpr-dq bench node --no-baseline --no-listener
    --duration 20 --max-rate 1000``, lab_frame at 1 kHz, 2026-12-24 09:38-09:46 UTC, d89f568,
    2-core machine, two alternating runs each): node CPU per message 124 and 108 µs with this
    loop, 300 and 281 µs without it (one message per executor wake-up, which rebuilds the
    executor's wait set each time): 60 % less. It was 55 % on 2026-12-17 (288 and 278 against
    633 and 618 µs), 40 % before the node went serialized.
    """
    handle, raw = subscription.handle, subscription.raw
    deadline = time.monotonic() + FAST_WINDOW_S
    while True:
        with handle:
            taken = handle.take_message(message_type, raw)
        now = time.monotonic()
        if taken is None and wait_set is not None and poll_s > 0.0:
            # A thread that sleeps runs its next message up to twice as slowly here (README
            # "Benchmarks → node"), so optionally poll instead of sleeping.
            poll_end = min(deadline, now + poll_s)
            while taken is None and now < poll_end:
                with handle:
                    taken = handle.take_message(message_type, raw)
                now = time.monotonic()
        remaining = deadline - now
        if taken is not None:
            on_message(taken[0])
            if remaining > 0.0:
                continue
            return
        if wait_set is None or remaining <= 0.0:
            return
        with handle, context_handle:
            wait_set.clear_entities()
            wait_set.add_subscription(handle)
            wait_set.wait(int(min(remaining, FAST_WAIT_S) * 1e9))
        if not wait_set.get_ready_entities("subscription"):
            return


def subscription_wait_set(node: Node) -> Any:
    """Return a wait set for one subscription of ``node`` (private rclpy: see take_queued)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation
    return rclpy_implementation.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)


class FkNode(Node):
    """The forward-kinematics node; see the module docstring and docs/fk_node.md."""

    def __init__(self, own_executor: bool = False, **kwargs: Any) -> None:
        """
        Declare the parameters, build the estimator, publishers and subscription.

        ``own_executor``: the node is alone in its executor (as :func:`main` runs it), so
        its cable_states callback may wait for the next message itself. ``kwargs`` go to
        rclpy.node.Node (e.g. ``parameter_overrides``). Raises ParameterError naming a bad
        parameter.
        """
        super().__init__(NODE_NAME, **kwargs)
        try:
            self._values = declare(self, ALL_PARAMETERS)
            robot = robot_with_dynamics(self._values)
            self.estimator = CableStateEstimator(robot, settings_from_values(self._values))
        except ParameterError:
            self.destroy_node()
            raise
        self.world_frame = self._values["world_frame"]
        self.platform_frame = self._values["platform_frame"]
        self.messages_received = 0
        self._decoder = JointStateDecoder()
        self._outputs = EstimateMessages(self.world_frame, self.platform_frame)
        self._undecodable: Counter = Counter()
        self._transform = TransformStamped()
        self._transform.header.frame_id = self.world_frame
        self._transform.child_frame_id = self.platform_frame
        self._window = SolveStatistics()
        self._window_start = time.monotonic()
        self._throttle = KeyedThrottle(WARN_THROTTLE_S)
        self._held: tuple = ()
        self.pose_publisher = self.create_publisher(PoseStamped, "pose", OUTPUT_QOS)
        self.twist_publisher = self.create_publisher(TwistStamped, "twist", OUTPUT_QOS)
        self.odom_publisher = self.create_publisher(Odometry, "odom", OUTPUT_QOS)
        self.wrench_publisher = self.create_publisher(WrenchStamped, "wrench", OUTPUT_QOS)
        self.diagnostics_publisher = self.create_publisher(
            DiagnosticArray, "/diagnostics", OUTPUT_QOS)
        self.marker_publisher = None
        if self._values["publish_markers"]:
            self.marker_publisher = self.create_publisher(MarkerArray, "markers", MARKERS_QOS)
            self._frame_rate = RateLimit(1.0 / FRAME_MARKERS_PERIOD_S)
            self._marker_rate = RateLimit(self._values["markers_rate_hz"])
            self._drawing = RobotDrawing(robot)
            self._marker_messages = MarkerMessages(self._drawing, robot.cable_names,
                                                   self.world_frame)
        self.tf_broadcaster = tf_broadcaster(self, self.world_frame, self.platform_frame) \
            if self._values["publish_tf"] else None
        self._prepare()
        input_qos = INPUT_RELIABLE_QOS if self._values["input_reliable"] else INPUT_QOS
        # Serialized (raw) input: see CableStateEstimator.process_serialized.
        self.subscription = self.create_subscription(
            JointState, "cable_states", self._on_cable_states, input_qos, raw=True)
        self._wait_set = subscription_wait_set(self) if own_executor else None
        self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics)
        self.add_on_set_parameters_callback(
            on_set_callback(SOLVER_PARAMETERS, self._apply_settings))
        self.get_logger().info(
            f"estimating the pose of {robot.n} cables ({', '.join(robot.cable_names)}) "
            f"from cable_states")

    def _prepare(self) -> None:
        """Compile or load the compiled kernels now, before the first message can arrive."""
        seconds = self.estimator.prepare() + cdr_prepare()
        if self.marker_publisher is not None:
            seconds += self._drawing.prepare()
        self.get_logger().info(f"compiled kernels ready in {seconds:.2f} s (per-message "
                               f"kernel {aot.DESCRIPTIONS[KERNEL_STATUS]})")

    def _apply_settings(self, changed: Mapping[str, Any]) -> Optional[str]:
        """Take new solver settings into use; return a reason to reject them, or None."""
        values = {**self._values, **changed}
        try:
            settings = settings_from_values(values)
        except ParameterError as error:
            return str(error)
        self._values = values
        self.estimator.update_settings(settings)
        return None

    def _on_cable_states(self, message: bytes) -> None:
        """Handle ``message`` (serialized) and those queued behind it (:func:`take_queued`)."""
        self._handle(message)
        take_queued(self.subscription, JointState, self._handle, self._wait_set,
                    self.context.handle, self._values["spin_wait_s"])

    def _handle(self, message: bytes) -> None:
        self.messages_received += 1
        fallback = self.get_clock().now().nanoseconds if unstamped(message) else 0
        try:
            result = self.estimator.process_serialized(message, self._decoder, fallback,
                                                       self._outputs)
        except (ValueError, struct.error, UnicodeDecodeError):
            result = self._process_deserialized(message, fallback)
        if isinstance(result, Drop):
            self._window.add(result)
            self._warn(result.reason, f"cable_states dropped ({result.reason.value}): "
                                      f"{result.detail}")
            return
        left_out = ""
        # Excluded cables are not used, so an estimate with some is degraded.
        if result.degraded or result.suspected_cables or self._held:
            self._report_faults(result)
        if result.degraded:
            names, positions = conversions.joint_state_fields_of(message, self._decoder)[:2]
            left_out = left_out_cables(self.estimator.robot.cable_names, names, positions,
                                       result.cables_used, result.excluded_cables)
            self._warn(Event.DEGRADED, f"cable_states solved with "
                       f"{int(result.cables_used.sum())} of {result.cables_used.size} cables: "
                       f"{left_out}")
        self._window.add(result, left_out)
        pose, twist, odom, wrench = self._outputs.serialized()
        self.pose_publisher.publish(pose)
        if twist is not None:
            self.twist_publisher.publish(twist)
        self.odom_publisher.publish(odom)
        if wrench is not None:
            self.wrench_publisher.publish(wrench)
        if self.tf_broadcaster is not None:
            self.tf_broadcaster.sendTransform(conversions.fill_transform_stamped(
                self._transform, result.stamp_ns, result.position, result.orientation))
        # Built only for a reader (RViz open): a build takes 0.15-0.3 ms, and the messages
        # queued behind it set the latency's p99 (docs/fk_node.md, "Markers").
        if self.marker_publisher is not None and \
                self.marker_publisher.get_subscription_count() and self._marker_rate.ready():
            self.marker_publisher.publish(self.markers(result))

    def _process_deserialized(self, message: bytes, fallback: int) -> Result:
        """Estimate from bytes the kernel does not read (big-endian CDR), or drop them."""
        try:
            names, positions, velocities, efforts, stamp_ns = \
                conversions.deserialized_joint_state_fields(message)
        except ValueError as error:
            self._undecodable[DropReason.UNDECODABLE] += 1
            return Drop(DropReason.UNDECODABLE, 0, str(error))
        return self.estimator.process(names, positions, velocities, efforts, stamp_ns, fallback,
                                      self._outputs)

    def markers(self, estimate: Estimate) -> MarkerArray:
        """
        Return the RViz markers of ``estimate``.

        Cables are coloured by tension when the estimate has tensions (measured efforts or
        the elasto-geometric solve's), else by their length residual, orange from
        RESIDUAL_SCALE_SIGMAS σ on.
        """
        robot = self.estimator.robot
        colours = cable_colours(
            robot.n, estimate.residuals,
            RESIDUAL_SCALE_SIGMAS * self.estimator.settings.cable_length_stddev,
            estimate.tensions,
            used=estimate.cables_used, excluded=estimate.excluded_cables)
        return self._marker_messages.fill(self._drawing.at(estimate.pose, colours),
                                          estimate.stamp_ns, self._frame_rate.ready())

    def _report_faults(self, estimate: Estimate) -> None:
        """Warn of excluded and suspected cables; log a persistent fault once, as an error."""
        cable_names = self.estimator.robot.cable_names
        excluded = tuple(cable_names[i] for i in estimate.excluded_cables)
        for index in estimate.excluded_cables:
            self._window.excluded[cable_names[index]] += 1
        if excluded:
            sizes = ", ".join(f"{cable_names[i]} by {estimate.residuals[i] * 1e3:+.2f} mm"
                              for i in estimate.excluded_cables)
            self._warn(("excluded", excluded),
                       f"fault isolation excluded {', '.join(excluded)}: its length disagrees "
                       f"with the other {int(estimate.cables_used.sum())} cables ({sizes})")
        if estimate.suspected_cables:
            pair = " or ".join(cable_names[i] for i in estimate.suspected_cables)
            self._window.suspected = pair
            self._warn(("suspected", pair),
                       f"cable lengths disagree beyond their noise: {pair} is faulty, and the "
                       "geometry at this pose cannot tell which (both kept)")
        if estimate.fault_held and excluded != self._held:
            self._held = excluded
            self.get_logger().error(
                f"persistent cable fault: {', '.join(excluded)} excluded for "
                f"{self.estimator.settings.fault_hold_s:g} s or longer; check the winch and "
                "encoder")
        elif not excluded and self._held:
            self.get_logger().info(f"{', '.join(self._held)} agrees with the other cables "
                                   "again")
            self._held = ()
        self._window.held = self._held

    def _warn(self, key: Any, text: str) -> None:
        """Log ``text`` as a warning unless a line of ``key`` went out in the last 5 s."""
        held = self._throttle.admit(key)
        if held is not None:
            more = f" ({held} more since the last one)" if held else ""
            self.get_logger().warning(text + more)

    def publish_diagnostics(self) -> None:
        """Publish the status of the window since the previous call and start a new one."""
        now = time.monotonic()
        counts = self.estimator.counts + self._undecodable
        status = status_message(self._window, counts, now - self._window_start,
                                hardware_id=self.get_fully_qualified_name())
        self._window = SolveStatistics()
        self._window.held = self._held
        self._window_start = now
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self.diagnostics_publisher.publish(array)


def main(args: Optional[list] = None) -> int:
    """Run the node until Ctrl-C; exit code 0 on a clean stop, 1 on bad parameters."""
    configure_transport(os.environ)
    return run_node(lambda: FkNode(own_executor=True), NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
