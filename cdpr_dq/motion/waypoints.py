"""
Waypoint lists for trajectories: the waypoint YAML file format, its loader and validation.

A waypoint list is a strictly increasing sequence of times t_0 < ... < t_n (s) with one pose
per time (paper §6).  Every source of waypoints (a YAML file, a ROS message converted by the
trajectory node, arrays in Python) goes through :func:`make_waypoints`, so one set of rules
decides what is accepted and every error names the waypoint index and the offending key.

File format (YAML)::

    frame_id: world                # optional, default "world"
    waypoints:                     # at least two
      - time: 0.0                  # s, strictly increasing
        position: [2.0, 1.5, 1.0]  # m, world frame
        orientation: {x: 0.0, y: 0.0, z: 0.0, w: 1.0}   # unit quaternion (normalized if not)
      - time: 4.0
        position: [2.5, 1.5, 1.2]
        orientation: {roll: 0.0, pitch: 0.0, yaw: 30.0} # degrees, R = Rz(yaw) Ry(pitch) Rx(roll)

``orientation`` may be left out (identity).  A quaternion needs all of x, y, z, w; of roll,
pitch, yaw the missing ones are zero; the two forms cannot be mixed.  Times lie within
±``MAX_TIME`` s and at least ``MIN_TIME_STEP`` s apart, positions within ±``MAX_DISTANCE`` m
(:mod:`cdpr_dq.model.inputs`).
"""

from dataclasses import dataclass
import math
from numbers import Real
from typing import Any, Mapping, Optional

import numpy as np

from cdpr_dq.algebra import dualquat
from cdpr_dq.model.inputs import MAX_DISTANCE, MAX_TIME, MIN_TIME_STEP, quoted, read_yaml
from cdpr_dq.model.inputs import shortened

QUATERNION_KEYS = ('x', 'y', 'z', 'w')
EULER_KEYS = ('roll', 'pitch', 'yaw')
WAYPOINT_KEYS = ('time', 'position', 'orientation')
FILE_KEYS = ('frame_id', 'waypoints')
# Smaller quaternion norms carry no usable orientation (and would amplify rounding noise).
MIN_QUATERNION_NORM = 1e-9


class WaypointError(ValueError):
    """
    A waypoint list that cannot be used; the message names the waypoint index and key.

    Attributes
    ----------
    index : int or None
        Index of the offending waypoint (None for a problem with the list as a whole).
    key : str or None
        The offending key (``time``, ``position``, ``orientation``, ``orientation.q`` ...).
    problem : str
        What is wrong.

    """

    def __init__(self, index: Optional[int], key: Optional[str], problem: str) -> None:
        self.index = index
        self.key = key
        self.problem = problem
        where = [] if index is None else [f'waypoint {index}']
        where += [] if key is None else [key]
        super().__init__(': '.join(where + [problem]))


@dataclass(frozen=True)
class Waypoints:
    """
    A validated waypoint list.

    Attributes
    ----------
    times : ndarray, shape (m,)
        Strictly increasing times, s (m >= 2).
    quaternions : ndarray, shape (m, 4)
        Unit rotation quaternions (w, x, y, z), platform to world frame.
    positions : ndarray, shape (m, 3)
        Platform origin in the world frame, m.
    frame_id : str
        Name of the world frame.

    """

    times: np.ndarray
    quaternions: np.ndarray
    positions: np.ndarray
    frame_id: str = 'world'

    def __len__(self) -> int:
        """Return the number of waypoints."""
        return int(self.times.shape[0])

    @property
    def poses(self) -> np.ndarray:
        """Return the unit dual quaternions η_k = Q_k + ½ ε t_k Q_k (eq. 21), shape (m, 8)."""
        return dualquat.from_quaternion_translation(self.quaternions, self.positions)


def make_waypoints(times: Any, quaternions: Any, positions: Any,
                   frame_id: str = 'world') -> Waypoints:
    """
    Return validated waypoints from times (s), quaternions (w, x, y, z) and positions (m).

    Quaternions are normalized (scaled by their largest component first, so huge ones
    normalize too); their signs are kept (the trajectory makes them consistent).

    Raises
    ------
    WaypointError
        Fewer than two waypoints, mismatched lengths, times not finite, beyond ±MAX_TIME s,
        not increasing by at least MIN_TIME_STEP s, positions not finite or beyond
        ±MAX_DISTANCE m, zero or NaN/inf quaternions.

    """
    times = _float_array(times, 'time')
    quaternions = _float_array(quaternions, 'orientation')
    positions = _float_array(positions, 'position')
    if times.ndim != 1:
        raise WaypointError(None, 'time', f'expected a list of times, got shape {times.shape}')
    count = times.shape[0]
    if count < 2:
        raise WaypointError(None, None, f'need at least 2 waypoints, got {count}')
    for name, array, width in (('orientation', quaternions, 4), ('position', positions, 3)):
        if array.shape != (count, width):
            raise WaypointError(None, name, f'expected shape ({count}, {width}), '
                                f'got {array.shape}')
    _check_rows(times[:, None], 'time', 'is not finite', MAX_TIME, 's')
    _check_rows(positions, 'position', 'is not finite', MAX_DISTANCE, 'm')
    _check_rows(quaternions, 'orientation', 'quaternion is not finite')
    steps = np.diff(times)
    bad = np.flatnonzero(~(steps >= MIN_TIME_STEP))
    if bad.size:
        k = int(bad[0]) + 1
        raise WaypointError(k, 'time', f'{times[k]:.17g} s is not at least {MIN_TIME_STEP:g} s '
                            f'after the previous time {times[k - 1]:.17g} s (times must '
                            'strictly increase)')
    small = np.flatnonzero(dualquat.quaternion_norm(quaternions) < MIN_QUATERNION_NORM)
    if small.size:
        raise WaypointError(int(small[0]), 'orientation', 'quaternion is zero')
    return Waypoints(times=times, quaternions=dualquat.quaternion_normalize(quaternions),
                     positions=positions, frame_id=frame_id)


def from_poses(times: Any, poses: Any, frame_id: str = 'world') -> Waypoints:
    """
    Return validated waypoints from times (s) and dual quaternion poses, shape (m, 8).

    The poses are normalized (|η|⁻¹η) before their rotation and translation are read.
    """
    poses = _float_array(poses, 'pose')
    if poses.ndim != 2 or poses.shape[1] != 8:
        raise WaypointError(None, 'pose', f'expected shape (m, 8), got {poses.shape}')
    _check_rows(poses, 'pose', 'is not finite')
    small = np.flatnonzero(dualquat.quaternion_norm(poses[:, :4]) < MIN_QUATERNION_NORM)
    if small.size:
        raise WaypointError(int(small[0]), 'pose', 'rotation part is zero')
    quaternions, positions = dualquat.to_quaternion_translation(dualquat.normalize(poses))
    return make_waypoints(times, quaternions, positions, frame_id)


def starting_from(waypoints: Waypoints, pose: Any) -> Waypoints:
    """
    Return waypoints that begin at ``pose`` (dual quaternion, (8,)) at time 0.

    If the first waypoint is later than 0 s the pose is put before it at 0 s; otherwise it
    replaces the first waypoint (whose time is kept), so the trajectory starts where the
    platform is commanded to be now.
    """
    quaternion, position = dualquat.to_quaternion_translation(
        dualquat.normalize(np.asarray(pose, dtype=float)))
    times, quaternions, positions = waypoints.times, waypoints.quaternions, waypoints.positions
    if times[0] > 0.0:
        times = np.concatenate([[0.0], times])
        quaternions = np.concatenate([quaternion[None], quaternions])
        positions = np.concatenate([position[None], positions])
    else:
        quaternions = np.concatenate([quaternion[None], quaternions[1:]])
        positions = np.concatenate([position[None], positions[1:]])
    return make_waypoints(times, quaternions, positions, waypoints.frame_id)


def parse(document: Any, max_waypoints: Optional[int] = None) -> Waypoints:
    """
    Return validated waypoints from a parsed waypoint document (the file format above).

    More than ``max_waypoints`` entries (when given) are refused before any is parsed.
    """
    if not isinstance(document, Mapping):
        raise WaypointError(None, None, 'expected a mapping with a "waypoints" list')
    unknown = [key for key in document if key not in FILE_KEYS]
    if unknown:
        raise WaypointError(None, shortened(str(unknown[0])),
                            'unknown key (expected frame_id, waypoints)')
    frame_id = document.get('frame_id', 'world')
    if not isinstance(frame_id, str) or not frame_id:
        raise WaypointError(None, 'frame_id', 'expected a non-empty string')
    entries = document.get('waypoints')
    if not isinstance(entries, list):
        raise WaypointError(None, 'waypoints', 'expected a list of waypoints')
    check_count(len(entries), max_waypoints)
    rows = [_parse_entry(index, entry) for index, entry in enumerate(entries)]
    if len(rows) < 2:
        raise WaypointError(None, 'waypoints', f'need at least 2 waypoints, got {len(rows)}')
    times, quaternions, positions = zip(*rows)
    return make_waypoints(times, quaternions, positions, frame_id)


def load(path: str, max_waypoints: Optional[int] = None) -> Waypoints:
    """
    Return validated waypoints read from the YAML waypoint file at ``path``.

    Raises
    ------
    WaypointError
        The file cannot be read, is not UTF-8 YAML, or holds bad waypoints (or more than
        ``max_waypoints``); the message names the path.

    """
    try:
        document = read_yaml(path)
    except ValueError as error:
        raise WaypointError(None, None, f'{path}: {error}') from None
    try:
        return parse(document, max_waypoints)
    except WaypointError as error:
        raise WaypointError(error.index, error.key, f'{error.problem} (in {path})') from None


def check_count(count: int, max_waypoints: Optional[int]) -> None:
    """Raise WaypointError if ``count`` waypoints exceed ``max_waypoints`` (None: no limit)."""
    if max_waypoints is not None and count > max_waypoints:
        raise WaypointError(None, 'waypoints', f'{count} waypoints exceed max_waypoints '
                            f'{max_waypoints}')


def _float_array(values: Any, key: str) -> np.ndarray:
    try:
        return np.asarray(values, dtype=float)
    except OverflowError:
        raise WaypointError(None, key, 'is not finite (an integer beyond 1.8e308)') from None
    except (TypeError, ValueError):
        raise WaypointError(None, key, f'expected numbers, got {quoted(values)}') from None


def _check_rows(array: np.ndarray, key: str, problem: str, limit: float = math.inf,
                unit: str = '') -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(array), axis=1))
    if bad.size:
        raise WaypointError(int(bad[0]), key, problem)
    large = np.flatnonzero(np.any(np.abs(array) > limit, axis=1))
    if large.size:
        values = ', '.join(f'{value:g}' for value in array[large[0]])
        shown = values if array.shape[1] == 1 else f'({values})'
        raise WaypointError(int(large[0]), key, f'{shown} {unit} is beyond the sane magnitude '
                            f'{limit:g} {unit}')


def _number(index: int, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise WaypointError(index, key, f'expected a number, got {quoted(value)}')
    try:
        return float(value)
    except OverflowError:
        raise WaypointError(index, key, 'is not finite (an integer beyond 1.8e308)') from None


def _parse_entry(index: int, entry: Any) -> tuple:
    if not isinstance(entry, Mapping):
        raise WaypointError(index, None, 'expected a mapping with time, position, orientation')
    unknown = [key for key in entry if key not in WAYPOINT_KEYS]
    if unknown:
        raise WaypointError(index, shortened(str(unknown[0])),
                            'unknown key (expected time, position, orientation)')
    for key in ('time', 'position'):
        if key not in entry:
            raise WaypointError(index, key, 'missing')
    time = _number(index, 'time', entry['time'])
    position = entry['position']
    if not isinstance(position, list) or len(position) != 3:
        raise WaypointError(index, 'position', f'expected [x, y, z], got {quoted(position)}')
    position = [_number(index, 'position', value) for value in position]
    return time, _parse_orientation(index, entry.get('orientation')), position


def _parse_orientation(index: int, orientation: Any) -> np.ndarray:
    if orientation is None:
        return np.array([1.0, 0.0, 0.0, 0.0])
    if not isinstance(orientation, Mapping) or not orientation:
        raise WaypointError(index, 'orientation', 'expected a mapping {x, y, z, w} or '
                            f'{{roll, pitch, yaw}}, got {quoted(orientation)}')
    for key in orientation:
        if key not in QUATERNION_KEYS + EULER_KEYS:
            raise WaypointError(index, f'orientation.{shortened(str(key))}',
                                'unknown orientation key '
                                '(expected x, y, z, w or roll, pitch, yaw in degrees)')
    values = {key: _number(index, f'orientation.{key}', value)
              for key, value in orientation.items()}
    if any(key in EULER_KEYS for key in values):
        mixed = [key for key in values if key in QUATERNION_KEYS]
        if mixed:
            raise WaypointError(index, f'orientation.{mixed[0]}',
                                'cannot mix quaternion keys with roll, pitch, yaw')
        radians = [math.radians(values.get(key, 0.0)) for key in EULER_KEYS]
        return dualquat.quaternion_from_rpy(*radians)
    missing = [key for key in QUATERNION_KEYS if key not in values]
    if missing:
        raise WaypointError(index, f'orientation.{missing[0]}', 'missing quaternion component')
    return np.array([values['w'], values['x'], values['y'], values['z']])
