"""
End-to-end tests of fk_node: a second node publishes cable_states and checks every output.

Both nodes spin in one executor on a private rclpy context; test/conftest.py gives this test
session its own ROS_DOMAIN_ID (set at import, before rclpy loads) and keeps DDS on loopback.
Truths are independent of the node: lengths by inverse kinematics of known poses, length rates
by central differences along a known constant twist, the wrench by a direct force balance.
"""

import signal
import subprocess
import time
from collections import defaultdict

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.estimator import (CableStateEstimator, Drop, DropReason, Estimate,
                                          EstimatorSettings)
from cdpr_dq.nodes import fk_node
from cdpr_dq.nodes.conversions import joint_state, stamp_to_ns
from cdpr_dq.nodes.diagnostics import SolveStatistics, left_out_cables, level_and_message
from cdpr_dq.nodes.fk_node import (TRANSPORT_DEFAULT, TRANSPORT_VARIABLE, FkNode,
                                   configure_transport)
from cdpr_dq.nodes.params import ROBOT_PARAMETERS, ParameterError
from cdpr_dq.nodes.throttle import KeyedThrottle
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot

LAB = config_path("lab_frame.yaml")
ROBOT = CableRobot.from_yaml(LAB)
NAMES = ROBOT.cable_names
GEOMETRY = yaml.safe_load(LAB.read_text())["/**"]["ros__parameters"]
STAMP0 = 1_700_000_000_000_000_000
RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
W_TRUE, V_TRUE = np.array([0.1, -0.2, 0.3]), np.array([0.2, 0.1, -0.15])
OUTPUTS = {"pose": (PoseStamped, "pose_publisher"), "twist": (TwistStamped, "twist_publisher"),
           "odom": (Odometry, "odom_publisher"), "wrench": (WrenchStamped, "wrench_publisher")}
"""fk_node's outputs the harness reads: topic → (message type, FkNode attribute of its
publisher)."""
READABLE = {**OUTPUTS, "/diagnostics": (DiagnosticArray, "diagnostics_publisher"),
            "markers": (MarkerArray, "marker_publisher")}
"""What :meth:`Harness.read` can read: the outputs and diagnostics always, markers when a
test asks."""
START = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.1, -0.05, 0.2),
                                       np.array([0.2, -0.1, 1.2]))


def _truth(t: float) -> np.ndarray:
    return dq.multiply(START, dq.exp(t * dq.twist_from_velocities(W_TRUE, V_TRUE)))


def _rates(t: float, h: float = 1e-6) -> np.ndarray:
    return (ROBOT.lengths(_truth(t + h)) - ROBOT.lengths(_truth(t - h))) / (2 * h)


def _overrides(**changes) -> list:
    values = {**GEOMETRY, "input_reliable": True, **changes}
    return [Parameter(name, value=value) for name, value in values.items() if value is not None]


class Harness:
    """fk_node plus a tester node that publishes cable_states and records every output."""

    def __init__(self, ros_context, **parameters):
        self.fk = FkNode(context=ros_context, parameter_overrides=_overrides(**parameters))
        self.tester = Node("fk_node_tester", context=ros_context)
        self.executor = SingleThreadedExecutor(context=ros_context)
        self.executor.add_node(self.fk)
        self.executor.add_node(self.tester)
        self.received = defaultdict(list)
        for topic in (*OUTPUTS, "/diagnostics"):
            self.read(topic)
        self.publisher = self.tester.create_publisher(JointState, "cable_states", RELIABLE)
        self.spin_until(lambda: self.publisher.get_subscription_count() > 0
                        and self.fk.diagnostics_publisher.get_subscription_count() > 0)

    def read(self, topic):
        """Subscribe the tester to ``topic`` and spin until fk_node's publisher sees it."""
        kind, publisher = READABLE[topic]
        self.tester.create_subscription(
            kind, topic, lambda message: self.received[topic].append(message), RELIABLE)
        self.spin_until(lambda: getattr(self.fk, publisher).get_subscription_count() > 0)

    def spin_until(self, condition, timeout=10.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "timed out waiting"
            self.executor.spin_once(timeout_sec=0.02)

    def send(self, *args, **kwargs):
        """Publish one JointState and spin until fk_node has processed it."""
        count = self.fk.messages_received
        self.publisher.publish(joint_state(*args, **kwargs))
        self.spin_until(lambda: self.fk.messages_received > count)

    def diagnostics(self):
        """Return the values of the next diagnostics status as a dict, with level/message."""
        count = len(self.received["/diagnostics"])
        self.spin_until(lambda: len(self.received["/diagnostics"]) > count, timeout=5.0)
        status = self.received["/diagnostics"][-1].status[0]
        return status, {item.key: item.value for item in status.values}

    def close(self):
        self.executor.shutdown()
        self.fk.destroy_node()
        self.tester.destroy_node()


@pytest.fixture
def harness(ros_context, request):
    parameters = getattr(request, "param", {})
    instance = Harness(ros_context, **parameters)
    yield instance
    instance.close()


def _assert_pose(message, pose):
    q, t = dq.to_quaternion_translation(pose)
    p = message.position
    np.testing.assert_allclose([p.x, p.y, p.z], t, atol=1e-9)
    o = message.orientation
    got = np.array([o.w, o.x, o.y, o.z])
    assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9


def _vector(v):
    return np.array([v.x, v.y, v.z])


def _force_balance(pose, tensions):
    q, t = dq.to_quaternion_translation(pose)
    rotation = dq.rotation_matrix_from_quaternion(q)
    pull = ROBOT.frame_anchors - (t + ROBOT.platform_anchors @ rotation.T)
    pull /= np.linalg.norm(pull, axis=1, keepdims=True)
    body = (tensions[:, None] * pull) @ rotation
    return body.sum(axis=0), np.cross(ROBOT.platform_anchors, body).sum(axis=0)


def test_outputs_with_velocities_and_efforts_match_truth(harness):
    order = np.array([5, 2, 7, 0, 3, 6, 1, 4])
    names = [NAMES[i] for i in order] + ["unrelated_joint"]
    tensions = np.linspace(30.0, 100.0, 8)
    reference = CableStateEstimator(ROBOT, EstimatorSettings())
    for k in range(4):
        t = 0.01 * k
        stamp = STAMP0 + k * 10_000_000
        fields = (names, list(ROBOT.lengths(_truth(t))[order]) + [0.5],
                  list(_rates(t)[order]) + [0.0], list(tensions[order]) + [0.0])
        harness.send(*fields, stamp_ns=stamp)
        expected = reference.process(*fields, stamp_ns=stamp)
    harness.spin_until(lambda: all(len(harness.received[topic]) == 4
                                   for topic in ("pose", "twist", "odom", "wrench")))
    for k in range(4):
        pose = _truth(0.01 * k)
        stamp = STAMP0 + k * 10_000_000
        message = harness.received["pose"][k]
        assert message.header.frame_id == "world"
        assert stamp_to_ns(message.header.stamp) == stamp
        _assert_pose(message.pose, pose)
        twist = harness.received["twist"][k]
        assert twist.header.frame_id == "platform"
        np.testing.assert_allclose(_vector(twist.twist.angular), W_TRUE, atol=1e-6)
        np.testing.assert_allclose(_vector(twist.twist.linear), V_TRUE, atol=1e-6)
        wrench = harness.received["wrench"][k]
        assert wrench.header.frame_id == "platform"
        force, torque = _force_balance(pose, tensions)
        np.testing.assert_allclose(_vector(wrench.wrench.force), force, atol=1e-9)
        np.testing.assert_allclose(_vector(wrench.wrench.torque), torque, atol=1e-9)
    odom = harness.received["odom"][-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("world", "platform")
    _assert_pose(odom.pose.pose, _truth(0.03))
    np.testing.assert_allclose(_vector(odom.twist.twist.linear), V_TRUE, atol=1e-6)
    np.testing.assert_allclose(np.reshape(odom.pose.covariance, (6, 6)),
                               expected.pose_covariance, rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.reshape(odom.twist.covariance, (6, 6)),
                               expected.twist_covariance, rtol=1e-12, atol=0)
    assert np.all(np.linalg.eigvalsh(np.reshape(odom.pose.covariance, (6, 6))) > 0)


def test_twist_from_poses_without_velocities_and_no_wrench(harness):
    for k in range(3):
        harness.send(NAMES[::-1], ROBOT.lengths(_truth(0.002 * k))[::-1],
                     stamp_ns=STAMP0 + k * 2_000_000)
    harness.spin_until(lambda: len(harness.received["pose"]) == 3
                       and len(harness.received["odom"]) == 3
                       and len(harness.received["twist"]) == 2)
    for message in harness.received["twist"]:
        np.testing.assert_allclose(_vector(message.twist.angular), W_TRUE, atol=1e-6)
        np.testing.assert_allclose(_vector(message.twist.linear), V_TRUE, atol=1e-6)
    first_odom = harness.received["odom"][0]
    assert first_odom.twist.covariance[0] > 1e3
    assert harness.received["wrench"] == []


@pytest.mark.parametrize("harness", [{"markers_rate_hz": 1000.0}], indirect=True)
def test_markers_are_built_only_while_a_subscription_reads_them(harness, monkeypatch):
    """No reader of markers (RViz closed): none built; a reader gets them from then on."""
    built = []
    markers = harness.fk.markers
    monkeypatch.setattr(harness.fk, "markers",
                        lambda estimate: built.append(estimate.stamp_ns) or markers(estimate))
    for k in range(3):
        harness.send(NAMES, ROBOT.lengths(_truth(0.001 * k)), stamp_ns=STAMP0 + k * 1_000_000)
    harness.spin_until(lambda: len(harness.received["pose"]) == 3)
    assert built == []
    harness.read("markers")
    time.sleep(0.002)  # the markers' rate limit, 1 ms
    harness.send(NAMES, ROBOT.lengths(_truth(0.003)), stamp_ns=STAMP0 + 3_000_000)
    harness.spin_until(lambda: harness.received["markers"])
    assert built == [STAMP0 + 3_000_000]
    cables = next(marker for marker in harness.received["markers"][0].markers
                  if marker.ns == "cables")
    assert stamp_to_ns(cables.header.stamp) == STAMP0 + 3_000_000


def test_queued_messages_are_all_processed_in_order(harness):
    """A burst published while fk_node is not spinning is drained in one go, in order."""
    for k in range(20):
        harness.publisher.publish(joint_state(NAMES, ROBOT.lengths(_truth(0.001 * k)),
                                              stamp_ns=STAMP0 + k * 1_000_000))
    harness.spin_until(lambda: len(harness.received["pose"]) == 20)
    stamps = [stamp_to_ns(message.header.stamp) for message in harness.received["pose"]]
    assert stamps == [STAMP0 + k * 1_000_000 for k in range(20)]
    _assert_pose(harness.received["pose"][-1].pose, _truth(0.019))


def test_bad_inputs_are_counted_in_diagnostics(harness):
    lengths = ROBOT.lengths(START)
    stamp = STAMP0
    harness.send(NAMES, lengths, stamp_ns=stamp)
    harness.send(NAMES, lengths[:7], stamp_ns=stamp + 1)
    harness.send(list(NAMES[:7]) + [NAMES[0]], lengths, stamp_ns=stamp + 2)
    for k, bad in enumerate((np.nan, np.inf, -1.0, 0.0)):
        degraded = lengths.copy()
        degraded[k] = bad
        harness.send(NAMES, degraded, stamp_ns=stamp + 10 + k)
    too_few = lengths.copy()
    too_few[:3] = np.nan
    harness.send(NAMES, too_few, stamp_ns=stamp + 20)
    harness.send(NAMES, lengths + np.array([0.06, -0.06, 0.06, -0.06, 0, 0, 0, 0]),
                 stamp_ns=stamp + 30)
    harness.send(NAMES, lengths, stamp_ns=stamp + 40)
    harness.send(NAMES, lengths, stamp_ns=stamp + 40)
    harness.send(NAMES, lengths, stamp_ns=stamp - 1000)
    harness.send(NAMES, lengths, stamp_ns=0)
    status, values = harness.diagnostics()
    assert values["dropped_length_mismatch"] == "1"
    assert values["dropped_duplicate_names"] == "1"
    assert values["invalid_lengths"] == str(4 + 3)
    assert values["degraded_solves"] == "4"
    assert values["dropped_too_few_cables"] == "1"
    assert values["dropped_residual_too_high"] == "1"
    assert values["zero_stamps"] == "1"
    assert values["dropped_duplicate_stamp"] == "1"
    assert values["stamp_backwards"] == "1"
    assert values["dropped_total"] == "5"
    assert int(values["cold_starts"]) >= 2
    harness.spin_until(lambda: len(harness.received["pose"]) == 8)
    poses = harness.received["pose"]
    assert [stamp_to_ns(p.header.stamp) - stamp for p in poses[:7]] == [
        0, 10, 11, 12, 13, 40, -1000]
    zero_stamped = stamp_to_ns(poses[7].header.stamp)
    assert abs(zero_stamped - time.time_ns()) < 60e9
    status, values = harness.diagnostics()
    assert status.level == status.WARN and "no input" in status.message


def test_run_time_parameter_changes(harness):
    harness.send(NAMES, ROBOT.lengths(START), stamp_ns=STAMP0)
    results = harness.fk.set_parameters([Parameter("residual_threshold", value=1e-6)])
    assert results[0].successful
    noisy = ROBOT.lengths(START) + np.array([1e-4, -1e-4] * 4)
    harness.send(NAMES, noisy, stamp_ns=STAMP0 + 1)
    assert harness.fk.estimator.counts[DropReason.RESIDUAL_TOO_HIGH] == 1
    harness.fk.set_parameters([Parameter("max_iterations", value=1)])
    far = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.3, 0.2, -0.4),
                                         np.array([-0.8, 0.5, 0.9]))
    harness.send(NAMES, ROBOT.lengths(far), stamp_ns=STAMP0 + 2)
    assert harness.fk.estimator.counts[DropReason.SOLVER_FAILED] == 1
    harness.fk.set_parameters([Parameter("max_iterations", value=30),
                               Parameter("residual_threshold", value=0.01)])
    harness.send(NAMES, ROBOT.lengths(far), stamp_ns=STAMP0 + 3)
    harness.spin_until(lambda: len(harness.received["pose"]) == 2)
    _assert_pose(harness.received["pose"][-1].pose, far)
    for name, value in (("tolerance", -1.0), ("twist_source", "guess"),
                        ("max_iterations", 0), ("cable_length_stddev", float("nan"))):
        result = harness.fk.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and name in result.reason
    result = harness.fk.set_parameters([Parameter("characteristic_length", value=2.0)])[0]
    assert not result.successful and "read-only" in result.reason
    assert harness.fk.get_parameter("tolerance").value == 1e-10


@pytest.mark.parametrize("changes,name", [
    ({"cable_names": None}, "cable_names"),
    ({"frame_anchors": [0.0] * 5}, "frame_anchors"),
    ({"cable_names": ["a", "b", "c", "d", "e"]}, "cable_names"),
    ({"tolerance": -1.0}, "tolerance"),
    ({"max_iterations": "many"}, "max_iterations"),
    ({"twist_source": "guess"}, "twist_source"),
    ({"initial_pose": [0.0, 0.0, 1.0]}, "initial_pose"),
    ({"cable_velocity_stddev": 0.0}, "cable_velocity_stddev"),
])
def test_bad_parameters_stop_start_up_naming_the_parameter(ros_context, changes, name):
    with pytest.raises(ParameterError, match=name):
        FkNode(context=ros_context, parameter_overrides=_overrides(**changes))


def test_initial_pose_parameter_avoids_a_cold_start(ros_context):
    t, q = [0.2, -0.1, 1.2], [0.0, 0.0, 0.0, 1.0]
    node = FkNode(context=ros_context, parameter_overrides=_overrides(initial_pose=t + q))
    try:
        pose = dq.from_quaternion_translation(np.array([1.0, 0, 0, 0]), np.array(t))
        result = node.estimator.process(NAMES, ROBOT.lengths(pose), stamp_ns=STAMP0)
        assert not result.cold_start
    finally:
        node.destroy_node()


def _estimate(degraded=False):
    estimator = CableStateEstimator(ROBOT, EstimatorSettings())
    lengths = ROBOT.lengths(START)
    if degraded:
        lengths[0] = np.nan
    result = estimator.process(NAMES, lengths, stamp_ns=STAMP0)
    assert isinstance(result, Estimate)
    return result


def test_diagnostics_levels():
    window = SolveStatistics()
    assert level_and_message(window, 1.0)[0] == DiagnosticStatus.WARN
    window.add(Drop(DropReason.TOO_FEW_CABLES, STAMP0, ""))
    level, message = level_and_message(window, 1.0)
    assert level == DiagnosticStatus.ERROR and "too_few_cables" in message
    window.add(_estimate())
    level, message = level_and_message(window, 1.0)
    assert level == DiagnosticStatus.WARN and "1 too_few_cables" in message
    window = SolveStatistics()
    window.add(_estimate())
    assert level_and_message(window, 1.0)[0] == DiagnosticStatus.OK
    window.add(_estimate(degraded=True), "left out c1 (length nan)")
    level, message = level_and_message(window, 1.0)
    assert level == DiagnosticStatus.WARN
    assert message == "1 degraded solves (left out c1 (length nan))"


def test_fk_node_yaml_holds_the_lab_robot():
    document = yaml.safe_load(config_path("fk_node.yaml").read_text())
    parameters = document["cdpr_fk"]["ros__parameters"]
    for spec in ROBOT_PARAMETERS:
        assert parameters.get(spec.name) == GEOMETRY.get(spec.name), spec.name


@pytest.mark.parametrize("spin_wait, signum", [("0.0", signal.SIGINT), ("0.002", signal.SIGINT),
                                               ("0.002", signal.SIGTERM)],
                         ids=["SIGINT", "SIGINT-polling", "SIGTERM-polling"])
def test_process_runs_and_stops_cleanly_on_a_signal(ros_context, repo_root, subprocess_env,
                                                    python_executable, spin_wait, signum):
    """
    As its own process (own wait set; with spin_wait_s > 0 polling too) it publishes.

    The signal comes while messages stream in, so it may land inside a callback that is
    publishing on a context the signal has just shut down: still exit code 0, no traceback.
    """
    process = subprocess.Popen(
        [python_executable, "-m", "cdpr_dq.nodes.fk_node", "--ros-args", "--params-file",
         str(repo_root / "config" / "lab_frame.yaml"), "-p", f"spin_wait_s:={spin_wait}"],
        cwd=repo_root, env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    tester = Node("fk_process_tester", context=ros_context)
    poses = []
    tester.create_subscription(PoseStamped, "pose", poses.append, RELIABLE)
    publisher = tester.create_publisher(JointState, "cable_states", RELIABLE)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(tester)
    try:
        deadline = time.monotonic() + 30.0
        k = 0
        while not poses:
            assert time.monotonic() < deadline, "no pose from the fk_node process"
            assert process.poll() is None, process.communicate()[0]
            publisher.publish(joint_state(NAMES, ROBOT.lengths(START), stamp_ns=STAMP0 + k))
            k += 1
            executor.spin_once(timeout_sec=0.1)
        _assert_pose(poses[0].pose, START)
        for j in range(200):
            publisher.publish(joint_state(NAMES, ROBOT.lengths(START), stamp_ns=STAMP0 + k + j))
        process.send_signal(signum)
        output, _ = process.communicate(timeout=20)
        assert process.returncode == 0, output
        assert "Traceback" not in output
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
        executor.shutdown()
        tester.destroy_node()


def test_undecodable_bytes_are_dropped_and_big_endian_cdr_is_decoded(harness, capfd):
    """
    fk_node takes its input serialized and decodes it itself (conversions.joint_state_fields_of).

    Bytes that are no JointState are dropped, counted (``dropped_undecodable``) and warned
    about once per throttle window; big-endian CDR, which its fast decoder refuses, goes
    through rclpy's deserialization and gives the same pose as little-endian.
    """
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    kinds = store.types
    lengths = ROBOT.lengths(START)
    capfd.readouterr()
    for garbage in (b"\x00\x01\x00\x00" + b"\xff" * 20, b"\x00\x01\x00\x00\x07"):
        count = harness.fk.messages_received
        harness.publisher.publish(garbage)
        harness.spin_until(lambda: harness.fk.messages_received > count)
    message = kinds["sensor_msgs/msg/JointState"](
        header=kinds["std_msgs/msg/Header"](
            stamp=kinds["builtin_interfaces/msg/Time"](sec=STAMP0 // 10**9, nanosec=5),
            frame_id="base"),
        name=list(NAMES), position=np.asarray(lengths), velocity=np.zeros(0),
        effort=np.zeros(0))
    big = bytes(store.serialize_cdr(message, "sensor_msgs/msg/JointState", little_endian=False))
    assert big[:2] == b"\x00\x00"
    count = harness.fk.messages_received
    harness.publisher.publish(big)
    harness.spin_until(lambda: harness.fk.messages_received > count)
    harness.spin_until(lambda: len(harness.received["pose"]) == 1)
    pose = harness.received["pose"][0]
    assert stamp_to_ns(pose.header.stamp) == STAMP0 // 10**9 * 10**9 + 5
    _assert_pose(pose.pose, START)
    status, values = harness.diagnostics()
    assert values["dropped_undecodable"] == "2" and values["dropped_total"] == "2"
    assert "undecodable" in status.message
    log = capfd.readouterr().err
    assert log.count("cable_states dropped (undecodable): not a serialized sensor_msgs/"
                     "JointState") == 1


class _FakeClock:
    """time.monotonic that moves on by ``step`` s at every reading."""

    def __init__(self, step):
        self.now, self.step = 0.0, step

    def monotonic(self):
        self.now += self.step
        return self.now


class _FakeHandle:
    """A subscription handle: ``queued`` messages, then None (or messages forever)."""

    def __init__(self, queued=0, endless=False):
        self.queued, self.endless, self.taken = queued, endless, 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def take_message(self, message_type, raw):
        assert raw, "the subscription's raw flag was not passed on"
        assert self.taken < 100_000, "the take loop never gave the executor back"
        if self.endless or self.taken < self.queued:
            self.taken += 1
            return (self.taken,)
        return None


class _FakeWaitSet:
    """Records every wait's timeout; ``ready`` says whether the subscription woke it."""

    def __init__(self, ready):
        self.ready, self.timeouts_ns = ready, []

    def clear_entities(self):
        pass

    def add_subscription(self, handle):
        self.handle = handle

    def wait(self, timeout_ns):
        assert len(self.timeouts_ns) < 100_000, "the take loop never gave the executor back"
        self.timeouts_ns.append(timeout_ns)

    def get_ready_entities(self, kind):
        return [self.handle] if self.ready else []


@pytest.mark.parametrize("poll_s", [0.0, 0.002, fk_node.FAST_WINDOW_S])
@pytest.mark.parametrize("case", ["silent", "endless_burst", "spurious_wake_ups"])
def test_take_queued_waits_boundedly_and_returns_within_its_window(monkeypatch, poll_s, case):
    """
    Issue 15 item 11: the custom take loop never blocks (a first SIGINT once went unseen).

    rclpy's signal handler wakes the executor's wait set, not this one, so every wait here
    must be short (0 < timeout <= FAST_WAIT_S; rcl waits forever on a negative one) and the
    loop must give the executor back within FAST_WINDOW_S whatever the subscription does:
    nothing queued, an endless burst, or wake-ups with nothing to take. A fake clock makes
    the window a count of readings, not a timing.
    """
    step = 1e-4
    clock = _FakeClock(step)
    monkeypatch.setattr(fk_node, "time", clock)
    handle = _FakeHandle(queued=3, endless=case == "endless_burst")
    wait_set = _FakeWaitSet(ready=case == "spurious_wake_ups")
    subscription = type("Subscription", (), {"handle": handle, "raw": True})()
    handled = []
    fk_node.take_queued(subscription, JointState, handled.append, wait_set, _FakeHandle(),
                        poll_s)
    assert handled == list(range(1, len(handled) + 1)) and len(handled) >= 3
    assert all(0 < timeout <= fk_node.FAST_WAIT_S * 1e9 for timeout in wait_set.timeouts_ns)
    # Returned once the window is spent (a few clock readings per pass).
    assert clock.now <= fk_node.FAST_WINDOW_S + 10 * step
    if case == "silent":
        assert len(wait_set.timeouts_ns) <= 1
    # Sharing an executor (no wait set) it only takes what is queued.
    clock.now, handle.taken, handled[:] = 0.0, 0, []
    fk_node.take_queued(subscription, JointState, handled.append, None, _FakeHandle(), poll_s)
    assert clock.now <= fk_node.FAST_WINDOW_S + 10 * step
    if case != "endless_burst":
        assert handled == [1, 2, 3]


def test_process_with_bad_parameter_exits_non_zero(repo_root, subprocess_env,
                                                   python_executable):
    completed = subprocess.run(
        [python_executable, "-m", "cdpr_dq.nodes.fk_node", "--ros-args", "--params-file",
         str(repo_root / "config" / "lab_frame.yaml"), "-p", "tolerance:=-1.0"],
        cwd=repo_root, env=subprocess_env, capture_output=True, text=True, timeout=60)
    assert completed.returncode != 0
    assert "tolerance" in completed.stderr + completed.stdout
    assert "Traceback" not in completed.stderr + completed.stdout


def test_bench_node_runs_end_to_end(monkeypatch, subprocess_env, ros_domain_id):
    """`cdpr-dq bench node` with tiny durations: every figure present and consistent."""
    import argparse
    from cdpr_dq.bench import node as bench_node
    monkeypatch.setenv("PYTHONPATH", subprocess_env["PYTHONPATH"])
    parser = argparse.ArgumentParser()
    bench_node.add_arguments(parser)
    results = bench_node.run(parser.parse_args(
        ["--duration", "0.5", "--step-duration", "0.3", "--max-rate", "1000",
         "--domain-id", str(ros_domain_id)]))
    assert results["domain_id"] == ros_domain_id
    phase = results["latency"]
    assert phase["published"] == 500
    assert phase["received"] + phase["lost"] == phase["published"]
    assert 0.0 < phase["node_cpu_percent"]
    assert len(results["rate_steps"]) == 1
    # Where a step's messages went: fk_node's own count, which the echo node does not have.
    step = results["rate_steps"][0]
    assert step["received"] + step["lost"] == step["published"]
    assert 0 < step["received"] <= step["node_received"] <= step["published"]
    assert "node_received" not in results["echo_baseline"]["rate_steps"][0]
    echo = results["echo_baseline"]["latency"]
    assert echo["published"] == 500
    assert echo["received"] + echo["lost"] == echo["published"]
    assert 0.0 < echo["node_cpu_us_per_message"]
    assert len(results["echo_baseline"]["rate_steps"]) == 1
    assert results["stream"]["stream_messages_per_s"] > 0
    cost = results["estimator_in_process"]
    for path in ("", "serialized_"):
        assert 0 < cost[f"{path}median_us"] <= cost[f"{path}p99_us"]
        assert 0 < cost[f"{path}paced_cpu_median_us"]
    beside = results["with_listener"]
    assert beside["published"] == 500
    assert beside["received"] + beside["lost"] == beside["published"]
    heard = beside["listener_received"]
    assert 0 < heard["pose"] <= 500 and 0 < heard["twist"] <= 500 and 0 < heard["odom"] <= 500
    assert beside["listener_lost_pose"] == 500 - heard["pose"]
    echo_heard = results["echo_baseline"]["with_listener"]["listener_received"]
    assert echo_heard["pose"] > 0 and echo_heard["twist"] == echo_heard["odom"] == 0
    # Issue 10's targets, as ratios to the echo node of the same run.
    assert results["vs_echo"]["node_cpu"] == \
        phase["node_cpu_us_per_message"] / echo["node_cpu_us_per_message"]
    assert results["vs_echo"]["latency_p99"] == phase["latency_p99_ms"] / echo["latency_p99_ms"]
    assert results["vs_echo"]["node_cpu_beside_listener"] == \
        beside["node_cpu_us_per_message"] / \
        results["echo_baseline"]["with_listener"]["node_cpu_us_per_message"]
    targets = results["targets"]
    assert targets["node_cpu_vs_echo"]["measured"] == results["vs_echo"]["node_cpu"]
    assert targets["node_cpu_vs_echo"]["pass"] == (results["vs_echo"]["node_cpu"] <= 1.3)
    assert targets["lost_at_rate"]["pass"] == (phase["lost"] == 0)
    assert targets["lost_beside_listener"]["measured"] == beside["lost"]
    assert targets["max_lossless_rate_hz"]["pass"] is False  # steps stop at --max-rate 1000


def test_configure_transport_only_without_user_configuration():
    """The node's Fast DDS transport setting never overrides one the user gave."""
    environ = {}
    assert configure_transport(environ)
    assert environ == {TRANSPORT_VARIABLE: TRANSPORT_DEFAULT}
    for user in ({TRANSPORT_VARIABLE: "UDPv4"}, {"FASTDDS_DEFAULT_PROFILES_FILE": "/x.xml"},
                 {"FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"},
                 {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        environ = dict(user)
        assert not configure_transport(environ)
        assert environ == user


def test_each_drop_reason_and_degraded_solves_warn_on_their_own_throttle(harness, capfd):
    lengths = ROBOT.lengths(START)
    capfd.readouterr()
    harness.send(NAMES, lengths[:7], stamp_ns=STAMP0)
    harness.send(list(NAMES[:7]) + [NAMES[0]], lengths, stamp_ns=STAMP0 + 1)
    harness.send(NAMES, lengths[:7], stamp_ns=STAMP0 + 2)
    degraded = lengths.copy()
    degraded[2] = np.nan
    harness.send(NAMES, degraded, stamp_ns=STAMP0 + 3)
    harness.send(NAMES[1:], lengths[1:], stamp_ns=STAMP0 + 4)
    harness.send(NAMES[1:], lengths[1:], stamp_ns=STAMP0 + 5)
    harness.send(NAMES, lengths[:7], stamp_ns=STAMP0 + 6)
    log = capfd.readouterr().err
    assert log.count("dropped (length_mismatch)") == 1
    assert log.count("dropped (duplicate_names): duplicate cable names: c1") == 1
    assert log.count("solved with 7 of 8 cables") == 1
    assert "solved with 7 of 8 cables: left out c3 (length nan)" in log


def test_keyed_throttle_holds_each_key_apart():
    now = [0.0]
    throttle = KeyedThrottle(5.0, clock=lambda: now[0])
    assert throttle.admit("a") == 0
    assert throttle.admit("b") == 0
    now[0] = 4.9
    assert throttle.admit("a") is None and throttle.admit("a") is None
    assert throttle.admit("b") is None
    now[0] = 5.0
    assert throttle.admit("a") == 2
    assert throttle.admit("a") is None
    assert throttle.admit("b") == 1
    now[0] = 20.0
    assert throttle.admit("b") == 0


def test_left_out_cables_says_which_and_why():
    used = np.array([True, False, False, True, False, True])
    line = left_out_cables(("a", "b", "c", "d", "e", "f"), ("f", "a", "b", "c", "d"),
                           [1.0, 1.0, float("inf"), -0.5, 1.0], used, excluded=(5,))
    assert line == ("left out b (length inf), c (length -0.5 m, not positive), "
                    "e (not in the message), f (excluded by fault isolation)")


@pytest.mark.parametrize("harness", [{"cable_length_stddev": 1e-4, "fault_hold_s": 0.002}],
                         indirect=True)
def test_a_faulty_cable_is_excluded_reported_and_held_as_an_error(harness, capfd):
    capfd.readouterr()
    for k in range(5):
        lengths = ROBOT.lengths(_truth(k * 1e-3))
        lengths[2] += 0.02
        harness.send(NAMES, lengths, stamp_ns=STAMP0 + k * 1_000_000)
    harness.spin_until(lambda: len(harness.received["pose"]) == 5)
    for k, message in enumerate(harness.received["pose"]):
        _, position = dq.to_quaternion_translation(_truth(k * 1e-3))
        np.testing.assert_allclose(_vector(message.pose.position), position, atol=1e-6)
    status, values = harness.diagnostics()
    assert values["excluded_cables"] == "c3: 5" and values["fault_isolations"] == "5"
    assert values["persistent_fault"] == "c3"
    assert status.level == DiagnosticStatus.ERROR and "persistent fault on c3" in status.message
    log = capfd.readouterr().err
    assert log.count("fault isolation excluded c3") == 1 and "by -20.00 mm" in log
    assert log.count("persistent cable fault: c3 excluded") == 1
    harness.send(NAMES, ROBOT.lengths(_truth(0.01)), stamp_ns=STAMP0 + 10_000_000)
    status, values = harness.diagnostics()
    assert values["persistent_fault"] == "" and status.level != DiagnosticStatus.ERROR
    assert "c3 agrees with the other cables again" in capfd.readouterr().err


def test_bench_startup_times_a_warm_start(monkeypatch, subprocess_env, ros_domain_id):
    """`cdpr-dq bench startup`: a started fk_node is timed to its first pose, in order."""
    import argparse
    from cdpr_dq.bench import startup
    monkeypatch.setenv("PYTHONPATH", subprocess_env["PYTHONPATH"])
    parser = argparse.ArgumentParser()
    startup.add_arguments(parser)
    results = startup.run(parser.parse_args(["--runs", "1", "--cold-runs", "0",
                                             "--domain-id", str(ros_domain_id)]))
    assert results["domain_id"] == ros_domain_id
    assert results["cold_cache"] == {"runs": []}
    (run,) = results["warm_cache"]["runs"]
    # The node logs its kernels' time while it is being built, before it is subscribed.
    assert 0.0 <= run["kernels_s"] < run["subscribed_s"] <= run["first_pose_s"]
    assert results["import_s"] > 0.0


def test_benches_run_on_their_own_domain_and_refuse_a_used_one(ros_context, ros_domain_id):
    """A bench never shares a domain with another user of cable_states or pose."""
    import os
    import rclpy
    from rclpy.context import Context
    from cdpr_dq.bench.isolation import bench_domain, check_domain_free, child_env
    from cdpr_dq.cli.errors import CliError
    assert bench_domain(None) == os.getpid() % 100 + 1 != 0
    assert bench_domain(0) == 0 and bench_domain(101) == 101
    for bad in (-1, 102, 233):
        with pytest.raises(CliError, match="--domain-id: expected 0-101"):
            bench_domain(bad)
    assert child_env(7)["ROS_DOMAIN_ID"] == "7"
    checker = Context()
    rclpy.init(args=[], context=checker, domain_id=ros_domain_id)
    try:
        check_domain_free(checker, ros_domain_id)
        # A robot's fk_node on the domain, in another participant (found by discovery).
        robot = Node("robot_fk_node", context=ros_context)
        robot.create_subscription(JointState, "cable_states", lambda message: None, RELIABLE)
        robot.create_publisher(PoseStamped, "pose", RELIABLE)
        with pytest.raises(CliError, match=rf"ROS_DOMAIN_ID {ros_domain_id} is in use: "
                           r"cable_states \(0 publishers, 1 subscriptions\), "
                           r"pose \(1 publishers, 0 subscriptions\)"):
            check_domain_free(checker, ros_domain_id)
        robot.destroy_node()
    finally:
        rclpy.try_shutdown(context=checker)
