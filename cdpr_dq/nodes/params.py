"""
Declaring, reading and validating node parameters from one table of specifications.

A node lists its parameters as :class:`ParameterSpec` rows (name, default, description,
range, choices, read-only). :func:`declare` declares them all with ParameterDescriptors
(FloatingPointRange / IntegerRange where a range is given) and returns their values, raising
:class:`ParameterError` naming the first bad parameter; :func:`on_set_callback` builds the
callback for ``add_on_set_parameters_callback`` that rejects bad run-time changes with a
reason. :data:`ROBOT_PARAMETERS` are the robot geometry parameters every node reads (the one
robot file format) and :func:`robot_from_values` turns them into a :class:`CableRobot`.
Shared by every cdpr_dq node.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Dict, Mapping, Optional, Sequence

import numpy as np

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from cdpr_dq.estimation.estimator import EstimatorSettings
from cdpr_dq.model.inputs import quoted, quoted_names
from cdpr_dq.parameter_names import KNOWN_PARAMETERS
from cdpr_dq.model.robot import CableRobot, RobotConfigError


class ParameterError(ValueError):
    """A parameter value the node cannot start with; the message names the parameter."""

    def __init__(self, name: str, problem: str) -> None:
        """Keep the parameter ``name`` and the ``problem`` with it."""
        super().__init__(f"parameter '{name}': {problem}")
        self.name = name
        self.problem = problem


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """
    One node parameter.

    Attributes
    ----------
    name : str
        Parameter name.
    default : Any
        Default value; its type fixes the parameter type. None declares an optional,
        dynamically typed parameter, unset unless the parameter file gives it (values then
        checked by the node, e.g. robot geometry through ``CableRobot.from_parameters``).
        Unset is the empty list :data:`UNSET` on the node (see :func:`declare`).
    description : str
        What it is, with its unit and frame.
    low, high : float or int, optional
        Inclusive range of a number (a FloatingPointRange / IntegerRange in the descriptor).
    choices : tuple of str
        Accepted values of a string parameter.
    read_only : bool
        True when the value is fixed at start-up.

    """

    name: str
    default: Any
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    choices: tuple = ()
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """Return the ParameterDescriptor advertising description, range and read-only."""
        descriptor = ParameterDescriptor(description=self.description,
                                         read_only=self.read_only,
                                         dynamic_typing=self.default is None)
        constraints = []
        if self.low is not None and self.high is not None:
            if isinstance(self.default, bool) or not isinstance(self.default, (int, float)):
                raise TypeError(f"{self.name}: a range needs a numeric default")
            if isinstance(self.default, int):
                descriptor.integer_range = [IntegerRange(
                    from_value=int(self.low), to_value=int(self.high), step=0)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
            constraints.append(f"range [{self.low}, {self.high}]")
        if self.choices:
            constraints.append("one of: " + ", ".join(self.choices))
        descriptor.additional_constraints = "; ".join(constraints)
        return descriptor

    def problem(self, value: Any) -> Optional[str]:
        """Return why ``value`` is not acceptable, or None when it is."""
        if self.choices and value not in self.choices:
            return f"must be one of {', '.join(self.choices)}, got {quoted(value)}"
        if self.low is not None and isinstance(value, (int, float)) \
                and not isinstance(value, bool):
            if not (math.isfinite(value) and self.low <= value <= self.high):
                return f"must be within [{self.low}, {self.high}], got {quoted(value)}"
        return None


def markdown_table(specs: Sequence[ParameterSpec]) -> str:
    """
    Return the Markdown table of ``specs``: name, type, default, range, changeable, meaning.

    The docs' parameter tables (docs/fk_node.md ...) are this function's output, kept in
    sync by test/test_docs.py (``.ci/sync_docs.py`` rewrites them).
    """
    rows = ["| parameter | type | default | range | at run time | meaning |",
            "| --- | --- | --- | --- | --- | --- |"]
    for spec in specs:
        if spec.low is not None:
            allowed = f"[{spec.low:g}, {spec.high:g}]"
        else:
            allowed = ", ".join(f"`{choice}`" for choice in spec.choices)
        if spec.default is None:
            default = "unset"
        elif spec.default == "":
            default = '`""`'
        else:
            shown = str(spec.default).lower() if isinstance(spec.default, bool) \
                else spec.default
            default = f"`{shown}`"
        changeable = "read-only" if spec.read_only else "yes"
        description = spec.description.replace("|", "\\|")
        rows.append(f"| `{spec.name}` | {_type_name(spec.default)} | {default} | {allowed} | "
                    f"{changeable} | {description} |")
    return "\n".join(rows) + "\n"


def _type_name(default: Any) -> str:
    if default is None:
        return "array"
    for kind, name in ((bool, "bool"), (int, "int"), (float, "double"), (str, "string")):
        if isinstance(default, kind):
            return name
    return "array"


UNSET: list = []
"""Value of an optional parameter that is not given: ``ros2 param dump`` writes it as ``[]``,
which loads back (rcl reads ``[]`` as not set), where a NOT_SET parameter would be dumped as
``null``, which rcl reads as the string ``'null'``."""


def plain(value: Any) -> Any:
    """Return a parameter value as plain Python (lists instead of array.array)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return list(value)


def declare(node: Node, specs: Sequence[ParameterSpec]) -> Dict[str, Any]:
    """
    Declare every parameter of ``specs`` on ``node`` and return their values by name.

    Values come from the parameter overrides (parameter file, ``--ros-args -p``) or the
    defaults; optional parameters (default None) that are unset, or given as ``[]``, read as
    None and hold :data:`UNSET` on the node. Overrides that no cdpr_dq node reads (a typo
    such as ``workspace_mins``) are logged as a warning naming each.

    Raises
    ------
    ParameterError
        Naming the first parameter whose value has the wrong type, is out of range or is
        not one of the choices.

    """
    values = {}
    for spec in specs:
        try:
            if spec.default is None:
                parameter = _declare_optional(node, spec)
            else:
                parameter = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except ParameterException as error:
            raise ParameterError(spec.name, str(error)) from None
        value = plain(parameter.value)
        if spec.default is None and value == UNSET:
            value = None
        problem = spec.problem(value)
        if problem is not None:
            raise ParameterError(spec.name, problem)
        values[spec.name] = value
    warn_unknown_parameters(node)
    return values


def _declare_optional(node: Node, spec: ParameterSpec) -> Parameter:
    """
    Declare an optional parameter so that it holds its given value or :data:`UNSET`.

    A file's ``[]`` reaches rclpy as an override of type NOT_SET, which would stay NOT_SET
    (and be dumped as ``null``). rclpy tells no override from a NOT_SET one, so the
    parameter is declared writable first; when it comes out NOT_SET, or it must be
    read-only, it is declared again with its value and descriptor, ignoring the override.
    """
    descriptor = spec.descriptor()
    writable = spec.descriptor()
    writable.read_only = False
    parameter = node.declare_parameter(spec.name, UNSET, writable)
    unset = parameter.type_ == Parameter.Type.NOT_SET
    if not (unset or descriptor.read_only):
        return parameter
    value = UNSET if unset else parameter.value
    node.undeclare_parameter(spec.name)
    return node.declare_parameter(spec.name, value, descriptor, ignore_override=True)


def unknown_parameters(node: Node) -> list:
    """Return the names of the node's parameter overrides that no cdpr_dq node reads."""
    # rclpy has no public way to list the overrides (what --params-file and -p gave this node)
    # other than declaring them all, which would make every typo a parameter.
    return sorted(name for name in node._parameter_overrides
                  if name.split('.')[0] not in KNOWN_PARAMETERS)


def warn_unknown_parameters(node: Node) -> None:
    """Log a warning naming each override of ``node`` that no cdpr_dq node reads."""
    unknown = unknown_parameters(node)
    if unknown:
        node.get_logger().warning(f'ignoring unknown parameters {quoted_names(unknown)} (no '
                                  'cdpr_dq node reads them)')


def on_set_callback(specs: Sequence[ParameterSpec],
                    apply: Callable[[Mapping[str, Any]], Optional[str]]
                    ) -> Callable[[list], SetParametersResult]:
    """
    Return a callback for ``Node.add_on_set_parameters_callback``.

    Each changed parameter named in ``specs`` is checked against its spec; then ``apply``
    receives the changed values by name and returns None to accept them (after taking them
    into use) or a reason to reject them all. Parameters not in ``specs`` are accepted.
    """
    by_name = {spec.name: spec for spec in specs}

    def callback(parameters: list) -> SetParametersResult:
        changed = {}
        for parameter in parameters:
            spec = by_name.get(parameter.name)
            if spec is None:
                continue
            if parameter.type_ == Parameter.Type.NOT_SET:
                return SetParametersResult(successful=False,
                                           reason=f"{parameter.name}: cannot be unset")
            value = plain(parameter.value)
            problem = spec.problem(value)
            if problem is not None:
                return SetParametersResult(successful=False,
                                           reason=f"{parameter.name}: {problem}")
            changed[parameter.name] = value
        reason = apply(changed) if changed else None
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    return callback


ROBOT_PARAMETERS = (
    ParameterSpec('cable_names', None, 'Cable names as in JointState.name, n >= 6.',
                  read_only=True),
    ParameterSpec('frame_anchors', None,
                  '3n doubles: where each cable leaves the frame, m, world frame.',
                  read_only=True),
    ParameterSpec('platform_anchors', None,
                  '3n doubles: where each cable attaches, m, platform frame.', read_only=True),
    ParameterSpec('length_offsets', None,
                  'Optional n doubles added to each geometric length, m.', read_only=True),
    ParameterSpec('characteristic_length', 1.0,
                  'Length that weighs rotation against translation in the size of eq. 11, m.',
                  low=1e-6, high=1e3, read_only=True),
    ParameterSpec('workspace_min', None,
                  'Optional lower bounds (x, y, z) of the platform position, m, world frame.',
                  read_only=True),
    ParameterSpec('workspace_max', None,
                  'Optional upper bounds (x, y, z) of the platform position, m, world frame.',
                  read_only=True),
    ParameterSpec('pulley_radii', None,
                  'Optional n doubles: radius of the swivelling pulley at each frame anchor, m '
                  '(0: a point anchor).', read_only=True),
    ParameterSpec('pulley_axes', None,
                  'Optional 3n doubles: unit swivel axis of each pulley, world frame, the '
                  'direction the cable arrives in from its winch (default +z).',
                  read_only=True),
    ParameterSpec('position_scales', None,
                  'Optional n doubles: metres of cable per unit of JointState.position (and '
                  'velocity), e.g. drum radius / belt ratio for motor angles (default 1).',
                  read_only=True),
    ParameterSpec('cable_stiffness', None,
                  'Optional n doubles: E·A of each cable, N (0: rigid); the measured length '
                  'is the unstretched one.', read_only=True),
)


def given_values(values: Mapping[str, Any], specs: Sequence[ParameterSpec]) -> Dict[str, Any]:
    """Return the values of the parameters of ``specs`` that are set (not None), by name."""
    return {spec.name: values[spec.name] for spec in specs if values.get(spec.name) is not None}


def robot_from_parameters(mapping: Mapping[str, Any]) -> CableRobot:
    """
    Return ``CableRobot.from_parameters(mapping)``.

    Raises
    ------
    ParameterError
        Naming the robot parameter that is missing or wrong.

    """
    try:
        return CableRobot.from_parameters(mapping)
    except RobotConfigError as error:
        raise ParameterError(error.key, error.problem) from None


def robot_from_values(values: Mapping[str, Any]) -> CableRobot:
    """
    Return the CableRobot of the geometry parameters (unset optional ones left out).

    Raises
    ------
    ParameterError
        Naming the geometry parameter that is missing or wrong.

    """
    return robot_from_parameters(given_values(values, ROBOT_PARAMETERS))


def pose_from_parameter(name: str, value: Any) -> Optional[np.ndarray]:
    """
    Return the unit dual quaternion of a pose parameter (x, y, z, qx, qy, qz, qw), or None.

    None (unset) gives None.

    Raises
    ------
    ParameterError
        Naming ``name`` when the value is not 7 finite numbers or its quaternion is zero.

    """
    if value is None:
        return None
    numbers = isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not numbers:
        raise ParameterError(name, f'must be 7 numbers (x, y, z, qx, qy, qz, qw), got {value!r}')
    try:
        return EstimatorSettings.pose_from_xyz_quaternion(value)
    except ValueError as error:
        # The estimator names the field (initial_pose) before the problem.
        raise ParameterError(name, str(error).partition(': ')[2]) from None
