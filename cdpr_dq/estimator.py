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
Stamps are integer nanoseconds.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections import Counter
from typing import Iterable, Optional, Sequence, Union

import numpy as np

from cdpr_dq import dualquat as dq
from cdpr_dq.fk import ForwardKinematics
from cdpr_dq.robot import CableRobot

MIN_CABLES = 6
"""Fewest usable cables that determine a pose (six degrees of freedom)."""

TWIST_SOURCES = ("auto", "velocity", "poses")
"""Accepted values of :attr:`EstimatorSettings.twist_source`."""

UNKNOWN_VARIANCE = 1.0e6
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

    """

    tolerance: float = 1e-10
    max_iterations: int = 30
    residual_threshold: float = 0.01
    cable_length_stddev: float = 0.001
    cable_velocity_stddev: float = 0.001
    twist_source: str = "auto"
    initial_pose: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        """Check every field; raise ValueError naming the first bad one."""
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
            Position (m, world frame) and orientation quaternion in ROS order (x, y, z, w);
            the quaternion is normalized, so it must not be zero.

        Raises
        ------
        ValueError
            Naming ``initial_pose`` when the values are not 7 finite numbers or the
            quaternion is zero.

        """
        array = np.asarray(values, dtype=float)
        if array.shape != (7,) or not np.all(np.isfinite(array)):
            raise ValueError("initial_pose: must be 7 finite numbers (x, y, z, qx, qy, qz, qw)")
        quaternion = np.array([array[6], array[3], array[4], array[5]])
        size = float(np.linalg.norm(quaternion))
        if size < 1e-9:
            raise ValueError("initial_pose: the quaternion (qx, qy, qz, qw) is zero")
        return dq.from_quaternion_translation(quaternion / size, array[:3])


@dataclasses.dataclass(frozen=True)
class Estimate:
    """
    One published estimate, every field finite.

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

    """

    stamp_ns: int
    pose: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    twist: Optional[np.ndarray]
    angular_velocity: Optional[np.ndarray]
    linear_velocity: Optional[np.ndarray]
    twist_source: Optional[str]
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    torque: Optional[np.ndarray]
    force: Optional[np.ndarray]
    residual_rms: float
    iterations: int
    condition: float
    cables_used: np.ndarray
    degraded: bool
    cold_start: bool
    solve_time_s: float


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


def pose_covariance_to_ros(covariance: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """
    Convert a pose covariance from the twist basis to nav_msgs order in the world frame.

    The solver's covariance C = σ²(ΛᵀΛ)⁻¹ is that of the perturbation θ = ½a + ½εb with
    η_true = η exp(θ) (eq. 78), a and b the rotation vector and translation in the platform
    frame. To first order η exp(θ) rotates by R a about world axes and moves the origin by
    R b in the world frame (eq. 21, 23), so with J = [[0, R], [R, 0]] the nav_msgs covariance
    of (x, y, z, rotX, rotY, rotZ) is J (4 C) Jᵀ.

    Parameters
    ----------
    covariance : numpy.ndarray
        (..., 6, 6) in the basis (i, j, k, εi, εj, εk), platform frame.
    orientation : numpy.ndarray
        (..., 4) rotation quaternion R of the pose, scalar first.

    Returns
    -------
    numpy.ndarray
        (..., 6, 6), m² / m·rad / rad², world-frame axes.

    """
    rotation = dq.rotation_matrix_from_quaternion(orientation)
    zero = np.zeros_like(rotation)
    jacobian = np.concatenate([np.concatenate([zero, rotation], axis=-1),
                               np.concatenate([rotation, zero], axis=-1)], axis=-2)
    return 4.0 * jacobian @ covariance @ np.swapaxes(jacobian, -1, -2)


def twist_covariance_to_ros(covariance: np.ndarray) -> np.ndarray:
    """
    Convert a twist covariance from the basis of φ = ½w + ½εv to nav_msgs order.

    (w, v) = 2 φ (eq. 32), so the covariance of (vx, vy, vz, wx, wy, wz) is 4 P C Pᵀ with P
    swapping the angular and linear blocks. Both stay in the platform (child) frame.

    Parameters
    ----------
    covariance : numpy.ndarray
        (..., 6, 6) covariance of φ in the basis (i, j, k, εi, εj, εk).

    Returns
    -------
    numpy.ndarray
        (..., 6, 6), (m/s)², m/s·rad/s, (rad/s)².

    """
    order = np.array([3, 4, 5, 0, 1, 2])
    return 4.0 * covariance[..., order, :][..., :, order]


def twist_from_length_rates(jacobian: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """
    Return the body twist φ that best explains measured length rates.

    ℓ̇ = Λφ (eq. 67), solved in the least-squares sense over the rows given.

    Parameters
    ----------
    jacobian : numpy.ndarray
        Λ (m, 6) over the cables used (eq. 66).
    rates : numpy.ndarray
        ℓ̇ (m,), m/s.

    Returns
    -------
    numpy.ndarray
        φ (6,) in the basis (i, j, k, εi, εj, εk).

    """
    return np.linalg.lstsq(jacobian, rates, rcond=None)[0]


def twist_from_poses(previous: np.ndarray, current: np.ndarray, dt: float) -> np.ndarray:
    """
    Return the constant body twist that carries ``previous`` to ``current`` in ``dt``.

    With a constant twist, η̇ = ηφ (eq. 31) gives η(t + Δt) = η(t) exp(Δt φ) (eq. 24), so
    φ = log(η̄_prev η) / Δt (Theorem 3), the principal value.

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
    return dq.log(dq.multiply(dq.unit_inverse(previous), current)) / dt


class CableStateEstimator:
    """
    Stateful estimator: one measurement in, one :class:`Estimate` or :class:`Drop` out.

    State carried between measurements: the warm start (last published pose), the previous
    stamp, and the previous published pose and its stamp for the pose-difference twist.
    ``counts`` accumulates drops by :class:`DropReason` and events by :class:`Event`.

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
        self.counts: Counter = Counter()
        self._index_cache: dict = {}
        self.settings = settings if settings is not None else EstimatorSettings()
        self._solver = self._make_solver(self.settings)
        self.reset()

    def _make_solver(self, settings: EstimatorSettings) -> ForwardKinematics:
        return ForwardKinematics(self.robot, tolerance=settings.tolerance,
                                 max_iterations=settings.max_iterations)

    def reset(self) -> None:
        """Forget the warm start, the previous stamp and the pose-difference twist state."""
        self._warm = self.settings.initial_pose
        self._last_stamp: Optional[int] = None
        self._previous: Optional[tuple] = None

    def update_settings(self, settings: EstimatorSettings) -> None:
        """Apply new settings from the next measurement on, keeping the warm start."""
        if (settings.tolerance, settings.max_iterations) != (
                self.settings.tolerance, self.settings.max_iterations):
            self._solver = self._make_solver(settings)
        self.settings = settings

    def _cable_indices(self, names: tuple) -> tuple:
        """Return (message index per robot cable, -1 if absent) and whether names repeat."""
        cached = self._index_cache.get(names)
        if cached is None:
            duplicate = len(set(names)) != len(names)
            lookup = {name: i for i, name in enumerate(names)}
            indices = np.array([lookup.get(name, -1) for name in self.robot.cable_names])
            cached = (indices, duplicate)
            if len(self._index_cache) > 64:
                self._index_cache.clear()
            self._index_cache[names] = cached
        return cached

    def process(self, names: Sequence[str], positions: Sequence[float],
                velocities: Sequence[float] = (), efforts: Sequence[float] = (),
                stamp_ns: int = 0, fallback_stamp_ns: int = 0) -> Result:
        """
        Estimate from one measurement.

        Parameters
        ----------
        names : sequence of str
            Cable names, any order; names the robot does not know are ignored.
        positions : sequence of float
            Cable lengths, m, one per name.
        velocities : sequence of float
            Length rates, m/s, one per name, or empty.
        efforts : sequence of float
            Cable tensions, N (pulling the platform towards the frame anchor), one per name,
            or empty.
        stamp_ns : int
            Measurement stamp, ns; zero means unset.
        fallback_stamp_ns : int
            Stamp used when ``stamp_ns`` is zero (the node passes its clock), ns.

        Returns
        -------
        Estimate or Drop

        """
        names = tuple(names)
        if len(names) != len(positions):
            return self._drop(DropReason.LENGTH_MISMATCH, stamp_ns,
                              f"{len(names)} names but {len(positions)} positions")
        indices, duplicate = self._cable_indices(names)
        if duplicate:
            repeated = sorted({n for n in names if names.count(n) > 1})
            return self._drop(DropReason.DUPLICATE_NAMES, stamp_ns,
                              f"duplicate cable names: {', '.join(repeated)}")
        stamp_ns = int(stamp_ns)
        if stamp_ns == 0:
            self.counts[Event.ZERO_STAMP] += 1
            stamp_ns = int(fallback_stamp_ns)
        if self._last_stamp is not None:
            if stamp_ns == self._last_stamp:
                return self._drop(DropReason.DUPLICATE_STAMP, stamp_ns,
                                  f"stamp {stamp_ns} ns repeats the previous one")
            if stamp_ns < self._last_stamp:
                self.counts[Event.STAMP_BACKWARDS] += 1
                self.reset()
        self._last_stamp = stamp_ns
        present = indices >= 0
        lengths = np.zeros(self.robot.n)
        lengths[present] = np.asarray(positions, dtype=float)[indices[present]]
        valid = present & np.isfinite(lengths) & (lengths > 0.0)
        self.counts[Event.MISSING_CABLE] += int(self.robot.n - np.count_nonzero(present))
        self.counts[Event.INVALID_LENGTH] += int(np.count_nonzero(present & ~valid))
        usable = int(np.count_nonzero(valid))
        if usable < MIN_CABLES:
            return self._drop(DropReason.TOO_FEW_CABLES, stamp_ns,
                              f"{usable} usable cables, need {MIN_CABLES}")
        lengths[~valid] = 0.0
        return self._estimate(lengths, valid, indices, velocities, efforts, len(names),
                              stamp_ns)

    def _solve(self, lengths: np.ndarray, valid: np.ndarray):
        """Return (accepted FkResult or None, elapsed s): warm start, then one cold start."""
        sigma = self.settings.cable_length_stddev
        start = time.perf_counter()
        result = self._solver.solve(lengths, initial=self._warm, mask=valid, stddev=sigma)
        if not self._converged(result) and not result.cold_start:
            result = self._solver.solve(lengths, initial=None, mask=valid, stddev=sigma)
        elapsed = time.perf_counter() - start
        if result.cold_start:
            self.counts[Event.COLD_START] += 1
        return (result if self._converged(result) else None), elapsed

    @staticmethod
    def _converged(result) -> bool:
        return bool(result.converged) and bool(np.all(np.isfinite(result.pose)))

    def _estimate(self, lengths, valid, indices, velocities, efforts, count, stamp_ns):
        result, elapsed = self._solve(lengths, valid)
        if result is None:
            return self._drop(DropReason.SOLVER_FAILED, stamp_ns,
                              "no convergence from the warm start nor from a cold start",
                              elapsed)
        if not result.residual_rms <= self.settings.residual_threshold:
            return self._drop(
                DropReason.RESIDUAL_TOO_HIGH, stamp_ns,
                f"residual RMS {result.residual_rms:.3g} m above "
                f"{self.settings.residual_threshold:.3g} m", elapsed)
        pose = np.asarray(result.pose, dtype=float)
        quaternion, position = dq.to_quaternion_translation(pose)
        covariance = np.asarray(result.covariance, dtype=float)
        twist, twist_cov, source = self._twist(pose, valid, indices, velocities, count,
                                               covariance, stamp_ns)
        torque, force = self._wrench(pose, indices, efforts, count)
        if twist is None:
            angular = linear = None
            twist_ros = np.diag(np.full(6, UNKNOWN_VARIANCE))
        else:
            angular, linear = dq.velocities_from_twist(twist)
            twist_ros = twist_covariance_to_ros(twist_cov)
        estimate = Estimate(
            stamp_ns=stamp_ns, pose=pose, position=position, orientation=quaternion,
            twist=twist, angular_velocity=angular, linear_velocity=linear,
            twist_source=source,
            pose_covariance=pose_covariance_to_ros(covariance, quaternion),
            twist_covariance=twist_ros, torque=torque, force=force,
            residual_rms=float(result.residual_rms), iterations=int(result.iterations),
            condition=float(result.condition), cables_used=np.array(valid),
            degraded=bool(result.degraded), cold_start=bool(result.cold_start),
            solve_time_s=elapsed)
        if not _all_finite(estimate):
            return self._drop(DropReason.NON_FINITE_OUTPUT, stamp_ns,
                              "the estimate holds a non-finite number", elapsed)
        if estimate.degraded:
            self.counts[Event.DEGRADED] += 1
        self._warm = pose
        self._previous = (pose, stamp_ns, covariance)
        return estimate

    def _twist(self, pose, valid, indices, velocities, count, covariance, stamp_ns):
        """Return (φ, covariance of φ, source) or (None, None, None) when unknown."""
        source = self.settings.twist_source
        if source != "poses" and len(velocities) > 0:
            rates = self._per_cable(velocities, indices, count, valid)
            if rates is None:
                self.counts[Event.VELOCITY_IGNORED] += 1
            else:
                jacobian = self.robot.jacobian(pose)[valid]
                normal = np.linalg.inv(jacobian.T @ jacobian)
                sigma = self.settings.cable_velocity_stddev
                return (twist_from_length_rates(jacobian, rates[valid]),
                        sigma * sigma * normal, "velocity")
        if source == "velocity" or self._previous is None:
            return None, None, None
        previous, previous_stamp, previous_cov = self._previous
        dt = (stamp_ns - previous_stamp) * 1e-9
        # Errors of the two poses are independent, so their covariances add.
        return (twist_from_poses(previous, pose, dt),
                (covariance + previous_cov) / (dt * dt), "poses")

    def _wrench(self, pose, indices, efforts, count):
        """Return (torque, force) in the platform frame, or (None, None) without efforts."""
        if len(efforts) == 0:
            return None, None
        tensions = self._per_cable(efforts, indices, count, indices >= 0)
        if tensions is None or not np.all(indices >= 0):
            self.counts[Event.EFFORT_IGNORED] += 1
            return None, None
        torque, force = dq.torque_force_from_wrench(self.robot.wrench(pose, tensions))
        return torque, force

    @staticmethod
    def _per_cable(values, indices, count, required):
        """Return values reordered per robot cable, or None if unusable where required."""
        if len(values) != count:
            return None
        array = np.asarray(values, dtype=float)
        per_cable = np.zeros(indices.shape)
        present = indices >= 0
        per_cable[present] = array[indices[present]]
        if not np.all(np.isfinite(per_cable[required])):
            return None
        return per_cable

    def _drop(self, reason: DropReason, stamp_ns: int, detail: str,
              solve_time_s: float = 0.0) -> Drop:
        self.counts[reason] += 1
        return Drop(reason=reason, stamp_ns=int(stamp_ns), detail=detail,
                    solve_time_s=solve_time_s)


def _all_finite(estimate: Estimate) -> bool:
    for field in (estimate.pose, estimate.twist, estimate.pose_covariance,
                  estimate.twist_covariance, estimate.torque, estimate.force):
        if field is not None and not np.all(np.isfinite(field)):
            return False
    return math.isfinite(estimate.residual_rms) and math.isfinite(estimate.condition)


def estimate_batch(robot: CableRobot, settings: Optional[EstimatorSettings],
                   names: Iterable[Sequence[str]], positions: Iterable[Sequence[float]],
                   velocities: Optional[Iterable[Sequence[float]]] = None,
                   efforts: Optional[Iterable[Sequence[float]]] = None,
                   stamps_ns: Optional[Iterable[int]] = None,
                   fallback_stamps_ns: Optional[Iterable[int]] = None,
                   estimator: Optional[CableStateEstimator] = None) -> tuple:
    """
    Estimate a sequence of measurements exactly as the live node would, in order.

    The live node warm-starts every solve from the previous published pose and derives the
    pose-difference twist from the previous output, so each result depends on all earlier
    ones; this runs the same per-message path in one loop, which makes the results equal to
    the node's bit for bit (not just within 1e-9).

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
    results = [process(*message) for message in
               zip(names, positions, velocities, efforts, stamps_ns, fallback_stamps_ns)]
    return results, estimator.counts
