"""
trajectory_node and hostile waypoints: too many, too large, malformed; setpoints never pause.

Uses the in-process harness of test_trajectory_node (the node plus a tester node in one
executor).  A trajectory is built on the node's builder thread while the executor thread
keeps publishing setpoints; the test that proves it holds the build until setpoints arrived.
"""

import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from test_trajectory_node import DEMO, expected_trajectory, Harness, multi_dof, path
from test_trajectory_node import assert_setpoints_follow, POSITIONS, QUATERNIONS, TIMES

from cdpr_dq.nodes import trajectory_node
from cdpr_dq.nodes.conversions import stamp_to_ns
from cdpr_dq.nodes.params import ParameterError
from cdpr_dq.nodes.trajectory_node import TrajectoryNode


@pytest.fixture
def harness(ros_context, request):
    instance = Harness(ros_context, **getattr(request, 'param', {}))
    yield instance
    instance.close()


def started(harness, message, publisher=None):
    """Send a trajectory that must be accepted; return its planned_path origin, ns."""
    _, planned = harness.planned_after(harness.send, publisher or harness.multi_dof, message)
    return stamp_to_ns(planned.header.stamp)


@pytest.mark.parametrize('harness', [{'max_waypoints': 5}], indirect=True)
def test_more_than_max_waypoints_are_refused_before_any_work(harness, monkeypatch):
    origin = started(harness, multi_dof())
    converted = []
    monkeypatch.setattr(trajectory_node, 'waypoints_from_multi_dof',
                        lambda message: converted.append(message))
    monkeypatch.setattr(trajectory_node, 'waypoints_from_path',
                        lambda message: converted.append(message))
    times, quaternions, positions = np.arange(6.0), [QUATERNIONS[0]] * 6, [POSITIONS[0]] * 6
    for publisher, message in ((harness.multi_dof, multi_dof(times, quaternions, positions)),
                               (harness.path, path(times, quaternions, positions))):
        harness.send(publisher, message)
        assert 'waypoints: 6 waypoints exceed max_waypoints 5' in harness.node.last_rejection
    assert converted == []
    assert_setpoints_follow(harness, expected_trajectory(), origin, count=3)


def test_setpoints_keep_flowing_while_a_large_trajectory_is_built(harness):
    started(harness, multi_dof())
    build = harness.node.runner.build
    flowed = []

    def held(waypoints):
        """Build only after 20 more setpoints came: impossible on the executor's thread."""
        before = harness.count('pose_setpoint')
        deadline = time.monotonic() + 20.0
        while harness.count('pose_setpoint') < before + 20 and time.monotonic() < deadline:
            time.sleep(0.005)
        flowed.append(harness.count('pose_setpoint') - before)
        return build(waypoints)

    harness.node.runner.build = held
    count = harness.node.max_waypoints
    assert count == 10_000
    times = np.linspace(0.0, 20.0, count)
    positions = np.column_stack([0.2 * np.sin(times), 0.1 * np.cos(times), 1.2 + 0.0 * times])
    origin = started(harness, multi_dof(times, [QUATERNIONS[0]] * count, positions))
    assert flowed[0] >= 20
    # The message carries whole nanoseconds: with waypoints 2 ms apart, rounding a time by
    # up to 0.5 ns moves the spline's velocity by up to 2.5e-7 of itself, so the expected
    # trajectory is built from the times as sent.
    carried = np.floor(times) + np.round((times - np.floor(times)) * 1e9) / 1e9
    assert_setpoints_follow(harness, expected_trajectory(carried, [QUATERNIONS[0]] * count,
                                                         positions), origin, count=2)


@pytest.mark.filterwarnings('error')
def test_huge_positions_are_rejected_and_huge_quaternions_normalize(harness):
    origin = started(harness, multi_dof())
    for far in (1e200, 2e4):
        positions = [POSITIONS[0], [0.0, far, 1.0], POSITIONS[2]]
        harness.send(harness.path, path(positions=positions))
        assert 'waypoint 1: position' in harness.node.last_rejection
        assert 'beyond the sane magnitude 10000 m' in harness.node.last_rejection
    assert_setpoints_follow(harness, expected_trajectory(), origin, count=3)
    scaled = [np.asarray(q) * 1e155 for q in QUATERNIONS]
    origin = started(harness, multi_dof(quaternions=scaled))
    assert_setpoints_follow(harness, expected_trajectory(), origin, count=3)


def test_malformed_and_unusable_messages_are_rejected(harness, capfd):
    origin = started(harness, multi_dof())
    raw = serialize_message(multi_dof())
    for data, reason in ((raw[:len(raw) - 30], 'malformed message'),
                         (raw[:10], 'message ends inside a length field')):
        harness.send(harness.multi_dof, data)
        assert reason in harness.node.last_rejection
    harness.send(harness.path, path(times=[0.0, 1.0, 2e9]))  # the latest stamp a Time holds
    assert 'waypoint 2: time: 2e+09 s is beyond the sane magnitude 1e+06 s' in \
        harness.node.last_rejection
    assert_setpoints_follow(harness, expected_trajectory(), origin, count=2)
    harness.node._started = None  # building succeeds, then the switch's follow-up fails
    harness.multi_dof.publish(multi_dof())
    logged = ''
    deadline = time.monotonic() + 10.0
    while 'building a trajectory failed' not in logged:
        assert time.monotonic() < deadline
        harness.spin_for(0.05)
        logged += capfd.readouterr().err
    assert "TypeError(\"'NoneType' object is not callable\")" in logged


@pytest.mark.parametrize('content, reason', [
    (b'waypoints:\n  - {time: 0, position: [0, 0, 1]}\n  - {time: \xff\xfe, position: [0]}\n',
     'not UTF-8 text'),
    (b'waypoints:\n  - {time: 0, position: [0, 0, 1]}\n'
     b'  - {time: 1.0e+300, position: [0, 0, 1]}\n',
     'waypoint 1: time: 1e+300 s is beyond the sane magnitude'),
])
def test_unusable_waypoints_file_stops_start_up_naming_it(ros_context, tmp_path, content, reason):
    bad = tmp_path / 'bad.yaml'
    bad.write_bytes(content)
    with pytest.raises(ParameterError) as caught:
        TrajectoryNode(context=ros_context,
                       parameter_overrides=[Parameter('waypoints_file', value=str(bad))])
    assert caught.value.name == 'waypoints_file' and reason in str(caught.value)
    with pytest.raises(ParameterError, match='6 waypoints exceed max_waypoints 5'):
        TrajectoryNode(context=ros_context, parameter_overrides=[
            Parameter('waypoints_file', value=DEMO), Parameter('max_waypoints', value=5)])


def test_a_path_is_counted_in_its_serialized_form_and_followed(harness):
    origin = started(harness, path(times=TIMES), harness.path)
    assert_setpoints_follow(harness, expected_trajectory(), origin, count=2)
