"""
Cable-state estimation shared by the live ``fk_node`` and the offline bag replay.

One :class:`CableStateEstimator` turns one measurement of the cables (the fields of a
sensor_msgs/JointState: names, lengths, length rates, tensions and a stamp) into either an
:class:`Estimate` of the platform pose, twist, covariances and wrench, or a :class:`Drop`
with a reason from :class:`DropReason`. Everything the node and the replay must agree on
lives here (input validation, stamp handling, warm starts, twist source, conversion of the
covariances to the nav_msgs / REP 103 order and frames), so that both give the same numbers
for the same messages. numpy only, no ROS.

Conventions: poses are unit dual quaternions ``(w, x, y, z, εw, εx, εy, εz)`` mapping the
platform frame to the world frame (eq. 21); the twist is the body twist
φ = η⁻¹η̇ = ½w + ½εv (eq. 31-32) in the platform frame; the wrench τ = 2q + 2εp (eq. 33) is the
torque q and force p of the cable tensions at the platform origin, in the platform frame.
Stamps are integer nanoseconds. The estimation itself is compiled once
(:mod:`cdpr_dq.kernel.estimation`); this module validates, calls it and packages results.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import statistics
import time
from collections import Counter
from typing import Iterable, Optional, Sequence, Union

import numpy as np

from cdpr_dq.bags import cdr
from cdpr_dq.estimation import chi2
from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.fk import ForwardKinematics
from cdpr_dq.kernel import aot
from cdpr_dq.kernel import estimation as kernel
from cdpr_dq.kernel import kernel_input
from cdpr_dq.kernel.batch import inverse_rows
from cdpr_dq.model.inputs import MAX_DISTANCE
from cdpr_dq.model.robot import CableRobot

MIN_CABLES = kernel.MIN_CABLES
"""Fewest usable cables that determine a pose (six degrees of freedom)."""

MAX_NAMES_PER_CABLE = 16
"""A message with more than this many names per robot cable is dropped before any work."""

TWIST_SOURCES = ("auto", "velocity", "poses")
"""Accepted values of :attr:`EstimatorSettings.twist_source`."""

UNKNOWN_VARIANCE = kernel.UNKNOWN_VARIANCE
"""Variance put on the diagonal of a covariance whose quantity is unknown (no twist yet)."""


class DropReason(str, enum.Enum):
    """Why a measurement produced no output; the value is the diagnostics key suffix."""

    LENGTH_MISMATCH = "length_mismatch"
    """``name`` and ``position`` have different lengths."""
    DUPLICATE_NAMES = "duplicate_names"
    """A cable name appears more than once."""
    TOO_FEW_CABLES = "too_few_cables"
    """Fewer than six known cables with a finite, positive length."""
    RESIDUAL_TOO_HIGH = "residual_too_high"
    """The best pose leaves an RMS length residual above ``residual_threshold``."""
    SOLVER_FAILED = "solver_failed"
    """Neither the warm-started solve nor one cold start converged."""
    DUPLICATE_STAMP = "duplicate_stamp"
    """Same stamp as the previous measurement: at most one output per stamp."""
    NON_FINITE_OUTPUT = "non_finite_output"
    """An output held NaN or infinity (never published)."""
    TOO_MANY_NAMES = "too_many_names"
    """More names than 16 per robot cable: dropped before any work."""
    INFEASIBLE_TENSIONS = "infeasible_tensions"
    """The elasto-geometric solve found no non-negative tensions (a cable would push)."""
    UNDECODABLE = "undecodable"
    """The serialized message is not a JointState (counted by fk_node, which decodes its
    input itself; the estimator never sees such a message)."""


class Event(str, enum.Enum):
    """Counted conditions that do not by themselves drop the measurement."""

    INVALID_LENGTH = "invalid_lengths"
    """Cables dropped for a NaN, infinite, negative or zero length (counted per cable)."""
    MISSING_CABLE = "missing_cables"
    """Robot cables absent from the message (counted per cable)."""
    ZERO_STAMP = "zero_stamps"
    """Stamp zero: the caller's fallback stamp (the node clock) was used instead."""
    STAMP_BACKWARDS = "stamp_backwards"
    """Stamp earlier than the previous one (a looping bag): twist and warm start reset."""
    COLD_START = "cold_starts"
    """The solver started from its cold-start estimate instead of the previous pose."""
    DEGRADED = "degraded_solves"
    """Published with fewer than all cables."""
    VELOCITY_IGNORED = "velocities_ignored"
    """Velocities present but unusable (wrong length or non-finite for a used cable)."""
    EFFORT_IGNORED = "efforts_ignored"
    """Efforts present but unusable (wrong length, or a robot cable without a finite one)."""
    INVALID_TENSION = "invalid_tensions"
    """An elastic cable's measured tension was negative: the cable is left out (per cable)."""
    MULTISTART = "multistarts"
    """The residual exceeded what the length noise explains (a χ² bound on the n − 6
    redundant lengths): the cold multistart ran, and was kept where it fit better."""
    FAULT_ISOLATED = "fault_isolations"
    """Published with one or two cables excluded by fault isolation (counted per message)."""
    FAULT_UNISOLATED = "faults_not_isolated"
    """The lengths failed fault isolation's χ² test and no cable (pair) could be singled out:
    too little redundancy, or two candidates explained the misfit about equally well."""


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    """
    Solver and estimation settings (the run-time changeable node parameters).

    Attributes
    ----------
    tolerance : float
        Newton-Raphson stop: size (eq. 11) of the step, > 0.
    max_iterations : int
        Iteration cap per solve, >= 1.
    residual_threshold : float
        Largest RMS cable-length residual (m) of a published pose, > 0.
    cable_length_stddev : float
        Standard deviation σ of a measured length (m), > 0, for σ²(ΛᵀΛ)⁻¹.
    cable_velocity_stddev : float
        Standard deviation of a measured length rate (m/s), > 0, for the twist covariance.
    twist_source : str
        ``auto`` (velocities when present, else poses), ``velocity`` or ``poses``.
    initial_pose : numpy.ndarray or None
        Unit dual quaternion (8,) to start the first solve from; None for a cold start.
    fault_isolation : bool
        Test every rigid solve's residual against the length noise σ and, with at least
        eight usable cables, exclude the one cable (two with nine or more) that explains a
        failed test (:func:`cdpr_dq.kernel.estimation.isolate`).
    fault_false_alarm_probability : float
        Probability that the χ² test flags a message whose lengths carry only σ noise,
        in (0, 0.01].
    fault_hold_s : float
        An exclusion that lasts this long (s, >= 0) is a persistent fault
        (:attr:`Estimate.fault_held`).

    """

    tolerance: float = 1e-10
    max_iterations: int = 30
    residual_threshold: float = 0.01
    cable_length_stddev: float = 0.001
    cable_velocity_stddev: float = 0.001
    twist_source: str = "auto"
    initial_pose: Optional[np.ndarray] = None
    fault_isolation: bool = True
    fault_false_alarm_probability: float = 1e-9
    fault_hold_s: float = 1.0

    def __post_init__(self) -> None:
        """Check every field; raise ValueError naming the first bad one."""
        if not isinstance(self.fault_isolation, bool):
            raise ValueError(
                f"fault_isolation: must be true or false, got {self.fault_isolation!r}")
        probability = self.fault_false_alarm_probability
        if not (isinstance(probability, (int, float)) and 0.0 < probability <= 0.01):
            raise ValueError("fault_false_alarm_probability: must be a number in (0, 0.01], "
                             f"got {probability!r}")
        hold = self.fault_hold_s
        if not (isinstance(hold, (int, float)) and 0.0 <= hold <= 1e6):
            raise ValueError(f"fault_hold_s: must be a number in [0, 1e6] s, got {hold!r}")
        for key in ("tolerance", "residual_threshold", "cable_length_stddev",
                    "cable_velocity_stddev"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be a finite number > 0, got {value!r}")
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) \
                or self.max_iterations < 1:
            raise ValueError(
                f"max_iterations: must be an integer >= 1, got {self.max_iterations!r}")
        if self.twist_source not in TWIST_SOURCES:
            raise ValueError(
                f"twist_source: must be one of {', '.join(TWIST_SOURCES)}, "
                f"got {self.twist_source!r}")
        if self.initial_pose is not None:
            pose = np.asarray(self.initial_pose, dtype=float)
            if pose.shape != (8,) or not np.all(np.isfinite(pose)):
                raise ValueError("initial_pose: must be 8 finite numbers (a dual quaternion)")
            object.__setattr__(self, "initial_pose", pose)

    @staticmethod
    def pose_from_xyz_quaternion(values: Sequence[float]) -> np.ndarray:
        """
        Return the unit dual quaternion (eq. 21) of ``(x, y, z, qx, qy, qz, qw)``.

        Parameters
        ----------
        values : sequence of 7 floats
            Position (m, world frame, each within ±MAX_DISTANCE) and orientation quaternion
            in ROS order (x, y, z, w); the quaternion is normalized (scaled first, so huge
            components are fine), so it must not be zero.

        Raises
        ------
        ValueError
            Naming ``initial_pose`` when the values are not 7 finite numbers, the position
            is beyond the sane magnitude or the quaternion is zero.

        """
        array = np.asarray(values, dtype=float)
        if array.shape != (7,) or not np.all(np.isfinite(array)):
            raise ValueError("initial_pose: must be 7 finite numbers (x, y, z, qx, qy, qz, qw)")
        if np.any(np.abs(array[:3]) > MAX_DISTANCE):
            raise ValueError(f"initial_pose: position {array[:3].tolist()} is beyond the sane "
                             f"magnitude {MAX_DISTANCE:g} m")
        quaternion = np.array([array[6], array[3], array[4], array[5]])
        if dq.quaternion_norm(quaternion) < 1e-9:
            raise ValueError("initial_pose: the quaternion (qx, qy, qz, qw) is zero")
        return dq.from_quaternion_translation(dq.quaternion_normalize(quaternion), array[:3])


class _field:  # noqa: N801 (a decorator, named as one)
    """
    A field of :class:`Estimate`, read from the kernel's output rows when first asked for.

    The node reads a dozen fields of every estimate and a replay few: building all 25 for
    every message cost 27 µs, twice the kernel's solve (measured). The value is kept in the
    instance, so later reads are plain attribute reads.
    """

    def __init__(self, read) -> None:
        """Wrap the reader ``read(estimate)``."""
        self.read = read
        self.name = read.__name__

    def __get__(self, estimate, owner=None):
        """Return the field's value, computed once."""
        if estimate is None:
            return self
        value = self.read(estimate)
        estimate.__dict__[self.name] = value
        return value


class Estimate:
    """
    One published estimate, every field finite (immutable, fields computed when first read).

    Attributes
    ----------
    stamp_ns : int
        Stamp of the outputs (the input's, or the fallback for stamp zero), ns.
    pose : numpy.ndarray
        Unit dual quaternion (8,), platform frame to world frame.
    position : numpy.ndarray
        Platform origin in the world frame (3,), m.
    orientation : numpy.ndarray
        Rotation quaternion (4,), scalar first (w, x, y, z).
    twist : numpy.ndarray or None
        Body twist φ (6,) in the basis (i, j, k, εi, εj, εk) (eq. 32); None when unknown.
    angular_velocity, linear_velocity : numpy.ndarray or None
        w (rad/s) and v (m/s) in the platform frame; None when unknown.
    twist_source : str or None
        ``velocity`` or ``poses``: where the twist came from; None when unknown.
    pose_covariance : numpy.ndarray
        (6, 6) in nav_msgs order (x, y, z, rotX, rotY, rotZ), world-frame axes, m and rad.
    twist_covariance : numpy.ndarray
        (6, 6) in nav_msgs order (vx, vy, vz, wx, wy, wz), platform-frame axes;
        :data:`UNKNOWN_VARIANCE` on the diagonal when the twist is unknown.
    torque, force : numpy.ndarray or None
        Wrench of the cable tensions (eq. 68-69, 33) at the platform origin in the platform
        frame (N m, N); None without usable efforts.
    residual_rms : float
        RMS of measured minus modelled lengths over the cables used, m.
    iterations : int
        Newton-Raphson iterations of the accepted solve.
    condition : float
        Condition number of Λ over the cables used.
    cables_used : numpy.ndarray
        (n,) bool over the robot's cables.
    degraded : bool
        Fewer than all cables used.
    cold_start : bool
        The accepted solve started from the solver's cold-start estimate.
    solve_time_s : float
        Wall time of the solve(s), s.
    residuals : numpy.ndarray
        (n,) modelled minus measured length L_i(η) + o_i − ℓ_i per robot cable, m (r of
        eq. 77; ℓ_i is the reading times its position scale, stretched by the tension on an
        elastic cable); 0 for the cables not used.
    tensions : numpy.ndarray or None
        (n,) cable tensions, N: the measured efforts, or with ``tensions_estimated`` the
        elasto-geometric solve's; None when unknown (the wrench is then None too).
    tensions_estimated : bool
        The pose and the tensions come from the elasto-geometric solve (elastic cables,
        no measured tensions, the platform's weight known).
    excluded_cables : tuple of int
        Indices of the cables that fault isolation left out (empty when none was); their
        ``residuals`` are kept (the size of the fault), the covariance is that of the rest.
    fault_held : bool
        The same cables have been excluded for ``fault_hold_s`` or longer.
    suspected_cables : tuple of int
        Two used cables that best explain lengths that failed the fault test when the
        geometry could not tell which of them is faulty (empty otherwise).

    """

    FIELDS = ("stamp_ns", "pose", "position", "orientation", "twist", "angular_velocity",
              "linear_velocity", "twist_source", "pose_covariance", "twist_covariance",
              "torque", "force", "residual_rms", "iterations", "condition", "cables_used",
              "degraded", "cold_start", "solve_time_s", "residuals", "tensions",
              "tensions_estimated", "excluded_cables", "fault_held", "suspected_cables")
    """The attributes above, in order."""

    def __init__(self, floats: np.ndarray, ints: np.ndarray, solve_time_s: float) -> None:
        """Wrap the kernel's output rows of a published message (``F_*``, ``I_*`` offsets)."""
        fields = self.__dict__
        fields["_floats"] = floats
        fields["_ints"] = ints
        fields["_n"] = ints.size - kernel.I_WIDTH
        fields["solve_time_s"] = solve_time_s

    def __setattr__(self, name: str, value) -> None:
        """Refuse: an estimate is immutable."""
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        """Refuse: an estimate is immutable."""
        raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}")

    def __repr__(self) -> str:
        """Return the fields as ``Estimate(stamp_ns=..., ...)``."""
        return "Estimate(" + ", ".join(f"{name}={getattr(self, name)!r}"
                                       for name in self.FIELDS) + ")"

    def _slice(self, start: int, width: int) -> np.ndarray:
        return self._floats[start:start + width]

    def _flag(self, index: int) -> bool:
        return self._ints[index] != 0

    def _cables_with(self, code: int) -> np.ndarray:
        return self._ints[kernel.I_CABLES_USED:kernel.I_CABLES_USED + self._n] == code

    @_field
    def stamp_ns(self) -> int:
        """Return the stamp of the outputs, ns."""
        return int(self._ints[kernel.I_STAMP])

    @_field
    def pose(self) -> np.ndarray:
        """Return the unit dual quaternion (8,)."""
        return self._slice(kernel.F_POSE, 8)

    @_field
    def position(self) -> np.ndarray:
        """Return the platform origin (3,), m, world frame."""
        return self._slice(kernel.F_POSITION, 3)

    @_field
    def orientation(self) -> np.ndarray:
        """Return the rotation quaternion (4,), w first."""
        return self._slice(kernel.F_ORIENTATION, 4)

    @_field
    def twist(self) -> Optional[np.ndarray]:
        """Return the body twist φ (6,), or None when unknown."""
        return self._slice(kernel.F_TWIST, 6) if self._flag(kernel.I_HAS_TWIST) else None

    @_field
    def angular_velocity(self) -> Optional[np.ndarray]:
        """Return w (3,), rad/s, platform frame, or None."""
        twist = self.twist
        return None if twist is None else dq.velocities_from_twist(twist)[0]

    @_field
    def linear_velocity(self) -> Optional[np.ndarray]:
        """Return v (3,), m/s, platform frame, or None."""
        twist = self.twist
        return None if twist is None else dq.velocities_from_twist(twist)[1]

    @_field
    def twist_source(self) -> Optional[str]:
        """Return ``velocity``, ``poses`` or None."""
        return _SOURCES.get(int(self._ints[kernel.I_TWIST_SOURCE]))

    @_field
    def pose_covariance(self) -> np.ndarray:
        """Return the nav_msgs pose covariance (6, 6)."""
        return self._slice(kernel.F_POSE_COVARIANCE, 36).reshape(6, 6)

    @_field
    def twist_covariance(self) -> np.ndarray:
        """Return the nav_msgs twist covariance (6, 6)."""
        return self._slice(kernel.F_TWIST_COVARIANCE, 36).reshape(6, 6)

    @_field
    def torque(self) -> Optional[np.ndarray]:
        """Return the torque of the cable tensions (3,), N m, platform frame, or None."""
        return self._slice(kernel.F_TORQUE, 3) if self._flag(kernel.I_HAS_WRENCH) else None

    @_field
    def force(self) -> Optional[np.ndarray]:
        """Return the force of the cable tensions (3,), N, platform frame, or None."""
        return self._slice(kernel.F_FORCE, 3) if self._flag(kernel.I_HAS_WRENCH) else None

    @_field
    def residual_rms(self) -> float:
        """Return the RMS length residual, m."""
        return float(self._floats[kernel.F_RESIDUAL_RMS])

    @_field
    def iterations(self) -> int:
        """Return the iterations of the accepted solve."""
        return int(self._ints[kernel.I_ITERATIONS])

    @_field
    def condition(self) -> float:
        """Return cond Λ over the cables used."""
        return float(self._floats[kernel.F_CONDITION])

    @_field
    def cables_used(self) -> np.ndarray:
        """Return the cables used (n,) of bool."""
        return self._cables_with(kernel.CABLE_USED) | self._cables_with(kernel.CABLE_SUSPECTED)

    @_field
    def degraded(self) -> bool:
        """Return whether fewer than all cables were used."""
        return self._flag(kernel.I_DEGRADED)

    @_field
    def cold_start(self) -> bool:
        """Return whether the accepted solve started cold."""
        return self._flag(kernel.I_COLD_START)

    @_field
    def residuals(self) -> np.ndarray:
        """Return L_i(η) + o_i − ℓ_i (n,), m, 0 where unused."""
        return self._slice(kernel.F_RESIDUALS, self._n)

    @_field
    def tensions(self) -> Optional[np.ndarray]:
        """Return the pull of each cable (n,), N, or None when unknown."""
        return self._slice(kernel.F_RESIDUALS + self._n, self._n) \
            if self._flag(kernel.I_HAS_WRENCH) else None

    @_field
    def tensions_estimated(self) -> bool:
        """Return whether the elasto-geometric solve gave pose and tensions."""
        return self._flag(kernel.I_ELASTIC)

    @_field
    def excluded_cables(self) -> tuple:
        """Return the indices of the cables fault isolation left out."""
        if not self._ints[kernel.I_EXCLUDED]:
            return ()
        return tuple(np.flatnonzero(self._cables_with(kernel.CABLE_EXCLUDED)).tolist())

    @_field
    def fault_held(self) -> bool:
        """Return whether the same cables have been excluded for fault_hold_s."""
        return self._flag(kernel.I_FAULT_HELD)

    @_field
    def suspected_cables(self) -> tuple:
        """Return the two cables suspected of an unisolated fault."""
        if not self._ints[kernel.I_SUSPECTED]:
            return ()
        return tuple(np.flatnonzero(self._cables_with(kernel.CABLE_SUSPECTED)).tolist())


@dataclasses.dataclass(frozen=True)
class Drop:
    """
    A measurement that produced no output.

    Attributes
    ----------
    reason : DropReason
        Why.
    stamp_ns : int
        The measurement's stamp (after the stamp-zero fallback), ns.
    detail : str
        One human-readable line for the throttled warning.
    solve_time_s : float
        Wall time spent solving before giving up, s (0 when no solve ran).

    """

    reason: DropReason
    stamp_ns: int
    detail: str
    solve_time_s: float = 0.0


Result = Union[Estimate, Drop]


_DROPS = {
    kernel.DROP_LENGTH_MISMATCH: DropReason.LENGTH_MISMATCH,
    kernel.DROP_DUPLICATE_NAMES: DropReason.DUPLICATE_NAMES,
    kernel.DROP_TOO_FEW_CABLES: DropReason.TOO_FEW_CABLES,
    kernel.DROP_RESIDUAL_TOO_HIGH: DropReason.RESIDUAL_TOO_HIGH,
    kernel.DROP_SOLVER_FAILED: DropReason.SOLVER_FAILED,
    kernel.DROP_DUPLICATE_STAMP: DropReason.DUPLICATE_STAMP,
    kernel.DROP_NON_FINITE_OUTPUT: DropReason.NON_FINITE_OUTPUT,
    kernel.DROP_TOO_MANY_NAMES: DropReason.TOO_MANY_NAMES,
    kernel.DROP_INFEASIBLE_TENSIONS: DropReason.INFEASIBLE_TENSIONS,
}
_EVENTS = {
    kernel.EVENT_INVALID_LENGTH: Event.INVALID_LENGTH,
    kernel.EVENT_MISSING_CABLE: Event.MISSING_CABLE,
    kernel.EVENT_ZERO_STAMP: Event.ZERO_STAMP,
    kernel.EVENT_STAMP_BACKWARDS: Event.STAMP_BACKWARDS,
    kernel.EVENT_COLD_START: Event.COLD_START,
    kernel.EVENT_DEGRADED: Event.DEGRADED,
    kernel.EVENT_VELOCITY_IGNORED: Event.VELOCITY_IGNORED,
    kernel.EVENT_EFFORT_IGNORED: Event.EFFORT_IGNORED,
    kernel.EVENT_MULTISTART: Event.MULTISTART,
    kernel.EVENT_INVALID_TENSION: Event.INVALID_TENSION,
    kernel.EVENT_FAULT_ISOLATED: Event.FAULT_ISOLATED,
    kernel.EVENT_FAULT_UNISOLATED: Event.FAULT_UNISOLATED,
}
_COUNTED = {**_DROPS, **_EVENTS}
_SOURCES = {kernel.TWIST_VELOCITY: "velocity", kernel.TWIST_POSES: "poses"}
_SOURCE_CODES = {"auto": kernel.TWIST_AUTO, "velocity": kernel.TWIST_VELOCITY,
                 "poses": kernel.TWIST_POSES}


def pose_covariance_to_ros(covariance: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """
    Convert a pose covariance from the twist basis to nav_msgs order in the world frame.

    The solver's covariance C = σ²(ΛᵀΛ)⁻¹ is that of the perturbation θ = ½a + ½εb with
    η_true = η exp(θ) (eq. 78), a and b the rotation vector and translation in the platform
    frame. To first order η exp(θ) rotates by R a about world axes and moves the origin by
    R b in the world frame (eq. 21, 23), so with J = [[0, R], [R, 0]] the nav_msgs covariance
    of (x, y, z, rotX, rotY, rotZ) is J (4 C) Jᵀ
    (:func:`cdpr_dq.kernel.estimation.pose_covariance_to_ros`).

    Parameters
    ----------
    covariance : numpy.ndarray
        (..., 6, 6) in the basis (i, j, k, εi, εj, εk), platform frame.
    rotation : numpy.ndarray
        (..., 3, 3) rotation matrix R of the pose, platform to world.

    Returns
    -------
    numpy.ndarray
        (..., 6, 6), m² / m·rad / rad², world-frame axes.

    """
    lead = np.broadcast_shapes(np.shape(covariance)[:-2], np.shape(rotation)[:-2])
    covariance = np.broadcast_to(np.asarray(covariance, dtype=float), lead + (6, 6))
    rotation = np.broadcast_to(np.asarray(rotation, dtype=float), lead + (3, 3))
    flat_c = kernel_input(covariance.reshape(-1, 6, 6))
    flat_r = kernel_input(rotation.reshape(-1, 3, 3))
    out = np.empty_like(flat_c)
    for k in range(len(flat_c)):
        kernel.pose_covariance_to_ros(flat_c[k], flat_r[k], out[k])
    return out.reshape(lead + (6, 6))


def twist_covariance_to_ros(covariance: np.ndarray) -> np.ndarray:
    """
    Convert a twist covariance from the basis of φ = ½w + ½εv to nav_msgs order.

    (w, v) = 2 φ (eq. 32), so the covariance of (vx, vy, vz, wx, wy, wz) is 4 P C Pᵀ with P
    swapping the angular and linear blocks. Both stay in the platform (child) frame
    (:func:`cdpr_dq.kernel.estimation.twist_covariance_to_ros`).

    Parameters
    ----------
    covariance : numpy.ndarray
        (..., 6, 6) covariance of φ in the basis (i, j, k, εi, εj, εk).

    Returns
    -------
    numpy.ndarray
        (..., 6, 6), (m/s)², m/s·rad/s, (rad/s)².

    """
    covariance = np.asarray(covariance, dtype=float)
    flat = kernel_input(covariance.reshape(-1, 6, 6))
    out = np.empty_like(flat)
    for k in range(len(flat)):
        kernel.twist_covariance_to_ros(flat[k], out[k])
    return out.reshape(covariance.shape)


def twist_from_length_rates(jacobian: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """
    Return the body twist φ that best explains measured length rates (eq. 67).

    ℓ̇ = Λφ solved in the least-squares sense: φ = (ΛᵀΛ)⁻¹ Λᵀ ℓ̇
    (:func:`cdpr_dq.kernel.estimation.twist_from_length_rates`).

    Parameters
    ----------
    jacobian : numpy.ndarray
        Λ (..., m, 6) over the cables used (eq. 66).
    rates : numpy.ndarray
        ℓ̇ (..., m), m/s.

    Returns
    -------
    numpy.ndarray
        φ (..., 6) in the basis (i, j, k, εi, εj, εk).

    """
    jacobian = np.asarray(jacobian, dtype=float)
    rates = np.asarray(rates, dtype=float)
    lead = np.broadcast_shapes(jacobian.shape[:-2], rates.shape[:-1])
    m = jacobian.shape[-2]
    lam = kernel_input(np.broadcast_to(jacobian, lead + (m, 6)).reshape(-1, m, 6))
    ell = kernel_input(np.broadcast_to(rates, lead + (m,)).reshape(-1, m))
    gram = np.einsum('kmi,kmj->kij', lam, lam)
    inverse = np.empty_like(gram)
    inverse_rows(gram, inverse)
    rows = np.ones(m, dtype=bool)
    out = np.empty((len(lam), 6))
    for k in range(len(lam)):
        kernel.twist_from_length_rates(lam[k], ell[k], rows, inverse[k], out[k])
    return out.reshape(lead + (6,))


def twist_from_poses(previous: np.ndarray, current: np.ndarray, dt: float) -> np.ndarray:
    """
    Return the constant body twist that carries ``previous`` to ``current`` in ``dt``.

    With a constant twist, η̇ = ηφ (eq. 31) gives η(t + Δt) = η(t) exp(Δt φ) (eq. 24), so
    φ = log(η̄_prev η) / Δt (Theorem 3), the principal value
    (:func:`cdpr_dq.kernel.estimation.twist_from_poses`).

    Parameters
    ----------
    previous, current : numpy.ndarray
        Unit dual quaternions (8,).
    dt : float
        Time between them, s, > 0.

    Returns
    -------
    numpy.ndarray
        φ (6,) in the basis (i, j, k, εi, εj, εk).

    """
    out = np.empty(6)
    kernel.twist_from_poses(kernel_input(previous), kernel_input(current), float(dt), out,
                            np.empty(16))
    return out


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where the robot's cables sit in one JointState name list (cached per name tuple)."""

    columns: np.ndarray
    count: int
    repeated: tuple


def _layout(robot_names: tuple, names: tuple) -> _Layout:
    """Return the layout of ``names``: one dictionary pass, linear in the names."""
    lookup: dict = {}
    repeated = []
    for k, name in enumerate(names):
        if name in lookup:
            repeated.append(name)
        else:
            lookup[name] = k
    columns = np.array([lookup.get(name, -1) for name in robot_names], dtype=np.int64)
    return _Layout(columns, len(names), tuple(sorted(set(repeated), key=str)))


KERNEL_STATUS, _estimate_message = aot.per_message_kernel()
"""The per-message kernel: compiled ahead of time with the package, or numba's JIT (the status
says which and why, :func:`cdpr_dq.kernel.aot.compiled_status`); the same results either way."""

_NO_VALUES = np.empty(0)
"""The array of an empty or absent sequence (a JointState without velocities or efforts): one
for all messages, 0.6 µs saved on each (the kernel never writes its inputs)."""


_NO_BYTES = np.frombuffer(b"", dtype=np.uint8)
"""The serialized message of a call without one (read-only, as those from bytes are)."""
_NO_LAYOUT = np.zeros(0, dtype=np.int64)


class _NoMessages:
    """The serialized outputs of a call without any: no table rows, so none is written."""

    bytes = np.zeros(0, dtype=np.uint8)
    floats = np.zeros(0)
    table = np.zeros((0, 4), dtype=np.int64)


_NO_MESSAGES = _NoMessages()


def _floats(values, name: str) -> np.ndarray:
    """Return a sequence of numbers as a 1-D float array (``None`` is empty), or raise."""
    try:
        if values is None or (type(values) is not np.ndarray and len(values) == 0):
            return _NO_VALUES
        array = kernel_input(values)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name}: expected a sequence of numbers ({error})") from None
    if array.ndim != 1:
        raise ValueError(f"{name}: expected a flat sequence, got shape {array.shape}")
    return array


@dataclasses.dataclass(frozen=True)
class StreamEstimates:
    """
    The outcome of :meth:`CableStateEstimator.process_stream`: one row per message.

    ``status`` is 0 for a published estimate, else a :mod:`cdpr_dq.kernel.estimation`
    ``DROP_`` code (:meth:`drop_reason` names it); ``floats`` and ``ints`` are the kernel's
    output rows (fields at its ``F_`` and ``I_`` offsets); ``solve_time_s`` is the stream's
    wall time over its messages. The properties give the fields of the published rows
    (M of them, in message order), with the meaning of the :class:`Estimate` fields.
    """

    status: np.ndarray
    floats: np.ndarray
    ints: np.ndarray
    solve_time_s: float

    @staticmethod
    def drop_reason(code: int) -> DropReason:
        """Return the DropReason of a status code."""
        return _DROPS[int(code)]

    @functools.cached_property
    def rows(self) -> np.ndarray:
        """Return the indices (M,) of the published messages."""
        return np.flatnonzero(self.status == kernel.PUBLISHED)

    def _floats(self, start: int, width: int) -> np.ndarray:
        return self.floats[self.rows, start:start + width]

    def _flags(self, index: int) -> np.ndarray:
        return self.ints[self.rows, index] != 0

    @property
    def stamps(self) -> np.ndarray:
        """Return the output stamps of the published rows (M,), ns."""
        return self.ints[self.rows, kernel.I_STAMP]

    @property
    def position(self) -> np.ndarray:
        """Return the platform positions (M, 3), m, world frame."""
        return self._floats(kernel.F_POSITION, 3)

    @property
    def orientation(self) -> np.ndarray:
        """Return the rotation quaternions (M, 4), w, x, y, z."""
        return self._floats(kernel.F_ORIENTATION, 4)

    @property
    def pose(self) -> np.ndarray:
        """Return the poses (M, 8), unit dual quaternions with w >= 0."""
        return self._floats(kernel.F_POSE, 8)

    @property
    def has_twist(self) -> np.ndarray:
        """Return which rows (M,) have a twist."""
        return self._flags(kernel.I_HAS_TWIST)

    @property
    def twist(self) -> np.ndarray:
        """Return the body twists φ (M, 6) (zero where unknown)."""
        return self._floats(kernel.F_TWIST, 6)

    @property
    def pose_covariance(self) -> np.ndarray:
        """Return the nav_msgs pose covariances (M, 6, 6)."""
        return self._floats(kernel.F_POSE_COVARIANCE, 36).reshape(-1, 6, 6)

    @property
    def twist_covariance(self) -> np.ndarray:
        """Return the nav_msgs twist covariances (M, 6, 6)."""
        return self._floats(kernel.F_TWIST_COVARIANCE, 36).reshape(-1, 6, 6)

    @property
    def has_wrench(self) -> np.ndarray:
        """Return which rows (M,) have a wrench."""
        return self._flags(kernel.I_HAS_WRENCH)

    @property
    def force(self) -> np.ndarray:
        """Return the cable force at the platform origin (M, 3), N, platform frame."""
        return self._floats(kernel.F_FORCE, 3)

    @property
    def torque(self) -> np.ndarray:
        """Return the cable torque about the platform origin (M, 3), N m, platform frame."""
        return self._floats(kernel.F_TORQUE, 3)

    @property
    def residual_rms(self) -> np.ndarray:
        """Return the RMS length residuals (M,), m."""
        return self.floats[self.rows, kernel.F_RESIDUAL_RMS]

    @property
    def iterations(self) -> np.ndarray:
        """Return the Newton-Raphson iterations of the published rows (M,)."""
        return self.ints[self.rows, kernel.I_ITERATIONS]

    @property
    def condition(self) -> np.ndarray:
        """Return cond Λ over the cables used (M,)."""
        return self.floats[self.rows, kernel.F_CONDITION]


def fault_quantile(settings: EstimatorSettings) -> float:
    """Return the standard normal quantile z = Φ⁻¹(1 − P_FA) of the fault test (0: off)."""
    if not settings.fault_isolation:
        return 0.0
    return statistics.NormalDist().inv_cdf(1.0 - settings.fault_false_alarm_probability)


@functools.lru_cache(maxsize=16)
def _fault_bounds(probability: float) -> tuple:
    return tuple(chi2.quantile(probability, dof) for dof in range(1, kernel.FAULT_TABLE + 1))


def fault_bounds(settings: EstimatorSettings) -> np.ndarray:
    """Return the fault test's χ² quantiles at 1 − P_FA of 1 .. FAULT_TABLE degrees of freedom."""
    return np.array(_fault_bounds(float(settings.fault_false_alarm_probability)))


class CableStateEstimator:
    """
    Stateful estimator: one measurement in, one :class:`Estimate` or :class:`Drop` out.

    State carried between measurements: the warm start (last published pose), the previous
    stamp, and the previous published pose and its stamp for the pose-difference twist.
    ``counts`` holds the drops by :class:`DropReason` and events by :class:`Event`. Not
    thread-safe: one estimator per stream.

    Parameters
    ----------
    robot : CableRobot
        The cable robot.
    settings : EstimatorSettings, optional
        Solver and estimation settings.

    """

    def __init__(self, robot: CableRobot, settings: Optional[EstimatorSettings] = None) -> None:
        """Start with no warm start (or ``settings.initial_pose``) and zero counts."""
        self.robot = robot
        self._counts = np.zeros(kernel.COUNTS, dtype=np.int64)
        self._layouts: dict = {}
        self._state_floats = np.zeros(kernel.STATE_FLOATS + robot.n)
        self._state_ints = np.zeros(kernel.STATE_INTS, dtype=np.int64)
        self._output_widths = (kernel.F_WIDTH + 2 * robot.n, kernel.I_WIDTH + robot.n)
        self.update_settings(settings if settings is not None else EstimatorSettings())
        self.reset()

    @property
    def counts(self) -> Counter:
        """Return the drops by :class:`DropReason` and events by :class:`Event` so far."""
        return Counter({key: int(self._counts[code]) for code, key in _COUNTED.items()
                        if self._counts[code]})

    def reset(self) -> None:
        """Forget the warm start, the previous stamp and the pose-difference twist state."""
        kernel.reset_state(self._settings_packed, self._state_floats, self._state_ints)

    def update_settings(self, settings: EstimatorSettings) -> None:
        """Apply new settings from the next measurement on, keeping the warm start."""
        self.settings = settings
        solver = ForwardKinematics(self.robot, tolerance=settings.tolerance,
                                   max_iterations=settings.max_iterations)
        self._solver_packed = solver.kernel_settings
        sigma = settings.cable_length_stddev
        self._settings_packed = kernel.pack_settings(
            settings.residual_threshold, sigma, settings.cable_velocity_stddev,
            _SOURCE_CODES[settings.twist_source], settings.initial_pose,
            max(solver.residual_limit, 5.0 * sigma), fault_quantile(settings),
            settings.fault_hold_s, fault_bounds(settings))

    def prepare(self) -> float:
        """
        Compile or load the per-message kernel now; return the seconds it took.

        numba compiles on first use (seconds from an empty cache, then loads the cached
        machine code); a node calls this before it subscribes, so that its first message is
        not late. The estimator's own state is untouched.
        """
        start = time.perf_counter()
        n = self.robot.n
        CableStateEstimator(self.robot, self.settings).process(
            self.robot.cable_names, np.ones(n), np.zeros(n), np.zeros(n), 1)
        return time.perf_counter() - start

    def _layout(self, names: tuple) -> _Layout:
        layout = self._layouts.get(names)
        if layout is None:
            if len(self._layouts) > 64:
                self._layouts.clear()
            layout = self._layouts[names] = _layout(self.robot.cable_names, names)
        return layout

    def process(self, names: Sequence[str], positions: Sequence[float],
                velocities: Optional[Sequence[float]] = (),
                efforts: Optional[Sequence[float]] = (), stamp_ns: int = 0,
                fallback_stamp_ns: int = 0,
                messages: Optional[cdr.EstimateMessages] = None) -> Result:
        """
        Estimate from one measurement.

        Parameters
        ----------
        names : sequence of str
            Cable names, any order; names the robot does not know are ignored.
        positions : sequence of float
            Cable lengths, m, one per name.
        velocities : sequence of float or None
            Length rates, m/s, one per name, or empty (None counts as empty).
        efforts : sequence of float or None
            Cable tensions, N (pulling the platform towards the frame anchor), one per name,
            or empty (None counts as empty).
        stamp_ns : int
            Measurement stamp, ns; zero means unset.
        fallback_stamp_ns : int
            Stamp used when ``stamp_ns`` is zero (the node passes its clock), ns.
        messages : cdr.EstimateMessages or None
            When given, a published estimate is also written into these serialized outputs.

        Returns
        -------
        Estimate or Drop

        Raises
        ------
        TypeError, ValueError
            For arguments that are not what the signature says (not numbers, not flat), before
            anything changes in the estimator.

        """
        count = len(names)
        if count > MAX_NAMES_PER_CABLE * self.robot.n:
            return self._too_many_names(count, int(stamp_ns))
        positions = _floats(positions, "positions")
        velocities = _floats(velocities, "velocities")
        efforts = _floats(efforts, "efforts")
        return self._estimate(self._layout(tuple(names)), positions, velocities, efforts,
                              int(stamp_ns), int(fallback_stamp_ns), _NO_BYTES, messages)

    def process_serialized(self, raw: bytes, decoder: cdr.JointStateDecoder,
                           fallback_stamp_ns: int = 0,
                           messages: Optional[cdr.EstimateMessages] = None) -> Result:
        """
        Estimate from one serialized sensor_msgs/JointState, as :meth:`process` would.

        fk_node's path: the kernel checks ``raw`` against the layout ``decoder`` learnt (names,
        array lengths; a new one is learnt first), reads the stamp and the arrays from the
        bytes, estimates, and writes a published estimate into ``messages``: the message's
        fields never become Python objects.

        Parameters
        ----------
        raw : bytes
            Little-endian CDR (the serialization of every common machine).
        decoder : cdr.JointStateDecoder
            The layout of the stream's previous message (one decoder per stream).
        fallback_stamp_ns : int
            Stamp used when the message's is zero, ns.
        messages : cdr.EstimateMessages or None
            The serialized outputs to write.

        Raises
        ------
        ValueError (or struct.error, UnicodeDecodeError)
            For bytes that are not a little-endian CDR JointState, before anything changes in
            the estimator: decode those otherwise (big-endian CDR) and call :meth:`process`.

        """
        fallback_stamp_ns = int(fallback_stamp_ns)
        raw_bytes = np.frombuffer(raw, dtype=np.uint8)
        for _ in range(2):
            layout = decoder.layout
            if layout is None:
                layout = decoder.learn(raw)
            count = len(layout.names)
            if count > MAX_NAMES_PER_CABLE * self.robot.n:
                if not cdr.has_layout(raw_bytes, decoder):
                    decoder.learn(raw)
                    continue
                return self._too_many_names(count, cdr.stamp_ns(raw))
            result = self._estimate(self._layout(layout.names), _NO_VALUES, _NO_VALUES,
                                    _NO_VALUES, 0, fallback_stamp_ns, raw_bytes, messages,
                                    decoder.packed, layout.arrays[0][1])
            if result is not None:
                return result
            decoder.learn(raw)
        raise AssertionError("a learnt layout must match its own message")

    def _estimate(self, layout: _Layout, positions: np.ndarray, velocities: np.ndarray,
                  efforts: np.ndarray, stamp_ns: int, fallback_stamp_ns: int,
                  raw: np.ndarray, messages: Optional[cdr.EstimateMessages],
                  raw_layout: np.ndarray = _NO_LAYOUT, position_count: int = -1
                  ) -> Optional[Result]:
        """Run the kernel on one message; None when ``raw`` does not have ``raw_layout``."""
        floats = np.empty(self._output_widths[0])
        ints = np.empty(self._output_widths[1], dtype=np.int64)
        outputs = _NO_MESSAGES if messages is None else messages
        start = time.perf_counter()
        status = _estimate_message(
            self.robot.kernel_model, self._solver_packed, self._settings_packed,
            self._state_floats, self._state_ints, layout.columns, layout.count,
            bool(layout.repeated), positions, velocities, efforts, stamp_ns,
            fallback_stamp_ns, floats, ints, self._counts, raw, raw_layout, outputs.bytes,
            outputs.floats, outputs.table)
        elapsed = time.perf_counter() - start
        if status == kernel.PUBLISHED:
            return Estimate(floats, ints, elapsed)
        if status == kernel.CDR_LAYOUT_CHANGED:
            return None
        return self._drop(status, floats, ints, layout,
                          len(positions) if position_count < 0 else position_count, elapsed)

    def _too_many_names(self, count: int, stamp_ns: int) -> Drop:
        self._counts[kernel.DROP_TOO_MANY_NAMES] += 1
        return Drop(DropReason.TOO_MANY_NAMES, stamp_ns,
                    f"{count} names, more than {MAX_NAMES_PER_CABLE} per robot cable")

    def process_stream(self, names: Sequence[Sequence[str]], name_index: np.ndarray,
                       positions: np.ndarray, position_counts: np.ndarray,
                       velocities: np.ndarray, velocity_counts: np.ndarray,
                       efforts: np.ndarray, effort_counts: np.ndarray, stamps_ns: np.ndarray,
                       fallback_stamps_ns: np.ndarray) -> StreamEstimates:
        """
        Estimate N messages in order, exactly as N calls of :meth:`process` would.

        The arrays are those of :class:`cdpr_dq.bags.reader.JointStates`: ``names`` the distinct
        name lists and ``name_index`` (N,) each message's; value arrays (N, K) hold the first
        ``*_counts`` (N,) entries of each message. One kernel call runs the whole stream.
        """
        layouts = [self._layout(tuple(entry)) for entry in names]
        count = len(stamps_ns)
        floats = np.empty((count, self._output_widths[0]))
        ints = np.empty((count, self._output_widths[1]), dtype=np.int64)
        status = np.empty(count, dtype=np.int64)
        width = max(1, positions.shape[1] if count else 1)

        def table(values, counts):
            values = np.asarray(values, dtype=float).reshape(count, -1) if count else \
                np.zeros((0, width))
            return kernel_input(values), kernel_input(counts, np.int64)

        start = time.perf_counter()
        kernel.estimate_stream(
            self.robot.kernel_model, self._solver_packed, self._settings_packed,
            self._state_floats, self._state_ints,
            np.array([layout.columns for layout in layouts], dtype=np.int64).reshape(
                len(layouts), self.robot.n),
            np.array([layout.count for layout in layouts], dtype=np.int64),
            np.array([bool(layout.repeated) for layout in layouts], dtype=bool),
            kernel_input(name_index, np.int64), *table(positions, position_counts),
            *table(velocities, velocity_counts), *table(efforts, effort_counts),
            kernel_input(stamps_ns, np.int64), kernel_input(fallback_stamps_ns, np.int64), floats,
            ints, status,
            self._counts)
        return StreamEstimates(status, floats, ints, time.perf_counter() - start)

    def _drop(self, status: int, floats: np.ndarray, ints: np.ndarray, layout: _Layout,
              position_count: int, elapsed: float) -> Drop:
        """Return the Drop of a dropped message, with its one-line reason."""
        reason = _DROPS[int(status)]
        detail = floats[kernel.F_DETAIL]
        stamp = int(ints[kernel.I_STAMP])
        if reason is DropReason.LENGTH_MISMATCH:
            text = f"{layout.count} names but {position_count} positions"
        elif reason is DropReason.DUPLICATE_NAMES:
            text = f"duplicate cable names: {', '.join(map(str, layout.repeated))}"
        elif reason is DropReason.DUPLICATE_STAMP:
            text = f"stamp {stamp} ns repeats the previous one"
        elif reason is DropReason.TOO_FEW_CABLES:
            text = f"{int(detail)} usable cables, need {MIN_CABLES}"
        elif reason is DropReason.SOLVER_FAILED:
            text = "no convergence from the warm start nor from a cold start"
        elif reason is DropReason.INFEASIBLE_TENSIONS:
            text = (f"the elasto-geometric solve needs a negative tension ({detail:.3g} N): "
                    "no equilibrium with taut cables fits the lengths")
        elif reason is DropReason.RESIDUAL_TOO_HIGH:
            text = (f"residual RMS {detail:.3g} m above "
                    f"{self.settings.residual_threshold:.3g} m")
        elif not math.isfinite(floats[kernel.F_CONDITION]):
            text = "Λ is singular: the covariance is infinite"
        else:
            text = "the estimate holds a non-finite number"
        solved = reason in (DropReason.SOLVER_FAILED, DropReason.RESIDUAL_TOO_HIGH,
                            DropReason.NON_FINITE_OUTPUT, DropReason.INFEASIBLE_TENSIONS)
        return Drop(reason=reason, stamp_ns=stamp, detail=text,
                    solve_time_s=elapsed if solved else 0.0)


def estimate_batch(robot: CableRobot, settings: Optional[EstimatorSettings],
                   names: Iterable[Sequence[str]], positions: Iterable[Sequence[float]],
                   velocities: Optional[Iterable[Sequence[float]]] = None,
                   efforts: Optional[Iterable[Sequence[float]]] = None,
                   stamps_ns: Optional[Iterable[int]] = None,
                   fallback_stamps_ns: Optional[Iterable[int]] = None,
                   estimator: Optional[CableStateEstimator] = None) -> tuple:
    """
    Estimate a sequence of measurements as the live node would, in order.

    Each message goes through :meth:`CableStateEstimator.process`, the node's own path, so
    the results equal the node's bit for bit (:meth:`CableStateEstimator.process_stream`
    gives the same from arrays, in one kernel call).

    Parameters
    ----------
    robot : CableRobot
        The cable robot.
    settings : EstimatorSettings or None
        Settings (defaults when None); ignored when ``estimator`` is given.
    names, positions : iterables of sequences
        Per message: the JointState ``name`` and ``position`` fields.
    velocities, efforts : iterables of sequences, optional
        Per message: ``velocity`` and ``effort`` (empty sequences when absent).
    stamps_ns : iterable of int, optional
        Per message header stamp, ns (all zero when None).
    fallback_stamps_ns : iterable of int, optional
        Per message stamp used for stamp zero (the bag's log time), ns.
    estimator : CableStateEstimator, optional
        Continue the state of an existing estimator (for chunked replays).

    Returns
    -------
    tuple of (list of Estimate or Drop, collections.Counter)
        One result per message, and the counts by :class:`DropReason` and :class:`Event`.

    """
    if estimator is None:
        estimator = CableStateEstimator(robot, settings)
    names = list(names)
    count = len(names)
    velocities = [()] * count if velocities is None else velocities
    efforts = [()] * count if efforts is None else efforts
    stamps_ns = [0] * count if stamps_ns is None else stamps_ns
    fallback_stamps_ns = [0] * count if fallback_stamps_ns is None else fallback_stamps_ns
    process = estimator.process
    messages = zip(names, positions, velocities, efforts, stamps_ns, fallback_stamps_ns)
    results = [process(*message) for message in messages]
    return results, estimator.counts
