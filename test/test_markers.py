"""
RViz markers and TF: the geometry against the robot model, the messages, the nodes' outputs.

The core geometry (cdpr_dq.model.markers) is checked against independent constructions: attachment
points by 4×4 homogeneous matrices, cable lengths of the drawn segments against the model's
lengths, the platform box against the anchors in the platform frame.  Then the MarkerArray
conversion, and fk_node and sim_node publishing markers to a second node.
"""

import importlib.util
import time

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped, TransformStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.model import markers
from cdpr_dq.estimation.estimator import CableStateEstimator, EstimatorSettings
from cdpr_dq.nodes import conversions
from cdpr_dq.nodes.fk_node import FkNode
from cdpr_dq.nodes.markers import MarkerMessages
from cdpr_dq.nodes.sim_node import SimNode
from cdpr_dq.nodes.throttle import RateLimit
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot

LAB = CableRobot.from_yaml(config_path('lab_frame.yaml'))
COGIRO = CableRobot.from_yaml(config_path('cogiro.yaml'))
GEOMETRY = yaml.safe_load(config_path('lab_frame.yaml').read_text())['/**']['ros__parameters']
STAMP0 = 1_700_000_000_000_000_000
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
POSE = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.1, -0.05, 0.2),
                                      np.array([0.2, -0.1, 1.2]))
HAS_TF2 = importlib.util.find_spec('tf2_ros') is not None


def _pose(draw_angles, draw_position, centre):
    return dq.from_quaternion_translation(dq.quaternion_from_rpy(*draw_angles),
                                          centre + np.asarray(draw_position))


angles = st.tuples(*[st.floats(-0.5, 0.5)] * 3)
offsets = st.tuples(*[st.floats(-0.5, 0.5)] * 3)


@settings(max_examples=50)
@given(robot=st.sampled_from([LAB, COGIRO]), rpy=angles, offset=offsets)
def test_cable_segments_are_the_models_cables(robot, rpy, offset):
    centre = (robot.workspace_min + robot.workspace_max) / 2
    pose = _pose(rpy, offset, centre)
    geometry = markers.RobotDrawing(robot).at(pose, markers.cable_colours(robot.n))
    matrix = dq.to_matrix(pose)
    anchors = np.hstack([robot.platform_anchors, np.ones((robot.n, 1))]) @ matrix.T
    np.testing.assert_allclose(geometry.cable_ends, anchors[:, :3], atol=1e-12)
    np.testing.assert_allclose(geometry.cable_starts, robot.exit_points(pose), atol=0)
    drawn = np.linalg.norm(geometry.cable_ends - geometry.cable_starts, axis=1)
    # The straight part of each cable: from its point anchor, or tangent to its pulley of
    # centre c = a + r u (u from the swivel axis towards the anchor), |p − c|² − r².
    radii = robot.pulley_radii if robot.pulley_radii is not None else np.zeros(robot.n)
    axes = robot.pulley_axes if robot.pulley_axes is not None \
        else np.tile([0, 0, 1.0], (robot.n, 1))
    w = geometry.cable_ends - robot.frame_anchors
    across = w - np.einsum('ni,ni->n', w, axes)[:, None] * axes
    centres = robot.frame_anchors + radii[:, None] * across / np.linalg.norm(
        across, axis=1, keepdims=True)
    free = np.sqrt(np.sum((geometry.cable_ends - centres) ** 2, axis=1) - radii ** 2)
    np.testing.assert_allclose(drawn, free, atol=1e-12)


@settings(max_examples=30)
@given(robot=st.sampled_from([LAB, COGIRO]), rpy=angles, offset=offsets)
def test_platform_box_spans_the_platform_anchors(robot, rpy, offset):
    centre = (robot.workspace_min + robot.workspace_max) / 2
    pose = _pose(rpy, offset, centre)
    drawing = markers.RobotDrawing(robot)
    geometry = drawing.at(pose, markers.cable_colours(robot.n))
    q, _ = dq.to_quaternion_translation(pose)
    assert min(np.abs(geometry.platform_orientation - q).max(),
               np.abs(geometry.platform_orientation + q).max()) < 1e-12
    rotation = dq.rotation_matrix_from_quaternion(geometry.platform_orientation)
    # The attachment points in box coordinates: inside, and touching every face.
    local = (geometry.cable_ends - geometry.platform_centre) @ rotation
    half = drawing.box_size / 2
    assert np.all(np.abs(local) <= half + 1e-12)
    np.testing.assert_allclose(local.max(axis=0), half, atol=1e-12)
    np.testing.assert_allclose(local.min(axis=0), -half, atol=1e-12)


def test_flat_platform_gets_a_thin_box():
    # The lower anchors moved half-way in and up to the upper ones' plane, z = 0.
    anchors = LAB.platform_anchors * np.where(LAB.platform_anchors[:, 2:] < 0, 0.5, 1.0)
    anchors[:, 2] = 0.0
    flat = CableRobot.from_parameters({**LAB.to_parameters(),
                                       'platform_anchors': anchors.ravel().tolist()})
    centre, size = markers.platform_box(flat)
    np.testing.assert_allclose(size, [0.3, 0.3, markers.MIN_THICKNESS])
    np.testing.assert_allclose(centre, 0.0, atol=1e-15)


def test_ramp_runs_through_its_stops_and_clips():
    stops = markers.TENSION_COLOURS
    colours = markers.ramp(np.array([-5.0, 0.0, 5.0, 10.0, 2.5, 20.0]), 0.0, 10.0, stops)
    np.testing.assert_allclose(colours[[0, 1]], stops[[0, 0]])
    np.testing.assert_allclose(colours[2], stops[1])
    np.testing.assert_allclose(colours[[3, 5]], stops[[2, 2]])
    np.testing.assert_allclose(colours[4], (stops[0] + stops[1]) / 2)
    np.testing.assert_allclose(markers.ramp(np.array([1.0]), 3.0, 3.0, stops), stops[[2]])


def test_cable_colours_by_tension_residual_use_and_exclusion():
    residuals = np.array([0.0, 0.0015, 0.003, -0.01, 0.0, 0.0])
    by_residual = markers.cable_colours(6, residuals, 0.003)
    np.testing.assert_allclose(by_residual[:, :3], markers.RESIDUAL_COLOURS[[0, 1, 2, 2, 0, 0]])
    np.testing.assert_allclose(by_residual[:, 3], 1.0)
    tensions = np.array([0.0, 50.0, 100.0, 100.0, 25.0, 0.0])
    by_tension = markers.cable_colours(6, residuals, 0.003, tensions)
    np.testing.assert_allclose(by_tension[[0, 1, 2], :3], markers.TENSION_COLOURS)
    np.testing.assert_allclose(by_tension[4, :3], (markers.TENSION_COLOURS[0]
                                                   + markers.TENSION_COLOURS[1]) / 2)
    used = np.array([True, False, True, True, True, True])
    marked = markers.cable_colours(6, residuals, 0.003, used=used, excluded=(3,), alpha=0.4)
    np.testing.assert_allclose(marked[1, :3], markers.UNUSED)
    np.testing.assert_allclose(marked[3, :3], markers.EXCLUDED)
    np.testing.assert_allclose(marked[0, :3], markers.RESIDUAL_COLOURS[0])
    np.testing.assert_allclose(marked[:, 3], 0.4)
    np.testing.assert_allclose(markers.cable_colours(2)[:, :3], [markers.NEUTRAL] * 2)


def _by_namespace(array: MarkerArray) -> dict:
    found = {}
    for item in array.markers:
        found.setdefault(item.ns, []).append(item)
    return found


def _xyz(points) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in points])


@pytest.mark.parametrize('excluded', [(2,), (0, 7)])
def test_marker_array_carries_the_core_geometry(excluded):
    colours = markers.cable_colours(LAB.n, excluded=excluded)
    drawing = markers.RobotDrawing(LAB)
    messages = MarkerMessages(drawing, LAB.cable_names, 'world', 'true_', 0.5)
    # Refilled: the second pose and colours must replace the first everywhere.
    messages.fill(drawing.at(dq.IDENTITY, markers.cable_colours(LAB.n)), STAMP0)
    geometry = drawing.at(POSE, colours)
    array = messages.fill(geometry, STAMP0 + 5)
    parts = _by_namespace(array)
    assert sorted(parts) == ['true_cable_names', 'true_cables', 'true_frame_anchors',
                             'true_platform']
    for item in array.markers:
        assert item.header.frame_id == 'world' and item.action == Marker.ADD
    for item in parts['true_cables'] + parts['true_platform']:
        assert conversions.stamp_to_ns(item.header.stamp) == STAMP0 + 5
    (cables,) = parts['true_cables']
    assert cables.type == Marker.LINE_LIST and cables.scale.x == drawing.line_width
    points = _xyz(cables.points)
    np.testing.assert_allclose(points[0::2], geometry.cable_starts)
    np.testing.assert_allclose(points[1::2], geometry.cable_ends)
    vertex_colours = np.array([[c.r, c.g, c.b, c.a] for c in cables.colors])
    np.testing.assert_allclose(vertex_colours[0::2], colours, rtol=1e-6)
    np.testing.assert_allclose(vertex_colours[1::2], colours, rtol=1e-6)
    (platform,) = parts['true_platform']
    assert platform.type == Marker.CUBE
    np.testing.assert_allclose(_xyz([platform.pose.position]), [geometry.platform_centre])
    o = platform.pose.orientation
    np.testing.assert_allclose([o.w, o.x, o.y, o.z], geometry.platform_orientation)
    np.testing.assert_allclose(_xyz([platform.scale]), [drawing.box_size])
    assert abs(platform.color.a - 0.4) < 1e-6
    (anchors,) = parts['true_frame_anchors']
    np.testing.assert_allclose(_xyz(anchors.points), LAB.frame_anchors)
    labels = parts['true_cable_names']
    assert [label.text for label in labels] == list(LAB.cable_names)
    assert [label.id for label in labels] == list(range(LAB.n))
    np.testing.assert_allclose(_xyz([label.pose.position for label in labels]),
                               LAB.frame_anchors)
    red = [k for k, c in enumerate(cables.colors[0::2]) if (c.r, c.g, c.b) == (1.0, 0.0, 0.0)]
    assert red == list(excluded)


def test_rate_limit_keeps_the_rate_and_restarts_after_a_pause():
    now = [0.0]
    limit = RateLimit(10.0, clock=lambda: now[0])
    fired = []
    for step in range(1000):  # 1 s of 1 kHz messages
        now[0] = step * 1e-3
        fired.append(limit.ready())
    assert sum(fired) == 10
    now[0] = 5.0
    assert limit.ready() and not limit.ready()


def test_transform_is_the_estimated_pose():
    estimate = CableStateEstimator(LAB, EstimatorSettings()).process(
        LAB.cable_names, LAB.lengths(POSE), stamp_ns=STAMP0)
    message = TransformStamped()
    message.header.frame_id, message.child_frame_id = 'world', 'platform'
    assert conversions.fill_transform_stamped(
        message, estimate.stamp_ns, estimate.position, estimate.orientation) is message
    assert message.header.frame_id == 'world' and message.child_frame_id == 'platform'
    assert conversions.stamp_to_ns(message.header.stamp) == STAMP0
    t, r = message.transform.translation, message.transform.rotation
    matrix = np.eye(4)
    matrix[:3, :3] = dq.rotation_matrix_from_quaternion([r.w, r.x, r.y, r.z])
    matrix[:3, 3] = [t.x, t.y, t.z]
    np.testing.assert_allclose(matrix, dq.to_matrix(POSE), atol=1e-9)


class Harness:
    """A node under test and a tester node that records markers and feeds cable_states."""

    def __init__(self, context, node):
        self.node = node
        self.tester = Node('markers_tester', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.executor.add_node(self.tester)
        self.markers, self.poses = [], []
        self.tester.create_subscription(MarkerArray, 'markers', self.markers.append, RELIABLE)
        self.tester.create_subscription(PoseStamped, 'pose', self.poses.append, RELIABLE)
        self.publisher = self.tester.create_publisher(JointState, 'cable_states', RELIABLE)

    def spin_until(self, condition, timeout=10.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, 'timed out waiting'
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.tester.destroy_node()


def _fk_harness(context, **parameters):
    values = {**GEOMETRY, 'input_reliable': True, **parameters}
    node = FkNode(context=context, parameter_overrides=[
        Parameter(name, value=value) for name, value in values.items()])
    harness = Harness(context, node)
    harness.spin_until(lambda: harness.publisher.get_subscription_count() > 0
                       and node.marker_publisher.get_subscription_count() > 0)
    return harness


def test_fk_node_markers_show_the_estimate(ros_context):
    harness = _fk_harness(ros_context, markers_rate_hz=1000.0)
    try:
        lengths = LAB.lengths(POSE)
        with_nan = lengths.copy()
        with_nan[2] = np.nan
        tensions = np.linspace(20.0, 90.0, LAB.n)
        order = np.arange(LAB.n)[::-1]
        for k, (values, efforts, names) in enumerate((
                (lengths, (), LAB.cable_names),
                (with_nan, (), LAB.cable_names),
                (lengths[order], tensions[order], [LAB.cable_names[i] for i in order]))):
            # The markers' rate limit is in wall-clock time (1 ms here): a message handled
            # sooner after the last markers gets none, by design, and the loopback round
            # trip of one executor can be shorter than that.
            time.sleep(0.002)
            harness.publisher.publish(conversions.joint_state(
                names, values, (), efforts, stamp_ns=STAMP0 + k * 1_000_000))
            harness.spin_until(lambda: len(harness.markers) > k)
        exact, degraded, loaded = (_by_namespace(array) for array in harness.markers)
    finally:
        harness.close()
    (cables,) = exact['cables']
    points = _xyz(cables.points)
    np.testing.assert_allclose(points[1::2], LAB.attachment_points(POSE), atol=1e-9)
    np.testing.assert_allclose(points[0::2], LAB.frame_anchors, atol=0)
    colours = np.array([[c.r, c.g, c.b] for c in cables.colors])
    np.testing.assert_allclose(colours, [markers.RESIDUAL_COLOURS[0]] * 16, atol=1e-6)
    (cables,) = degraded['cables']
    colours = np.array([[c.r, c.g, c.b] for c in cables.colors[0::2]])
    np.testing.assert_allclose(colours[2], markers.UNUSED, rtol=1e-6)
    np.testing.assert_allclose(np.delete(colours, 2, axis=0),
                               [markers.RESIDUAL_COLOURS[0]] * 7, atol=1e-3)
    (cables,) = loaded['cables']
    colours = np.array([[c.r, c.g, c.b] for c in cables.colors[0::2]])
    np.testing.assert_allclose(colours, markers.ramp(tensions, 0.0, 90.0,
                                                     markers.TENSION_COLOURS), rtol=1e-6)


def test_fk_node_draws_the_cable_fault_isolation_excluded_in_red(ros_context):
    harness = _fk_harness(ros_context, markers_rate_hz=1000.0, cable_length_stddev=1e-4)
    try:
        faulty = LAB.lengths(POSE)
        faulty[2] += 0.02
        harness.publisher.publish(conversions.joint_state(LAB.cable_names, faulty,
                                                          stamp_ns=STAMP0))
        harness.spin_until(lambda: len(harness.markers) > 0)
        harness.spin_until(lambda: len(harness.poses) > 0)
    finally:
        harness.close()
    assert harness.node.estimator.counts['fault_isolations'] == 1
    (cables,) = _by_namespace(harness.markers[0])['cables']
    colours = np.array([[c.r, c.g, c.b] for c in cables.colors[0::2]])
    np.testing.assert_allclose(colours[2], markers.EXCLUDED, rtol=1e-6)
    assert not np.allclose(np.delete(colours, 2, axis=0), markers.EXCLUDED)
    # The excluded cable is still drawn where the model puts it, at the pose of the others.
    points = _xyz(cables.points)
    np.testing.assert_allclose(points[1::2], LAB.attachment_points(POSE), atol=1e-6)


def test_fk_node_markers_are_rate_limited_and_can_be_turned_off(ros_context):
    harness = _fk_harness(ros_context, markers_rate_hz=0.5)
    try:
        for k in range(20):
            harness.publisher.publish(conversions.joint_state(
                LAB.cable_names, LAB.lengths(POSE), stamp_ns=STAMP0 + k * 1_000_000))
        harness.spin_until(lambda: len(harness.poses) == 20)
        harness.spin_until(lambda: harness.markers)
        time.sleep(0.1)
        harness.executor.spin_once(timeout_sec=0.05)
        assert len(harness.markers) == 1
    finally:
        harness.close()
    node = FkNode(context=ros_context, parameter_overrides=[
        Parameter(name, value=value) for name, value in
        {**GEOMETRY, 'publish_markers': False}.items()])
    try:
        assert node.marker_publisher is None
        assert 'markers' not in dict(node.get_topic_names_and_types())
    finally:
        node.destroy_node()


def test_sim_node_markers_show_the_truth(ros_context):
    node = SimNode(context=ros_context, parameter_overrides=[
        Parameter(name, value=value) for name, value in {**GEOMETRY, 'rate': 50.0}.items()])
    harness = Harness(ros_context, node)
    try:
        harness.spin_until(lambda: len(harness.markers) >= 2)
        truth = node.simulation.pose
        first, parts = _by_namespace(harness.markers[0]), _by_namespace(harness.markers[-1])
    finally:
        harness.close()
    # The frame's markers come with the first message, then once a second.
    assert sorted(first) == ['true_cable_names', 'true_cables', 'true_frame_anchors',
                             'true_platform']
    assert sorted(parts) == ['true_cables', 'true_platform']
    (cables,) = parts['true_cables']
    np.testing.assert_allclose(_xyz(cables.points)[1::2], LAB.attachment_points(truth),
                               atol=1e-9)
    assert all(abs(c.a - 0.4) < 1e-6 for c in cables.colors)


@pytest.mark.skipif(HAS_TF2, reason='tf2_ros is importable: TF is on')
def test_without_tf2_the_node_says_once_at_start_up_that_tf_is_off(ros_context, capfd):
    capfd.readouterr()
    node = FkNode(context=ros_context, parameter_overrides=[
        Parameter(name, value=value) for name, value in GEOMETRY.items()])
    try:
        assert node.tf_broadcaster is None
        log = capfd.readouterr().err
        assert log.count('publish_tf: TF is off: tf2_ros cannot be imported') == 1
    finally:
        node.destroy_node()
    node = FkNode(context=ros_context, parameter_overrides=[
        Parameter(name, value=value) for name, value in
        {**GEOMETRY, 'publish_tf': False}.items()])
    node.destroy_node()
    assert 'TF is off' not in capfd.readouterr().err


@pytest.mark.skipif(not HAS_TF2, reason='tf2_ros is not importable (not on PyPI; it comes '
                    'with a ROS 2 install): the broadcast cannot be tested here')
def test_tf_broadcast_carries_the_pose(ros_context):
    from tf2_msgs.msg import TFMessage
    harness = _fk_harness(ros_context)
    transforms = []
    harness.tester.create_subscription(TFMessage, '/tf', transforms.append, RELIABLE)
    try:
        harness.spin_until(lambda: harness.node.tf_broadcaster is not None and any(
            harness.tester.get_publishers_info_by_topic('/tf')))
        time.sleep(0.2)
        harness.publisher.publish(conversions.joint_state(
            LAB.cable_names, LAB.lengths(POSE), stamp_ns=STAMP0))
        harness.spin_until(lambda: transforms)
    finally:
        harness.close()
    (transform,) = transforms[0].transforms
    assert transform.header.frame_id == 'world' and transform.child_frame_id == 'platform'
    t = transform.transform.translation
    np.testing.assert_allclose([t.x, t.y, t.z], dq.translation(POSE), atol=1e-9)


def test_frame_markers_are_included_only_when_asked():
    drawing = markers.RobotDrawing(LAB)
    messages = MarkerMessages(drawing, LAB.cable_names, 'world')
    geometry = drawing.at(POSE, markers.cable_colours(LAB.n))
    moving = messages.fill(geometry, STAMP0, frame=False)
    assert sorted(_by_namespace(moving)) == ['cables', 'platform']
    everything = messages.fill(geometry, STAMP0, frame=True)
    assert sorted(_by_namespace(everything)) == ['cable_names', 'cables', 'frame_anchors',
                                                 'platform']
