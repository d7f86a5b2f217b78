"""The waypoint YAML file format: loading, validation and the errors it gives."""

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat
from cdpr_dq.motion import waypoints as wp
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.trajectory import Trajectory, check_cable_lengths


def write(tmp_path, document):
    path = tmp_path / 'waypoints.yaml'
    path.write_text(document if isinstance(document, str) else yaml.safe_dump(document))
    return str(path)


def entry(time, position=(0.0, 0.0, 1.0), orientation=None):
    item = {'time': time, 'position': list(position)}
    if orientation is not None:
        item['orientation'] = orientation
    return item


def test_file_round_trip(tmp_path):
    path = write(tmp_path, """
frame_id: map
waypoints:
  - time: 0.0
    position: [0.0, 0.0, 1.0]
  - time: 1.5
    position: [1.0, 2.0, 3.0]
    orientation: {x: 0.0, y: 0.0, z: 2.0, w: 2.0}
  - time: 3
    position: [1, 2, 3]
    orientation: {yaw: 90}
  - time: 4.0
    position: [0.5, 0.0, 1.0]
    orientation: {roll: 30.0, pitch: -20.0, yaw: 45.0}
""")
    loaded = wp.load(path)
    assert loaded.frame_id == 'map' and len(loaded) == 4
    np.testing.assert_allclose(loaded.times, [0.0, 1.5, 3.0, 4.0])
    np.testing.assert_allclose(loaded.positions[1], [1.0, 2.0, 3.0])
    half = np.sqrt(0.5)
    np.testing.assert_allclose(loaded.quaternions[0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(loaded.quaternions[1], [half, 0.0, 0.0, half])
    np.testing.assert_allclose(loaded.quaternions[2], [half, 0.0, 0.0, half])
    # Degrees, R = Rz(yaw) Ry(pitch) Rx(roll), compared as rotation matrices.
    roll, pitch, yaw = np.radians([30.0, -20.0, 45.0])
    c, s = np.cos, np.sin
    rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    np.testing.assert_allclose(dualquat.rotation_matrix_from_quaternion(loaded.quaternions[3]),
                               rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(dualquat.translation(loaded.poses), loaded.positions, atol=1e-12)


@pytest.mark.parametrize('document,index,key,message', [
    ({'waypoints': [entry(0.0)]}, None, 'waypoints', 'at least 2 waypoints'),
    ({'waypoints': []}, None, 'waypoints', 'at least 2 waypoints'),
    ({'waypoints': [entry(0.0), entry(1.0), entry(1.0)]}, 2, 'time', 'strictly increase'),
    ({'waypoints': [entry(0.0), entry(-1.0)]}, 1, 'time', 'strictly increase'),
    ({'waypoints': [entry(0.0), entry(float('nan'))]}, 1, 'time', 'not finite'),
    ({'waypoints': [entry(0.0), entry(1.0, (0.0, float('nan'), 1.0))]}, 1, 'position',
     'not finite'),
    ({'waypoints': [entry(0.0), entry(1.0, orientation={'x': 0, 'y': 0, 'z': 0, 'w': 0})]}, 1,
     'orientation', 'zero'),
    ({'waypoints': [entry(0.0, orientation={'x': 0, 'y': 0, 'z': float('nan'), 'w': 1}),
                    entry(1.0)]}, 0, 'orientation', 'not finite'),
    ({'waypoints': [entry(0.0), entry(1.0, orientation={'x': 0, 'y': 0, 'q': 0, 'w': 1})]}, 1,
     'orientation.q', 'unknown orientation key'),
    ({'waypoints': [entry(0.0), entry(1.0, orientation={'x': 0, 'y': 0, 'w': 1})]}, 1,
     'orientation.z', 'missing quaternion component'),
    ({'waypoints': [entry(0.0), entry(1.0, orientation={'x': 0, 'yaw': 10})]}, 1,
     'orientation.x', 'cannot mix'),
    ({'waypoints': [entry(0.0), entry(1.0, orientation={'yaw': 'north'})]}, 1,
     'orientation.yaw', 'expected a number'),
    ({'waypoints': [entry(0.0), entry(1.0, orientation=[0, 0, 0, 1])]}, 1, 'orientation',
     'expected a mapping'),
    ({'waypoints': [entry(0.0), {'time': 1.0}]}, 1, 'position', 'missing'),
    ({'waypoints': [entry(0.0), {'position': [0, 0, 0]}]}, 1, 'time', 'missing'),
    ({'waypoints': [entry(0.0), entry(True)]}, 1, 'time', 'expected a number'),
    ({'waypoints': [entry(0.0), entry(1.0, (0.0, 1.0))]}, 1, 'position', r'expected \[x, y, z\]'),
    ({'waypoints': [entry(0.0), dict(entry(1.0), speed=2.0)]}, 1, 'speed', 'unknown key'),
    ({'waypoints': [entry(0.0), 'somewhere']}, 1, None, 'expected a mapping'),
    ({'waypoints': [entry(0.0), entry(1.0)], 'mode': 'screw'}, None, 'mode', 'unknown key'),
    ({'waypoints': {'a': 1}}, None, 'waypoints', 'expected a list'),
    ({'frame_id': 3, 'waypoints': [entry(0.0), entry(1.0)]}, None, 'frame_id', 'non-empty'),
    ([1, 2], None, None, 'expected a mapping'),
    ({'waypoints': [entry(0.0), entry(1e300)]}, 1, 'time', 'beyond the sane magnitude 1e[+]06 s'),
    ({'waypoints': [entry(0.0), entry(1e-300), entry(2e-300)]}, 1, 'time',
     'not at least 1e-06 s after'),
    ({'waypoints': [entry(0.0), entry(1.0, (0.0, 1e200, 1.0))]}, 1, 'position',
     'beyond the sane magnitude 10000 m'),
    ({'waypoints': [entry(0.0), entry(10 ** 400)]}, 1, 'time', 'not finite'),
    ({'waypoints': [entry(0.0), entry(1.0, (0.0, -10 ** 400, 1.0))]}, 1, 'position',
     'not finite'),
])
@pytest.mark.filterwarnings('error')
def test_bad_files_name_the_waypoint_and_key(tmp_path, document, index, key, message):
    path = write(tmp_path, document)
    with pytest.raises(wp.WaypointError, match=message) as caught:
        wp.load(path)
    assert (caught.value.index, caught.value.key) == (index, key)
    text = str(caught.value)
    assert path in text
    if index is not None:
        assert text.startswith(f'waypoint {index}: ' + (f'{key}: ' if key else ''))


def test_unreadable_and_invalid_yaml_files(tmp_path):
    with pytest.raises(wp.WaypointError, match='cannot read'):
        wp.load(str(tmp_path / 'missing.yaml'))
    with pytest.raises(wp.WaypointError, match='invalid YAML'):
        wp.load(write(tmp_path, 'waypoints: [\n'))
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'waypoints:\n  - time: \x00\xff\xfe\x80\n')
    with pytest.raises(wp.WaypointError, match='not UTF-8') as caught:
        wp.load(str(binary))
    assert str(binary) in str(caught.value)


@pytest.mark.filterwarnings('error')
@pytest.mark.parametrize('scale', [1e155, 1e300])
def test_extreme_quaternions_normalize_by_scaling_first(tmp_path, scale):
    half = np.sqrt(0.5)
    path = write(tmp_path, {'waypoints': [
        entry(0.0, orientation={'x': 0, 'y': 0, 'z': scale, 'w': scale}),
        entry(1.0, orientation={'x': scale, 'y': 0, 'z': 0, 'w': 0})]})
    loaded = wp.load(path)
    np.testing.assert_allclose(loaded.quaternions, [[half, 0, 0, half], [0, 1, 0, 0]],
                               atol=1e-15)
    with pytest.raises(wp.WaypointError, match='zero'):
        wp.make_waypoints([0, 1], [[1, 0, 0, 0], [1e-10, 0, 0, 0]], np.zeros((2, 3)))


def test_more_than_max_waypoints_are_refused_before_parsing(tmp_path):
    entries = [entry(float(k)) for k in range(5)] + ['not parsed']
    with pytest.raises(wp.WaypointError, match='6 waypoints exceed max_waypoints 5'):
        wp.load(write(tmp_path, {'waypoints': entries}), max_waypoints=5)
    assert len(wp.parse({'waypoints': entries[:5]}, max_waypoints=5)) == 5


def test_error_messages_quote_a_bounded_part_of_the_value():
    for document in ({'waypoints': [entry(0.0), entry('t' * 10_000_000)]},
                     {'waypoints': [entry(0.0), {'time': 1.0, 'position': ['p'] * 10 ** 6}]},
                     {'waypoints': [entry(0.0), dict(entry(1.0), **{'k' * 10 ** 7: 1})]},
                     {'waypoints': [entry(0.0), entry(1.0, orientation='o' * 10 ** 7)]}):
        with pytest.raises(wp.WaypointError) as caught:
            wp.parse(document)
        assert len(str(caught.value)) < 200


@settings(max_examples=20)
@given(seed=st.integers(0, 2 ** 32 - 1), count=st.integers(2, 8))
def test_from_poses_inverts_poses(seed, count):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.1, 1.0, count))
    original = wp.make_waypoints(times, rng.normal(size=(count, 4)), rng.normal(size=(count, 3)))
    again = wp.from_poses(times, 3.0 * original.poses, frame_id='odom')
    np.testing.assert_allclose(again.quaternions, original.quaternions, atol=1e-12)
    np.testing.assert_allclose(again.positions, original.positions, atol=1e-12)
    assert again.frame_id == 'odom'
    np.testing.assert_allclose(np.linalg.norm(original.quaternions, axis=1), 1.0)


def test_array_validation():
    with pytest.raises(wp.WaypointError, match='shape'):
        wp.make_waypoints([0.0, 1.0], np.ones((3, 4)), np.zeros((2, 3)))
    with pytest.raises(wp.WaypointError, match='waypoint 1: pose: rotation part is zero'):
        wp.from_poses([0.0, 1.0], [dualquat.IDENTITY, np.zeros(8)])
    with pytest.raises(wp.WaypointError, match='waypoint 0: pose: is not finite'):
        wp.from_poses([0.0, 1.0], [np.full(8, np.nan), dualquat.IDENTITY])


def test_starting_from_puts_the_current_pose_first():
    current = dualquat.from_quaternion_translation([0.0, 1.0, 0.0, 0.0], [1.0, 2.0, 3.0])
    later = wp.make_waypoints([1.0, 2.0], [[1, 0, 0, 0]] * 2, [[0, 0, 1], [0, 0, 2]])
    moved = wp.starting_from(later, current)
    np.testing.assert_allclose(moved.times, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(moved.poses[0], current, atol=1e-15)
    at_zero = wp.make_waypoints([0.0, 2.0], [[1, 0, 0, 0]] * 2, [[0, 0, 1], [0, 0, 2]])
    replaced = wp.starting_from(at_zero, current)
    np.testing.assert_allclose(replaced.times, [0.0, 2.0])
    np.testing.assert_allclose(replaced.poses[0], current, atol=1e-15)
    np.testing.assert_allclose(replaced.positions[1], [0, 0, 2])


def test_demo_file_stays_inside_the_lab_workspace(config_dir):
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    demo = wp.load(str(config_dir / 'waypoints' / 'demo.yaml'))
    trajectory = Trajectory(demo)
    poses = trajectory.pose(trajectory.sample_times(2001))
    assert np.all(robot.in_workspace(poses))
    check_cable_lengths(robot, trajectory, min_length=0.1)
