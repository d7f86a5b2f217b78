"""
Cable robot geometry: parameter files, inverse kinematics, Λ (eq. 66), wrenches and Hessians.

A cable robot is a rigid platform held by n >= 6 straight cables. Cable i leaves the frame at
``a_i`` (world frame, m) and is attached to the platform at ``b_i`` (platform frame, m). For the
pose η of the platform (a unit dual quaternion, eq. 21, with rotation R and translation t) the
length of cable i is

    ℓ_i(η) = |t + R b_i − a_i| + offset_i.

Poses are arrays ``(..., 8)`` (w, x, y, z, εw, εx, εy, εz); every function broadcasts over the
leading axes. Derivatives are Lie derivatives (eq. 51) in the basis (i, j, k, εi, εj, εk) of the
perturbation θ = ½a + ½εb, where a is a small rotation and b a small translation, both in the
platform frame.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
import warnings
from typing import Any, Callable, Mapping

import numpy as np

from cdpr_dq.model.inputs import CHARACTERISTIC_LENGTH_RANGE, MAX_ACCELERATION, MAX_DISTANCE
from cdpr_dq.model.inputs import MAX_INERTIA, MAX_MASS, MAX_POSITION_SCALE, MAX_PULLEY_RADIUS
from cdpr_dq.model.inputs import MAX_STIFFNESS, MIN_POSITION_SCALE, quoted
from cdpr_dq.model.inputs import quoted_names
from cdpr_dq.model.inputs import read_yaml
from cdpr_dq.parameter_names import KNOWN_PARAMETERS

from cdpr_dq.algebra import dualquat
from cdpr_dq.kernel import batch as kernel_batch
from cdpr_dq.kernel.estimation import MAX_TENSION
from cdpr_dq.kernel import kernel_input
from cdpr_dq.kernel.cables import pack_model

MIN_CABLES = 6
COINCIDENT_TOLERANCE = 1e-6  # m: anchors closer than this are treated as one point


class RobotConfigError(ValueError):
    """A robot description is invalid; ``key`` names the offending parameter."""

    def __init__(self, key: str, problem: str) -> None:
        """Store the key and the problem; the message is ``'<key>: <problem>'``."""
        self.key = key
        self.problem = problem
        super().__init__(f'{key}: {problem}')


class UnknownParameterWarning(UserWarning):
    """A robot parameter mapping holds keys that no cdpr_dq node reads (a typo?)."""


def rotation_translation(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the rotation matrix R (..., 3, 3) and translation t (..., 3) of unit poses.

    With η = Q + εB (eq. 21): t = 2 B Q̄ and R v = Q v Q̄.
    """
    pose = np.asarray(pose, dtype=float)
    return dualquat.rotation_matrix_from_quaternion(pose[..., :4]), dualquat.translation(pose)


def _rows(pose: np.ndarray, n: int, **per_cable: np.ndarray) -> tuple:
    """
    Return poses (..., 8) and per-cable arrays (..., n) broadcast together, as C rows.

    Returns the rows (N, 8), the per-cable rows (N, n) in the order given, and the leading
    shape.
    """
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1:] != (8,):
        raise ValueError(f'pose must have shape (..., 8), got shape {pose.shape}')
    values = {name: np.asarray(value, dtype=float) for name, value in per_cable.items()}
    for name, value in values.items():
        if value.shape[-1:] != (n,):
            raise ValueError(f'{name} must have shape (..., {n}), got shape {value.shape}')
    lead = np.broadcast_shapes(pose.shape[:-1], *(v.shape[:-1] for v in values.values()))
    flat = [kernel_input((v if v.shape[:-1] == lead else np.broadcast_to(
        v, lead + v.shape[-1:])).reshape(-1, v.shape[-1])) for v in [pose, *values.values()]]
    return flat[0], flat[1:], lead


# ----------------------------------------------------------------------------------------------
# Parameter parsing: one table row per key, so that new optional keys are one line each.

MAGNITUDE_LIMITS: dict[str, float] = {
    'frame_anchors': MAX_DISTANCE, 'platform_anchors': MAX_DISTANCE,
    'length_offsets': MAX_DISTANCE, 'characteristic_length': math.inf,  # a range of its own
    'workspace_min': MAX_DISTANCE, 'workspace_max': MAX_DISTANCE,
    'platform_mass': MAX_MASS, 'platform_inertia': MAX_INERTIA, 'platform_com': MAX_DISTANCE,
    'actuator_inertia': MAX_MASS, 'gravity': MAX_ACCELERATION,
    'min_tension': MAX_TENSION, 'max_tension': MAX_TENSION,
    'pulley_radii': MAX_PULLEY_RADIUS, 'pulley_axes': MAX_DISTANCE,
    'position_scales': MAX_POSITION_SCALE, 'cable_stiffness': MAX_STIFFNESS,
}
"""Largest magnitude of every number of each key (units of the key; see cdpr_dq.limits)."""


def _finite(key: str, value: Any, what: str) -> float:
    """Return ``value`` as a float within ±MAGNITUDE_LIMITS[key]; ``what`` names it."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise RobotConfigError(key, f'{what} is not a number: {quoted(value)}')
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise RobotConfigError(key, f'{what} is non-finite ({quoted(value)})')
    limit = MAGNITUDE_LIMITS[key]
    if abs(number) > limit:
        raise RobotConfigError(key, f'{what} {number:g} is beyond the sane magnitude {limit:g}')
    return number


def _number(key: str, value: Any) -> float:
    return _finite(key, value, 'value')


def _numbers(key: str, value: Any, length: int, what: str) -> np.ndarray:
    if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
        raise RobotConfigError(key, f'expected a list of {length} numbers ({what}), '
                                    f'got {quoted(value)}')
    if len(value) != length:
        raise RobotConfigError(key, f'expected {length} numbers ({what}), got {len(value)}')
    out = np.empty(length)
    for k, item in enumerate(value):
        out[k] = _finite(key, item, f'element {k}')
    return out


def parse_positive(key: str, value: Any, n: int) -> float:
    """Parse a finite number > 0."""
    value = _number(key, value)
    if value <= 0.0:
        raise RobotConfigError(key, f'must be > 0, got {value}')
    return value


def parse_characteristic_length(key: str, value: Any, n: int) -> float:
    """Parse a number within CHARACTERISTIC_LENGTH_RANGE (m)."""
    value = _number(key, value)
    low, high = CHARACTERISTIC_LENGTH_RANGE
    if not low <= value <= high:
        raise RobotConfigError(key, f'must be within [{low:g}, {high:g}] m, got {value:g}')
    return value


def parse_vector3(key: str, value: Any, n: int) -> np.ndarray:
    """Parse 3 finite numbers."""
    return _numbers(key, value, 3, 'x, y, z')


def parse_matrix3(key: str, value: Any, n: int) -> np.ndarray:
    """Parse 9 finite numbers (row-major) into a 3×3 matrix."""
    return _numbers(key, value, 9, 'row-major 3x3 matrix').reshape(3, 3)


def parse_per_cable(key: str, value: Any, n: int) -> np.ndarray:
    """Parse n finite numbers, one per cable."""
    return _numbers(key, value, n, 'one per cable')


def parse_points(key: str, value: Any, n: int) -> np.ndarray:
    """Parse 3n finite numbers into n points (n, 3)."""
    return _numbers(key, value, 3 * n, 'x, y, z per cable').reshape(n, 3)


def parse_nonnegative(key: str, value: Any, n: int) -> float:
    """Parse a finite number >= 0."""
    value = _number(key, value)
    if value < 0.0:
        raise RobotConfigError(key, f'must be >= 0, got {value}')
    return value


def _nonnegative_per_cable(key: str, value: Any, n: int, unit: str, what: str,
                           zero: str) -> np.ndarray:
    """Parse n numbers >= 0; the error names the element, ``what`` it is and what 0 means."""
    values = parse_per_cable(key, value, n)
    if np.any(values < 0.0):
        k = int(np.argmax(values < 0.0))
        raise RobotConfigError(key, f'element {k} is negative ({values[k]:g} {unit}); {what} '
                                    f'is >= 0 (0: {zero})')
    return values


def parse_radii(key: str, value: Any, n: int) -> np.ndarray:
    """Parse n pulley radii >= 0, m (0: a point anchor)."""
    return _nonnegative_per_cable(key, value, n, 'm', 'a radius', 'a point anchor')


def parse_axes(key: str, value: Any, n: int) -> np.ndarray:
    """Parse 3n numbers into n unit axes (n, 3), each normalized; none may be zero."""
    axes = _numbers(key, _flattened(value), 3 * n, 'x, y, z per cable').reshape(n, 3)
    length = np.linalg.norm(axes, axis=1)
    if np.any(length < 1e-9):
        k = int(np.argmax(length < 1e-9))
        raise RobotConfigError(key, f'axis {k} has zero length ({axes[k].tolist()})')
    return axes / length[:, None]


def parse_scales(key: str, value: Any, n: int) -> np.ndarray:
    """Parse n non-zero scales (metres of cable per unit of the reading)."""
    scales = parse_per_cable(key, value, n)
    small = np.abs(scales) < MIN_POSITION_SCALE
    if np.any(small):
        k = int(np.argmax(small))
        raise RobotConfigError(key, f'element {k} is {scales[k]:g}; a scale must be non-zero '
                                    f'(|scale| >= {MIN_POSITION_SCALE:g})')
    return scales


def parse_stiffness(key: str, value: Any, n: int) -> np.ndarray:
    """Parse n cable stiffnesses E·A >= 0, N (0: rigid)."""
    return _nonnegative_per_cable(key, value, n, 'N', 'E·A', 'a rigid cable')


def _flattened(value: Any) -> Any:
    # a matrix field re-validated after construction (dataclasses.replace) is nested lists
    if isinstance(value, (list, tuple)) and value and all(
            isinstance(row, (list, tuple)) for row in value):
        return [item for row in value for item in row]
    return value


def _symmetric(key: str, matrix: np.ndarray, definite: bool) -> np.ndarray:
    if not np.allclose(matrix, matrix.T, rtol=1e-9, atol=1e-12):
        raise RobotConfigError(key, 'must be a symmetric matrix')
    smallest = np.linalg.eigvalsh(matrix).min()
    if smallest < 0.0 or (definite and smallest == 0.0):
        kind = 'positive definite' if definite else 'positive semi-definite'
        raise RobotConfigError(key, f'must be {kind} (smallest eigenvalue {smallest:.3g})')
    return matrix


def parse_inertia(key: str, value: Any, n: int) -> np.ndarray:
    """Parse 9 numbers (row-major) into a symmetric positive definite 3×3 matrix."""
    return _symmetric(key, parse_matrix3(key, _flattened(value), n), definite=True)


def parse_actuator_inertia(key: str, value: Any, n: int) -> np.ndarray:
    """Parse n numbers (a diagonal) or n·n numbers (row-major) into an n×n matrix M_0 (eq. 83)."""
    value = _flattened(value)
    if hasattr(value, '__len__') and not isinstance(value, (str, bytes)) and len(value) == n:
        matrix = np.diag(parse_per_cable(key, value, n))
    else:
        matrix = _numbers(key, value, n * n, f'{n} (diagonal) or {n}x{n} row-major').reshape(n, n)
    return _symmetric(key, matrix, definite=False)


@dataclasses.dataclass(frozen=True)
class _Key:
    """One optional parameter: its dataclass field / file key and its parser."""

    name: str
    parse: Callable[[str, Any, int], Any]


# Optional parameters besides the required anchors, parsed in this order. Dynamics fields are
# added here and as dataclass fields of CableRobot (default None).
OPTIONAL_KEYS: tuple[_Key, ...] = (
    _Key('length_offsets', parse_per_cable),
    _Key('characteristic_length', parse_characteristic_length),
    _Key('workspace_min', parse_vector3),
    _Key('workspace_max', parse_vector3),
    _Key('platform_mass', parse_positive),
    _Key('platform_inertia', parse_inertia),
    _Key('platform_com', parse_vector3),
    _Key('actuator_inertia', parse_actuator_inertia),
    _Key('gravity', parse_vector3),
    _Key('min_tension', parse_nonnegative),
    _Key('max_tension', parse_positive),
    _Key('pulley_radii', parse_radii),
    _Key('pulley_axes', parse_axes),
    _Key('position_scales', parse_scales),
    _Key('cable_stiffness', parse_stiffness),
)
# Optional keys holding one value (or row) per cable (sliced by CableRobot.subset).
PER_CABLE_KEYS: tuple[str, ...] = ('length_offsets', 'pulley_radii', 'pulley_axes',
                                   'position_scales', 'cable_stiffness')


def _cable_names(value: Any) -> tuple[str, ...]:
    key = 'cable_names'
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise RobotConfigError(key, f'expected a list of names, got {quoted(value)}')
    names = tuple(value)
    for k, name in enumerate(names):
        if not isinstance(name, str) or not name:
            raise RobotConfigError(key, f'element {k} is not a non-empty string: '
                                        f'{quoted(name)}')
    if len(names) < MIN_CABLES:
        raise RobotConfigError(key, f'need at least {MIN_CABLES} cables, got {len(names)}')
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise RobotConfigError(key, f'duplicate name {quoted(name)}')
        seen.add(name)
    return names


def _check_coincident(key: str, points: np.ndarray, names: tuple[str, ...]) -> None:
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    i, j = np.nonzero(np.triu(dist < COINCIDENT_TOLERANCE, k=1))
    if i.size:
        raise RobotConfigError(
            key, f'cables {quoted(names[i[0]])} and {quoted(names[j[0]])} have coincident '
                 f'anchors (distance {dist[i[0], j[0]]:.3g} m)')


# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class CableRobot:
    """
    Geometry of a cable robot with n >= 6 cables.

    Attributes
    ----------
    cable_names : tuple of str
        Names as in ``sensor_msgs/JointState.name``.
    frame_anchors : ndarray (n, 3)
        a_i, where cable i leaves the frame, m, world frame.
    platform_anchors : ndarray (n, 3)
        b_i, where cable i is attached, m, platform frame.
    length_offsets : ndarray (n,)
        Added to the geometric length |t + R b_i − a_i|, m.
    characteristic_length : float
        l of the size ‖A + εB‖ = (|A|² + l⁻²|B|²)^½ (eq. 11), m.
    workspace_min, workspace_max : ndarray (3,) or None
        Bounds of the platform position t, m, world frame.
    platform_mass : float or None
        m_e, kg (dynamics, paper §13; goes with ``platform_inertia``).
    platform_inertia : ndarray (3, 3) or None
        M_e about the centre of mass, platform frame, kg·m² (9 numbers, row-major, in files).
    platform_com : ndarray (3,) or None
        r_0, centre of mass in the platform frame, m (absent: the platform origin).
    actuator_inertia : ndarray (n, n) or None
        M_0 of eq. 83, the effective no-load mass of the actuators, kg (n numbers for a
        diagonal or n·n row-major in files).
    gravity : ndarray (3,) or None
        g, world frame, m/s² (absent: (0, 0, −9.81), applied by ``cdpr_dq.motion.dynamics``).
    min_tension, max_tension : float or None
        Admissible cable tensions, N (absent: 0 and unbounded).
    pulley_radii : ndarray (n,) or None
        Radius of the swivelling pulley each cable enters at a_i, m (0 or absent: a point
        anchor).
    pulley_axes : ndarray (n, 3) or None
        Unit swivel axis of each pulley, world frame: the direction in which the cable
        arrives at a_i from its winch (absent: +z).
    position_scales : ndarray (n,) or None
        Metres of cable per unit of the winch reading in JointState.position (and per unit
        per second in velocity), e.g. drum radius / belt ratio for motor angles in rad
        (absent: 1, readings in metres).
    cable_stiffness : ndarray (n,) or None
        E·A of each cable, N (0 or absent: rigid): a cable paid out to the unstretched length
        ℓ₀ under tension T is ℓ₀ (1 + T/EA) long.

    """

    cable_names: tuple[str, ...]
    frame_anchors: np.ndarray
    platform_anchors: np.ndarray
    length_offsets: np.ndarray | None = None
    characteristic_length: float = 1.0
    workspace_min: np.ndarray | None = None
    workspace_max: np.ndarray | None = None
    platform_mass: float | None = None
    platform_inertia: np.ndarray | None = None
    platform_com: np.ndarray | None = None
    actuator_inertia: np.ndarray | None = None
    gravity: np.ndarray | None = None
    min_tension: float | None = None
    max_tension: float | None = None
    pulley_radii: np.ndarray | None = None
    pulley_axes: np.ndarray | None = None
    position_scales: np.ndarray | None = None
    cable_stiffness: np.ndarray | None = None

    def __post_init__(self) -> None:
        """Validate every field (raising RobotConfigError) and freeze the arrays."""
        names = _cable_names(list(self.cable_names))
        n = len(names)
        fields = {'cable_names': names}
        for key in ('frame_anchors', 'platform_anchors'):
            value = np.asarray(getattr(self, key), dtype=float)
            fields[key] = parse_points(key, value.ravel().tolist(), n)
            _check_coincident(key, fields[key], names)
        for item in OPTIONAL_KEYS:
            value = getattr(self, item.name)
            if value is not None:
                if isinstance(value, np.ndarray):
                    value = value.tolist() if value.ndim else value.item()
                fields[item.name] = item.parse(item.name, value, n)
        if fields.get('length_offsets') is None:
            fields['length_offsets'] = np.zeros(n)
        if fields.get('pulley_axes') is not None and fields.get('pulley_radii') is None:
            raise RobotConfigError('pulley_axes', 'needs pulley_radii (the axes of pulleys)')
        lo, hi = fields.get('workspace_min'), fields.get('workspace_max')
        if (lo is None) != (hi is None):
            missing = 'workspace_max' if hi is None else 'workspace_min'
            raise RobotConfigError(missing, 'workspace_min and workspace_max go together')
        if lo is not None and not np.all(lo < hi):
            raise RobotConfigError('workspace_max', f'must exceed workspace_min on every axis '
                                                    f'(min {lo.tolist()}, max {hi.tolist()})')
        if (fields.get('platform_mass') is None) != (fields.get('platform_inertia') is None):
            missing = 'platform_inertia' if fields.get('platform_inertia') is None \
                else 'platform_mass'
            raise RobotConfigError(missing, 'platform_mass and platform_inertia go together')
        low, high = fields.get('min_tension'), fields.get('max_tension')
        if low is not None and high is not None and low > high:
            raise RobotConfigError('max_tension', f'must be >= min_tension ({low} N), '
                                                  f'got {high} N')
        for key, value in fields.items():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, key, value)

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, Any], strict: bool = False,
                        source: str = 'ros__parameters') -> 'CableRobot':
        """
        Build a robot from a ``ros__parameters`` mapping.

        Keys that no cdpr_dq node reads (outside
        :data:`cdpr_dq.parameter_names.KNOWN_PARAMETERS`, e.g. a typo such as
        ``workspace_mins``) raise a :class:`UnknownParameterWarning` naming ``source`` and
        every such key, or with ``strict`` a RobotConfigError.  Keys of the other nodes (the
        solver settings of fk_node.yaml, say) are accepted silently.

        Raises
        ------
        RobotConfigError
            Naming the key and the problem: missing key, wrong array length, fewer than 6
            cables, non-finite value or one beyond its sane magnitude (``MAGNITUDE_LIMITS``),
            duplicate names, coincident anchors, an unknown key with ``strict``.

        """
        if not isinstance(parameters, Mapping):
            raise RobotConfigError('ros__parameters',
                                   f'expected a mapping, got {quoted(parameters)}')
        unknown = [key for key in parameters if key not in KNOWN_PARAMETERS]
        if unknown:
            names = quoted_names(unknown)
            if strict:
                raise RobotConfigError(names, 'unknown parameter (no cdpr_dq node reads it)')
            warnings.warn(f'{source}: ignoring unknown parameters {names} (no cdpr_dq node '
                          'reads them)', UnknownParameterWarning, stacklevel=2)
        for key in ('cable_names', 'frame_anchors', 'platform_anchors'):
            if key not in parameters:
                raise RobotConfigError(key, 'missing required parameter')
        names = _cable_names(parameters['cable_names'])
        n = len(names)
        kwargs: dict[str, Any] = {'cable_names': names}
        for key in ('frame_anchors', 'platform_anchors'):
            kwargs[key] = parse_points(key, parameters[key], n)
        for item in OPTIONAL_KEYS:
            if item.name in parameters and parameters[item.name] is not None:
                kwargs[item.name] = item.parse(item.name, parameters[item.name], n)
        return cls(**kwargs)

    @classmethod
    def from_yaml(cls, path: str | os.PathLike, node_name: str | None = None,
                  strict: bool = False) -> 'CableRobot':
        """
        Load a robot from a ROS 2 parameter file (format: docs/robot_file.md).

        The parameters are taken from the ``/**`` section, or from the section of ``node_name``
        (with or without its leading ``/``) when given and present; a file with a single section
        is used whatever its name.  Unknown keys warn, or fail with ``strict`` (see
        :meth:`from_parameters`).  Every failure, unreadable or non-UTF-8 files included, is a
        RobotConfigError.
        """
        path = os.fspath(path)
        try:
            document = read_yaml(path)
        except ValueError as error:
            raise RobotConfigError(path, str(error)) from None
        if not isinstance(document, Mapping) or not document:
            raise RobotConfigError(path, 'expected a mapping of node names to parameters')
        section = _select_section(path, document, node_name)
        params = document[section]
        if not isinstance(params, Mapping) or 'ros__parameters' not in params:
            raise RobotConfigError(f'{quoted(section)}.ros__parameters', 'missing')
        return cls.from_parameters(params['ros__parameters'], strict, f'{path} [{section}]')

    def to_parameters(self) -> dict[str, Any]:
        """Return the ``ros__parameters`` mapping that :meth:`from_parameters` reads back."""
        out: dict[str, Any] = {
            'cable_names': list(self.cable_names),
            'frame_anchors': self.frame_anchors.ravel().tolist(),
            'platform_anchors': self.platform_anchors.ravel().tolist(),
        }
        for item in OPTIONAL_KEYS:
            value = getattr(self, item.name)
            if value is not None:
                out[item.name] = value.ravel().tolist() if isinstance(value, np.ndarray) \
                    else value
        return out

    @property
    def n(self) -> int:
        """Return the number of cables."""
        return len(self.cable_names)

    def subset(self, mask: np.ndarray) -> 'CableRobot':
        """Return the robot made of the cables where ``mask`` (n,) is true (at least 6)."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n,):
            raise RobotConfigError('mask', f'expected {self.n} booleans, got shape {mask.shape}')
        fields: dict[str, Any] = {
            'cable_names': tuple(name for name, keep in zip(self.cable_names, mask) if keep)}
        for key in ('frame_anchors', 'platform_anchors') + PER_CABLE_KEYS:
            value = getattr(self, key)
            if isinstance(value, np.ndarray) and value.shape[:1] == (self.n,):
                fields[key] = value[mask]
        if self.actuator_inertia is not None:
            fields['actuator_inertia'] = self.actuator_inertia[np.ix_(mask, mask)]
        return dataclasses.replace(self, **fields)

    def in_workspace(self, pose: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Return whether the position of each pose (..., 8) is within the bounds (±margin, m)."""
        _, trans = rotation_translation(pose)
        if self.workspace_min is None:
            return np.ones(trans.shape[:-1], dtype=bool)
        return np.all((trans >= self.workspace_min - margin)
                      & (trans <= self.workspace_max + margin), axis=-1)

    # -- kinematics (the kernel's cable model, broadcast over leading axes) ---------------------

    @functools.cached_property
    def kernel_model(self) -> np.ndarray:
        """Return the robot packed for the kernel (:func:`cdpr_dq.kernel.cables.pack_model`)."""
        packed = pack_model(
            self.frame_anchors, self.platform_anchors, self.length_offsets, self.workspace_min,
            self.workspace_max, self.characteristic_length, self.pulley_radii, self.pulley_axes,
            self.position_scales, self.cable_stiffness, self.platform_mass, self.gravity,
            self.platform_com, self.max_tension)
        packed.setflags(write=False)
        return packed

    def _apply(self, kernel, pose: np.ndarray, shape: tuple, **per_cable) -> np.ndarray:
        """Run a row kernel of :mod:`cdpr_dq.kernel.batch` over broadcast poses."""
        rows, values, lead = _rows(pose, self.n, **per_cable)
        out = np.empty((len(rows),) + shape)
        kernel(self.kernel_model, rows, *values, out)
        return out.reshape(lead + shape)

    def prepare(self) -> float:
        """
        Compile or load the kernels of :meth:`lengths` and :meth:`jacobian`; return seconds.

        Compiled on first use otherwise (seconds from an empty cache, then loaded from it).
        """
        start = time.perf_counter()
        self.lengths(dualquat.IDENTITY)
        self.jacobian(dualquat.IDENTITY)
        return time.perf_counter() - start

    def lengths(self, pose: np.ndarray) -> np.ndarray:
        """Return the cable lengths ℓ_i = L_i(η) + offset_i (..., n), m (inverse kinematics)."""
        return self._apply(kernel_batch.lengths_rows, pose, (self.n,))

    def winch_readings(self, pose: np.ndarray, tensions: np.ndarray | None = None) -> np.ndarray:
        """
        Return the winch readings (..., n) that put the platform at ``pose``.

        What the winches must pay out, in the units of JointState.position: the unstretched
        length ℓ_i / (1 + T_i/EA_i) over the position scale, ℓ_i of :meth:`lengths` (inverse
        kinematics of the full cable model). ``tensions`` (..., n, N) matter for elastic
        cables only (rigid ones, or None: no stretch).
        """
        pose = np.asarray(pose, dtype=float)
        tensions = np.zeros(pose.shape[:-1] + (self.n,)) if tensions is None else tensions
        return self._apply(kernel_batch.winch_readings_rows, pose, (self.n,), tensions=tensions)

    def measured_lengths(self, readings: np.ndarray,
                         tensions: np.ndarray | None = None) -> np.ndarray:
        """
        Return the cable lengths (..., n) that winch readings (..., n) measure, m.

        s_i q_i (1 + T_i/EA_i), as the estimator reads a JointState: the position scale, and
        on elastic cables the stretch by the measured ``tensions`` (..., n, N; None: none
        measured, no stretch). The inverse of :meth:`winch_readings`.
        """
        readings = np.asarray(readings, dtype=float)
        has_tensions = tensions is not None
        _, (rows, tensions), lead = _rows(
            np.zeros(readings.shape[:-1] + (8,)), self.n, readings=readings,
            tensions=np.zeros(self.n) if tensions is None else tensions)
        out = np.empty(rows.shape)
        kernel_batch.stretched_lengths_rows(self.kernel_model, rows, tensions, has_tensions,
                                            out)
        return out.reshape(lead + (self.n,))

    def winch_rates(self, pose: np.ndarray, twist: np.ndarray,
                    tensions: np.ndarray | None = None) -> np.ndarray:
        """
        Return the rates of :meth:`winch_readings` (..., n) for the body twist φ (..., 6).

        ℓ̇ = Λφ (eq. 67) unstretched and scaled as the readings are; the tensions' own rates
        are left out.
        """
        pose = np.asarray(pose, dtype=float)
        twist = np.asarray(twist, dtype=float)
        lead = np.broadcast_shapes(pose.shape[:-1], twist.shape[:-1])
        tensions = np.zeros(lead + (self.n,)) if tensions is None else tensions
        rates = np.einsum('...ij,...j->...i', self.jacobian(pose), twist)
        return self._apply(kernel_batch.winch_rates_rows, np.broadcast_to(pose, lead + (8,)),
                           (self.n,), rates=rates, tensions=tensions)

    def point_model(self) -> 'CableRobot':
        """
        Return this robot with point anchors, rigid cables and readings in metres.

        The model of the paper's §10 and of the forward-kinematics benchmarks; everything
        else (names, anchors, offsets, bounds, dynamics) is kept.
        """
        return dataclasses.replace(self, pulley_radii=None, pulley_axes=None,
                                   position_scales=None, cable_stiffness=None)

    def exit_points(self, pose: np.ndarray) -> np.ndarray:
        """
        Return where each cable's straight segment leaves the frame (..., n, 3), m, world frame.

        For point anchors this is a_i whatever the pose; over a swivelling pulley, the point
        where the cable leaves it (:func:`cdpr_dq.kernel.cables.exit_point`).
        """
        return self._apply(kernel_batch.exit_points_rows, pose, (self.n, 3))

    def attachment_points(self, pose: np.ndarray) -> np.ndarray:
        """Return the platform anchors t + R b_i (..., n, 3), m, world frame (eq. 23)."""
        pose = np.asarray(pose, dtype=float)
        return dualquat.transform_points(pose[..., None, :], self.platform_anchors)

    def unit_vectors(self, pose: np.ndarray) -> np.ndarray:
        """
        Return unit vectors (..., n, 3), world frame, from each attachment point to its anchor.

        This is the direction in which a cable under tension pulls the platform.
        """
        return self._apply(kernel_batch.unit_vectors_rows, pose, (self.n, 3))

    def jacobian(self, pose: np.ndarray) -> np.ndarray:
        """
        Return Λ (..., n, 6) of eq. 66, Λθ = L_θ ℓ, so that ℓ̇ = Λφ (eq. 67).

        For θ = ½a + ½εb the length changes by ũ_i·(a × b_i + b) with ũ_i = Rᵀ(t + R b_i − a_i)
        / |t + R b_i − a_i|; in the components (θ_1..θ_6) = (a/2, b/2) (eq. 57-58) row i is
        Λ_i = 2 (b_i × ũ_i, ũ_i), platform frame (:func:`cdpr_dq.kernel.cables.jacobian_row`).
        """
        return self._apply(kernel_batch.jacobian_rows, pose, (self.n, 6))

    def length_hessians(self, pose: np.ndarray) -> np.ndarray:
        """
        Return ½(L_j L_k ℓ_i + L_k L_j ℓ_i) (..., n, 6, 6), eq. 75 for each cable length.

        Along η exp(sθ) the attachment point moves by R(s c + ½ s² a × c), c = a × b_i + b, so
        d²ℓ_i/ds² = (|c|² − (ũ_i·c)²)/|d_i| + ũ_i·(a × c). With c = J_i (a, b),
        J_i = [−[b_i]×, I], and (a, b) = 2θ this is θᵀ 4 M_i θ with
        M_i = J_iᵀ (I − ũ_i ũ_iᵀ) J_i / |d_i| + S_i(ũ_i), where S_i holds the a·a block
        ½(ũ b_iᵀ + b_i ũᵀ) − (ũ·b_i) I and the a·b blocks ∓½[ũ]×
        (:func:`cdpr_dq.kernel.cables.length_hessian`).
        """
        return self._apply(kernel_batch.length_hessians_rows, pose, (self.n, 6, 6))

    def _loss(self, pose: np.ndarray, measured: np.ndarray, want: int) -> tuple:
        rows, (measured,), lead = _rows(pose, self.n, measured=measured)
        loss = np.empty(len(rows))
        gradient = np.empty((len(rows), 6))
        hessian = np.zeros((len(rows), 6, 6))
        kernel_batch.loss_rows(self.kernel_model, rows, measured, loss, gradient, hessian, want)
        return loss.reshape(lead), gradient.reshape(lead + (6,)), hessian.reshape(lead + (6, 6))

    def loss(self, pose: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Return b(η) = ½|L(η) − ℓ|² (eq. 77), m²."""
        return self._loss(pose, measured, 0)[0]

    def loss_gradient(self, pose: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Return δ = (L_i b) = Λᵀ(L(η) − ℓ) (..., 6) (eq. 80)."""
        return self._loss(pose, measured, 1)[1]

    def loss_hessian(self, pose: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """
        Return H = ½(L_i L_j b + L_j L_i b) (..., 6, 6) of eq. 81.

        H = Σ_i Λ_iᵀ Λ_i + r_i ½(L L ℓ_i + (L L ℓ_i)ᵀ), r = L(η) − ℓ.
        """
        return self._loss(pose, measured, 2)[2]

    # -- statics --------------------------------------------------------------------------------

    def wrench(self, pose: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """
        Return the wrench τ = 2q + 2εp (..., 6) (eq. 33) that the cable tensions exert.

        τ = Λᵀ f (eq. 68-69) with the actuator forces f of eq. 64-65 (work rate f·ℓ̇). A cable
        under tension t_i >= 0 (N) opposes its own lengthening, so f = −t and τ = −Λᵀ t:
        the force p = Σ t_i Rᵀu_i and torque q = Σ b_i × t_i Rᵀu_i (platform frame, about the
        platform origin), u_i the unit vectors of :meth:`unit_vectors`.
        """
        return self._apply(kernel_batch.wrench_rows, pose, (6,), tensions=tensions)

    def force_torque(self, pose: np.ndarray, tensions: np.ndarray,
                     frame: str = 'platform') -> tuple[np.ndarray, np.ndarray]:
        """
        Return force (..., 3) (N) and torque (..., 3) (N·m, about the platform origin).

        ``frame='platform'`` gives them in the platform frame (p, q of eq. 33);
        ``frame='world'`` rotates them into the world frame (R p, R q).
        """
        tau = self.wrench(pose, tensions)
        torque, force = 0.5 * tau[..., :3], 0.5 * tau[..., 3:]
        if frame == 'platform':
            return force, torque
        if frame != 'world':
            raise ValueError(f"frame must be 'platform' or 'world', got {frame!r}")
        rot, _ = rotation_translation(pose)
        return (np.einsum('...ij,...j->...i', rot, force),
                np.einsum('...ij,...j->...i', rot, torque))


def _select_section(path: str, document: Mapping[str, Any], node_name: str | None) -> str:
    """Return the top-level key of a parameter file that holds this node's parameters."""
    if node_name is not None:
        bare = node_name.lstrip('/')
        for key in document:
            if isinstance(key, str) and key.lstrip('/') == bare:
                return key
    if '/**' in document:
        return '/**'
    if len(document) == 1:
        return next(iter(document))
    wanted = f'{quoted(node_name)} or ' if node_name else ''
    raise RobotConfigError(path, f'no section {wanted}"/**" among '
                                 f'{quoted(sorted(map(str, document)))}')
