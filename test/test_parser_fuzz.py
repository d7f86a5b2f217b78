"""
Seeded fuzz of the robot-file and waypoint parsers: only the project's own errors come out.

Random YAML structures (nested lists and mappings, the parsers' own keys mixed with others),
every scalar type, huge and tiny numbers, integers beyond any float, NaN and infinities, and
raw bytes that are not UTF-8 go through ``CableRobot.from_yaml``, ``waypoints.load`` and
``waypoints.make_waypoints``.  Each must return a valid result or raise RobotConfigError /
WaypointError (TrajectoryError for a trajectory), without a numpy RuntimeWarning.  Derandomized
(the same examples every run) and bounded to a few seconds.
"""

import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, HealthCheck, settings, strategies as st

from cdpr_dq.motion import waypoints as wp
from cdpr_dq.model.robot import (CableRobot, OPTIONAL_KEYS, RobotConfigError,
                                 UnknownParameterWarning)
from cdpr_dq.motion.trajectory import TrajectoryError, TrajectoryRunner

FUZZ = settings(max_examples=150, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
ROBOT_KEYS = ['cable_names', 'frame_anchors', 'platform_anchors'] + [k.name for k in OPTIONAL_KEYS]
WAYPOINT_KEYS = list(wp.FILE_KEYS + wp.WAYPOINT_KEYS + wp.QUATERNION_KEYS + wp.EULER_KEYS)
EXTREMES = [0.0, -0.0, 1e-320, 1e-170, 1e-9, 1.0, 1e4, 1e155, 1e200, 1e300, 1.7e308,
            math.inf, -math.inf, math.nan, 10 ** 400, -(10 ** 400), 2 ** 63, True]

numbers = st.one_of(st.sampled_from(EXTREMES), st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(-10 ** 30, 10 ** 30), st.floats(-10.0, 10.0))
scalars = st.one_of(numbers, st.none(), st.booleans(), st.text(max_size=8),
                    st.sampled_from(['', '1e300', 'x' * 100, '\x00', 'nan']))


def structures(keys):
    """Random YAML values whose mappings mostly use ``keys``."""
    key = st.one_of(st.sampled_from(keys), st.text(max_size=6), st.integers(-3, 3))
    return st.recursive(scalars, lambda children: st.one_of(
        st.lists(children, max_size=10), st.dictionaries(key, children, max_size=6)),
        max_leaves=40)


def good_robot():
    return {'cable_names': [f'c{i}' for i in range(6)],
            'frame_anchors': [float(v) for v in np.arange(18) * 0.7 % 5
                              + np.repeat(np.arange(6), 3)],
            'platform_anchors': [0.1 * ((k * 7) % 5) + 0.02 * k for k in range(18)]}


@st.composite
def robot_files(draw):
    """Bytes of a robot file: a damaged good one, a random document, or random bytes."""
    kind = draw(st.sampled_from(['damaged', 'random', 'bytes']))
    if kind == 'bytes':
        return draw(st.binary(max_size=200))
    if kind == 'random':
        document = draw(structures(ROBOT_KEYS + ['/**', 'ros__parameters']))
    else:
        parameters = good_robot()
        for key in draw(st.lists(st.sampled_from(ROBOT_KEYS + ['workspace_mins']), max_size=4)):
            parameters[key] = draw(st.one_of(structures(ROBOT_KEYS), st.lists(numbers,
                                                                              max_size=20)))
        document = {'/**': {'ros__parameters': parameters}}
    return dump(document)


@st.composite
def waypoint_files(draw):
    """Bytes of a waypoint file: damaged good waypoints, a random document or random bytes."""
    kind = draw(st.sampled_from(['damaged', 'random', 'bytes']))
    if kind == 'bytes':
        return draw(st.binary(max_size=200))
    if kind == 'random':
        return dump(draw(structures(WAYPOINT_KEYS)))
    entries = [{'time': float(k), 'position': [0.1 * k, 0.0, 1.0],
                'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}} for k in range(3)]
    for _ in range(draw(st.integers(1, 4))):
        entry = entries[draw(st.integers(0, 2))]
        key = draw(st.sampled_from(['time', 'position', 'orientation']))
        if key == 'time':
            entry['time'] = draw(numbers)
        elif key == 'position':
            entry['position'][draw(st.integers(0, 2))] = draw(numbers)
        else:
            entry['orientation'][draw(st.sampled_from(wp.QUATERNION_KEYS))] = draw(numbers)
    return dump({'waypoints': entries})


def dump(document):
    """Return ``document`` as YAML bytes (big integers and odd floats written as YAML does)."""
    return yaml.safe_dump(document, allow_unicode=True).encode('utf-8')


@pytest.fixture(scope='module')
def scratch():
    with tempfile.TemporaryDirectory() as directory:
        yield Path(directory) / 'fuzzed.yaml'


@FUZZ
@given(data=robot_files())
def test_robot_files_give_a_robot_or_a_robot_config_error(scratch, data):
    scratch.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        warnings.simplefilter('ignore', UnknownParameterWarning)
        try:
            robot = CableRobot.from_yaml(scratch)
        except RobotConfigError as error:
            assert len(str(error)) < 300 + len(str(scratch))
            return
    assert all(np.all(np.isfinite(value)) for value in
               (robot.frame_anchors, robot.platform_anchors, robot.length_offsets))
    try:
        CableRobot.from_yaml(scratch, strict=True)
    except RobotConfigError as error:  # what only warned before
        assert error.problem == 'unknown parameter (no cdpr_dq node reads it)'


@FUZZ
@given(data=waypoint_files())
def test_waypoint_files_give_waypoints_or_a_waypoint_error(scratch, data):
    scratch.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        try:
            waypoints = wp.load(str(scratch))
        except wp.WaypointError as error:
            assert len(str(error)) < 300 + len(str(scratch))
            return
        assert np.all(np.isfinite(waypoints.times)) and np.all(np.diff(waypoints.times) > 0)
        np.testing.assert_allclose(np.linalg.norm(waypoints.quaternions, axis=1), 1.0)
        try:
            TrajectoryRunner().build(waypoints)
        except TrajectoryError:
            pass


@FUZZ
@given(count=st.integers(0, 4), values=st.lists(numbers, min_size=32, max_size=32))
def test_waypoint_arrays_give_waypoints_or_a_waypoint_error(count, values):
    values = [float(v) if not isinstance(v, bool) and abs(v) < 1e300 else v for v in values]
    times, rest = values[:count], values[count:]
    quaternions = [rest[4 * k:4 * k + 4] for k in range(count)]
    positions = [rest[16 + 3 * k:16 + 3 * k + 3] for k in range(count)]
    with warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        try:
            waypoints = wp.make_waypoints(times, quaternions, positions)
        except wp.WaypointError:
            return
    assert np.all(np.abs(waypoints.positions) <= 1e4)
    np.testing.assert_allclose(np.linalg.norm(waypoints.quaternions, axis=1), 1.0)
