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
from cdpr_dq.inputs import MAX_DISTANCE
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
    residuals : numpy.ndarray
        (n,) modelled minus measured length L_i(η) − ℓ_i per robot cable, m (r of eq. 77);
        0 for the cables not used.
    excluded_cables : tuple of int
        Indices of the cables that fault isolation left out (empty when none was).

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
    residuals: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    excluded_cables: tuple = ()

    @classmethod
    def _fast(cls, **fields) -> 'Estimate':
        # The per-message path: a frozen dataclass's __init__ spends microseconds in
        # object.__setattr__ for fields that are already checked.
        estimate = object.__new__(cls)
        estimate.__dict__.update(fields)
        return estimate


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


def pose_covariance_to_ros(covariance: np.ndarray, rotation: np.ndarray) -> np.ndarray:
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
    rotation : numpy.ndarray
        (..., 3, 3) rotation matrix R of the pose, platform to world.

    Returns
    -------
    numpy.ndarray
        (..., 6, 6), m² / m·rad / rad², world-frame axes.

    """
    jacobian = np.zeros(rotation.shape[:-2] + (6, 6))
    jacobian[..., :3, 3:] = rotation
    jacobian[..., 3:, :3] = rotation
    if jacobian.ndim == 2:
        return 4.0 * jacobian @ covariance @ jacobian.T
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
    return 4.0 * covariance[..., _ROS_ORDER[:, None], _ROS_ORDER]


_ROS_ORDER = np.array([3, 4, 5, 0, 1, 2])
"""nav_msgs twist order (v, w) as indices into the twist basis (i, j, k, εi, εj, εk)."""


def twist_from_length_rates(jacobian: np.ndarray, rates: np.ndarray,
                            gram_inverse: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the body twist φ that best explains measured length rates.

    ℓ̇ = Λφ (eq. 67), solved in the least-squares sense over the rows given:
    φ = (ΛᵀΛ)⁻¹ Λᵀ ℓ̇.

    Parameters
    ----------
    jacobian : numpy.ndarray
        Λ (..., m, 6) over the cables used (eq. 66).
    rates : numpy.ndarray
        ℓ̇ (..., m), m/s.
    gram_inverse : numpy.ndarray, optional
        (ΛᵀΛ)⁻¹ (..., 6, 6) when already known (the solver's covariance over σ²).

    Returns
    -------
    numpy.ndarray
        φ (..., 6) in the basis (i, j, k, εi, εj, εk).

    """
    projected = np.einsum('...mi,...m->...i', jacobian, rates)
    if gram_inverse is None:
        gram = np.swapaxes(jacobian, -1, -2) @ jacobian
        return np.linalg.solve(gram, projected[..., None])[..., 0]
    return np.einsum('...ij,...j->...i', gram_inverse, projected)


# Column permutations that write the cross product b × ũ of length_jacobian componentwise.
_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])


def length_jacobian(robot: CableRobot, rotation: np.ndarray, position: np.ndarray,
                    rows: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the rows ``rows`` of Λ (eq. 66) at the pose (R, t), as CableRobot.jacobian does.

    Λ_i = 2 (b_i × ũ_i, ũ_i) with ũ_i = Rᵀ(t + R b_i − a_i) / |t + R b_i − a_i|, platform
    frame; written out for one pose because the per-message path of the node calls it at
    every input.

    Parameters
    ----------
    robot : CableRobot
        Frame anchors a_i (world) and platform anchors b_i (platform frame), m.
    rotation : numpy.ndarray
        R (3, 3), platform to world.
    position : numpy.ndarray
        t (3,), m, world frame.
    rows : numpy.ndarray, optional
        (n,) bool: the cables wanted; every cable when None.

    Returns
    -------
    numpy.ndarray
        (m, 6), m per unit of θ.

    """
    attach, anchors = robot.platform_anchors, robot.frame_anchors
    if rows is not None and not rows.all():
        attach, anchors = attach[rows], anchors[rows]
    # Rᵀ(t + R b − a) = b + Rᵀ(t − a): one product, and the chord's length.
    body = (position - anchors) @ rotation + attach
    out = np.empty((len(attach), 6))
    direction = out[:, 3:]
    np.multiply(body, (2.0 / np.sqrt(np.einsum('ij,ij->i', body, body)))[:, None], out=direction)
    # b × 2ũ from permuted columns: for (m, 3) arrays this is several times np.cross's speed.
    out[:, :3] = (attach[:, _NEXT] * direction[:, _AFTER]
                  - attach[:, _AFTER] * direction[:, _NEXT])
    return out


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


class _Layout:
    """Where the robot's cables sit in one JointState name list (cached per name tuple)."""

    __slots__ = ("indices", "present", "complete", "identity", "repeated", "count")

    def __init__(self, robot_names: tuple, names: tuple) -> None:
        lookup = {name: i for i, name in enumerate(names)}
        self.count = len(names)
        self.indices = np.array([lookup.get(name, -1) for name in robot_names], dtype=np.intp)
        self.present = self.indices >= 0
        self.complete = bool(self.present.all())
        self.identity = names == robot_names
        self.repeated = tuple(sorted({n for n in names if names.count(n) > 1})) \
            if len(lookup) != len(names) else ()

    def gather(self, values: Sequence[float]) -> np.ndarray:
        """Return ``values`` (one per name) per robot cable, 0 where a cable is absent."""
        array = np.array(values, dtype=float)
        if self.identity:
            return array
        out = np.zeros(self.indices.shape)
        out[self.present] = array[self.indices[self.present]]
        return out


class _Admitted:
    """A measurement past the input checks, ready to solve."""

    __slots__ = ("layout", "lengths", "valid", "full", "stamp_ns", "velocities", "efforts")

    def __init__(self, layout, lengths, valid, full, stamp_ns, velocities, efforts) -> None:
        self.layout, self.lengths, self.valid, self.full = layout, lengths, valid, full
        self.stamp_ns, self.velocities, self.efforts = stamp_ns, velocities, efforts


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
        self._layouts: dict = {}
        self.settings = settings if settings is not None else EstimatorSettings()
        self._solver = self._make_solver(self.settings)
        self._epoch = 0
        self.reset()

    def _make_solver(self, settings: EstimatorSettings) -> ForwardKinematics:
        return ForwardKinematics(self.robot, tolerance=settings.tolerance,
                                 max_iterations=settings.max_iterations)

    def reset(self) -> None:
        """Forget the warm start, the previous stamp and the pose-difference twist state."""
        self._warm = self.settings.initial_pose
        self._last_stamp: Optional[int] = None
        self._previous: Optional[tuple] = None
        self._epoch += 1

    def update_settings(self, settings: EstimatorSettings) -> None:
        """Apply new settings from the next measurement on, keeping the warm start."""
        if (settings.tolerance, settings.max_iterations) != (
                self.settings.tolerance, self.settings.max_iterations):
            self._solver = self._make_solver(settings)
        self.settings = settings

    def _layout(self, names: tuple) -> _Layout:
        layout = self._layouts.get(names)
        if layout is None:
            if len(self._layouts) > 64:
                self._layouts.clear()
            layout = self._layouts[names] = _Layout(self.robot.cable_names, names)
        return layout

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
        admitted = self._admit(names, positions, velocities, efforts, stamp_ns,
                               fallback_stamp_ns)
        if isinstance(admitted, Drop):
            return admitted
        result, elapsed = self._solve(admitted.lengths, admitted.valid)
        return self._accept(admitted, result, elapsed)

    def _admit(self, names, positions, velocities, efforts, stamp_ns, fallback_stamp_ns):
        """Apply the input and stamp checks; return an _Admitted or a Drop."""
        names = tuple(names)
        if len(names) != len(positions):
            return self._drop(DropReason.LENGTH_MISMATCH, stamp_ns,
                              f"{len(names)} names but {len(positions)} positions")
        layout = self._layout(names)
        if layout.repeated:
            return self._drop(DropReason.DUPLICATE_NAMES, stamp_ns,
                              f"duplicate cable names: {', '.join(layout.repeated)}")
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
        lengths = layout.gather(positions)
        # Comparisons with NaN are False without a floating-point warning.
        valid = layout.present & (lengths > 0.0) & (lengths < math.inf)
        usable = int(np.count_nonzero(valid))
        if not layout.complete:
            self.counts[Event.MISSING_CABLE] += self.robot.n - int(
                np.count_nonzero(layout.present))
        if usable < self.robot.n:
            self.counts[Event.INVALID_LENGTH] += int(np.count_nonzero(layout.present & ~valid))
            if usable < MIN_CABLES:
                return self._drop(DropReason.TOO_FEW_CABLES, stamp_ns,
                                  f"{usable} usable cables, need {MIN_CABLES}")
            lengths[~valid] = 0.0
        return _Admitted(layout, lengths, valid, usable == self.robot.n, stamp_ns, velocities,
                         efforts)

    def _solve(self, lengths: np.ndarray, valid: np.ndarray):
        """Return (accepted FkResult or None, elapsed s): warm start, then one cold start."""
        sigma = self.settings.cable_length_stddev
        start = time.perf_counter()
        result = self._solver.solve(lengths, initial=self._warm, mask=valid, stddev=sigma)
        if not _converged(result.converged, result.pose) and not result.cold_start:
            result = self._solver.solve(lengths, initial=None, mask=valid, stddev=sigma)
        elapsed = time.perf_counter() - start
        if result.cold_start:
            self.counts[Event.COLD_START] += 1
        return (result if _converged(result.converged, result.pose) else None), elapsed

    def _rejection(self, admitted: _Admitted, result, elapsed: float) -> Optional[Drop]:
        """Return the Drop for a failed or ill-fitting solve, or None to publish it."""
        if result is None:
            return self._drop(DropReason.SOLVER_FAILED, admitted.stamp_ns,
                              "no convergence from the warm start nor from a cold start",
                              elapsed)
        if not result.residual_rms <= self.settings.residual_threshold:
            return self._drop(
                DropReason.RESIDUAL_TOO_HIGH, admitted.stamp_ns,
                f"residual RMS {result.residual_rms:.3g} m above "
                f"{self.settings.residual_threshold:.3g} m", elapsed)
        return None

    def _accept(self, admitted: _Admitted, result, elapsed: float) -> Result:
        """Turn an accepted solve into an Estimate (or a Drop) and advance the state."""
        rejection = self._rejection(admitted, result, elapsed)
        if rejection is not None:
            return rejection
        # dq.canonical for one pose: the sign with w >= 0.
        pose = -result.pose if result.pose[0] < 0.0 else result.pose
        quaternion, position = dq.to_quaternion_translation(pose)
        rotation = dq.rotation_matrix_from_quaternion(quaternion)
        covariance, condition = self._uncertainty(result.gram)
        if not math.isfinite(condition):
            return self._drop(DropReason.NON_FINITE_OUTPUT, admitted.stamp_ns,
                              "Λ is singular: the covariance is infinite", elapsed)
        rates, tensions = self._rates(admitted), self._tensions(admitted)
        # One Λ over every cable serves both the length-rate twist and the wrench.
        jacobian = None if rates is None and tensions is None else length_jacobian(
            self.robot, rotation, position)
        twist, twist_cov, source = self._twist(admitted, pose, rates, jacobian, covariance)
        # The pose is finite (_converged), and so are the condition and the residual (below
        # the threshold): the sum of the other outputs catches NaN and infinities.
        pose_ros = pose_covariance_to_ros(covariance, rotation)
        total = float(pose_ros.sum())
        torque = force = None
        if tensions is not None:
            # τ = −Λᵀt (eq. 68-69), as CableRobot.wrench; (q, p) = ½τ (eq. 33).
            wrench = tensions @ jacobian
            total += float(wrench.sum())
            torque, force = -0.5 * wrench[:3], -0.5 * wrench[3:]
        if twist is None:
            angular = linear = None
            twist_ros = np.diag(np.full(6, UNKNOWN_VARIANCE))
        else:
            angular, linear = 2.0 * twist[:3], 2.0 * twist[3:]
            twist_ros = twist_covariance_to_ros(twist_cov)
            total += float(twist.sum()) + float(twist_cov.sum())
        if not math.isfinite(total):
            return self._drop(DropReason.NON_FINITE_OUTPUT, admitted.stamp_ns,
                              "the estimate holds a non-finite number", elapsed)
        estimate = Estimate._fast(
            stamp_ns=admitted.stamp_ns, pose=pose, position=position, orientation=quaternion,
            twist=twist, angular_velocity=angular, linear_velocity=linear,
            twist_source=source, pose_covariance=pose_ros, twist_covariance=twist_ros,
            torque=torque, force=force,
            residual_rms=float(result.residual_rms), iterations=int(result.iterations),
            condition=condition, cables_used=admitted.valid,
            degraded=bool(result.degraded), cold_start=bool(result.cold_start),
            solve_time_s=elapsed,
            residuals=np.where(admitted.valid, self.robot.lengths(pose) - admitted.lengths, 0.0),
            excluded_cables=())
        if estimate.degraded:
            self.counts[Event.DEGRADED] += 1
        self._warm = pose
        self._previous = (pose, admitted.stamp_ns, covariance)
        return estimate

    def _uncertainty(self, gram: np.ndarray) -> tuple:
        """
        Return σ²(ΛᵀΛ)⁻¹ and cond(Λ), as FkResult defines them, from one eigen-decomposition.

        ΛᵀΛ = V diag(λ) Vᵀ gives (ΛᵀΛ)⁻¹ = V diag(1/λ) Vᵀ and cond(Λ) = (λ_max/λ_min)^½: one
        LAPACK call instead of the inversion and the eigenvalues apart.
        """
        values, vectors = np.linalg.eigh(gram)
        sigma = self.settings.cable_length_stddev
        if not values[0] > 0.0:
            return np.full((6, 6), math.inf), math.inf
        return ((sigma * sigma) * (vectors / values) @ vectors.T,
                math.sqrt(values[-1] / values[0]))

    def _rates(self, admitted: _Admitted) -> Optional[np.ndarray]:
        """Return the usable length rates per cable, or None (counted when present)."""
        if self.settings.twist_source == "poses" or len(admitted.velocities) == 0:
            return None
        rates = _per_cable(admitted.layout, admitted.velocities,
                           None if admitted.full else admitted.valid)
        if rates is None:
            self.counts[Event.VELOCITY_IGNORED] += 1
        return rates

    def _twist(self, admitted, pose, rates, jacobian, covariance):
        """Return (φ, covariance of φ, source) or (None, None, None) when unknown."""
        if rates is not None:
            valid = admitted.valid
            if not valid.all():
                jacobian, rates = jacobian[valid], rates[valid]
            length_sigma = self.settings.cable_length_stddev
            gram_inverse = covariance / (length_sigma * length_sigma)
            sigma = self.settings.cable_velocity_stddev
            # φ = (ΛᵀΛ)⁻¹Λᵀℓ̇ (eq. 67) as twist_from_length_rates, with plain products.
            return (gram_inverse @ (rates @ jacobian),
                    sigma * sigma * gram_inverse, "velocity")
        if self.settings.twist_source == "velocity" or self._previous is None:
            return None, None, None
        previous, previous_stamp, previous_cov = self._previous
        dt = (admitted.stamp_ns - previous_stamp) * 1e-9
        # Errors of the two poses are independent, so their covariances add.
        return (twist_from_poses(previous, pose, dt),
                (covariance + previous_cov) / (dt * dt), "poses")

    def _tensions(self, admitted: _Admitted) -> Optional[np.ndarray]:
        """Return the tension of every robot cable, or None (counted when present)."""
        if len(admitted.efforts) == 0:
            return None
        tensions = None
        if admitted.layout.complete:
            tensions = _per_cable(admitted.layout, admitted.efforts, None)
        if tensions is None:
            self.counts[Event.EFFORT_IGNORED] += 1
        return tensions

    def _drop(self, reason: DropReason, stamp_ns: int, detail: str,
              solve_time_s: float = 0.0) -> Drop:
        self.counts[reason] += 1
        return Drop(reason=reason, stamp_ns=int(stamp_ns), detail=detail,
                    solve_time_s=solve_time_s)


def _regular(results: list) -> np.ndarray:
    """Return, per FkResult (or None), whether its ΛᵀΛ is positive definite."""
    grams = [result.gram for result in results if result is not None]
    positive = iter(np.linalg.eigvalsh(np.stack(grams))[:, 0] > 0.0 if grams else ())
    return np.array([result is not None and bool(next(positive)) for result in results],
                    dtype=bool)


def _converged(converged, pose: np.ndarray) -> bool:
    return bool(converged) and math.isfinite(float(pose.sum()))


def _per_cable(layout: _Layout, values: Sequence[float], required: Optional[np.ndarray]):
    """
    Return values (one per name) per robot cable, or None if unusable where required.

    ``required`` (n,) bool, or None for every robot cable.
    """
    if len(values) != layout.count:
        return None
    per_cable = layout.gather(values)
    checked = per_cable if required is None else per_cable[required]
    if not math.isfinite(float(checked.sum())):
        return None
    return per_cable


ANCHOR_SPACING = 64
"""In :func:`estimate_batch` with ``exact=False``: one message in this many is solved on its
own, warm-started from the previous such anchor; the others start from the last anchor."""


def estimate_batch(robot: CableRobot, settings: Optional[EstimatorSettings],
                   names: Iterable[Sequence[str]], positions: Iterable[Sequence[float]],
                   velocities: Optional[Iterable[Sequence[float]]] = None,
                   efforts: Optional[Iterable[Sequence[float]]] = None,
                   stamps_ns: Optional[Iterable[int]] = None,
                   fallback_stamps_ns: Optional[Iterable[int]] = None,
                   estimator: Optional[CableStateEstimator] = None,
                   exact: bool = True) -> tuple:
    """
    Estimate a sequence of measurements as the live node would, in order.

    The live node warm-starts every solve from the previous published pose and derives the
    pose-difference twist from the previous output, so each result depends on the earlier
    ones. With ``exact=True`` this runs the node's per-message path in one loop: results
    equal to the node's bit for bit. With ``exact=False`` the input checks and stamp logic
    still run message by message (they do not depend on the solves), but the solves are
    vectorized: one message in :data:`ANCHOR_SPACING` is solved on its own, warm-started
    from the previous one, the others in one :meth:`ForwardKinematics.solve_batch` from the
    last anchor's pose; any message whose batch solve fails or fits badly is solved again
    the node's way, from the previous published pose. A converged solve ends within the
    tolerance of the same minimum whatever its start, so drop reasons are the node's and
    poses and covariances equal the node's within 1e-9 (twists from pose differences within
    about 2e-9 / Δt, wrenches within 1e-9 times the sum of the tensions); iteration counts,
    solve times and the number of cold starts differ.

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
    exact : bool
        Per-message path (True) or vectorized solves (False).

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
    messages = zip(names, positions, velocities, efforts, stamps_ns, fallback_stamps_ns)
    if exact:
        process = estimator.process
        return [process(*message) for message in messages], estimator.counts
    return _VectorizedRun(estimator).run(messages, count), estimator.counts


class _VectorizedRun:
    """The ``exact=False`` path of :func:`estimate_batch` (see there)."""

    def __init__(self, estimator: CableStateEstimator) -> None:
        self.est = estimator
        self.settings = estimator.settings
        # Per segment (a new one after every reset): warm start and previous output at its
        # start.
        self.start_warm = [estimator._warm]
        self.start_previous = [estimator._previous]

    def run(self, messages, count: int) -> list:
        est = self.est
        results: list = [None] * count
        admitted, where, segments = [], [], []
        for i, message in enumerate(messages):
            epoch = est._epoch
            outcome = est._admit(*message)
            if est._epoch != epoch:
                self.start_warm.append(est._warm)
                self.start_previous.append(None)
            if isinstance(outcome, Drop):
                results[i] = outcome
            else:
                admitted.append(outcome)
                where.append(i)
                segments.append(len(self.start_warm) - 1)
        solved = self._solve(admitted, segments)
        regular = _regular([entry[0] for entry in solved])
        accepted, previous = self._accept(admitted, segments, solved, regular, results, where)
        for row, result in zip(accepted, self._estimates(admitted, accepted, previous, solved)):
            results[where[row]] = result
        return results

    def _solve(self, admitted: list, segments: list) -> list:
        """Return (FkResult or None, elapsed) per admitted row, from anchors and a batch."""
        est, threshold = self.est, self.settings.residual_threshold
        solved: list = [None] * len(admitted)
        initial = np.full((len(admitted), 8), np.nan)
        warm, segment, since = None, -1, 0
        for row, item in enumerate(admitted):
            if segments[row] != segment:
                segment, since = segments[row], 0
                warm = self.start_warm[segment]
            if since % ANCHOR_SPACING == 0:
                est._warm = warm
                solved[row] = est._solve(item.lengths, item.valid) + (("anchor", warm),)
                result = solved[row][0]
                if result is not None and result.residual_rms <= threshold:
                    warm = dq.canonical(result.pose)
            elif warm is not None:
                initial[row] = warm
            since += 1
        rest = np.array([row for row in range(len(admitted)) if solved[row] is None],
                        dtype=np.intp)
        for rows, start in ((rest[np.isfinite(initial[rest, 0])], True),
                            (rest[~np.isfinite(initial[rest, 0])], False)):
            if rows.size == 0:
                continue
            began = time.perf_counter()
            batch = est._solver.solve_batch(
                np.stack([admitted[row].lengths for row in rows]),
                initial=initial[rows] if start else None,
                mask=np.stack([admitted[row].valid for row in rows]),
                stddev=self.settings.cable_length_stddev)
            elapsed = (time.perf_counter() - began) / rows.size
            for k, row in enumerate(rows):
                result = batch[k]
                if result.cold_start:
                    est.counts[Event.COLD_START] += 1
                good = _converged(result.converged, result.pose)
                solved[row] = (result if good else None, elapsed, ("batch", None))
        return solved

    def _accept(self, admitted, segments, solved, regular, results, where) -> tuple:
        """
        Walk the rows in order: re-solve failures from the last output; apply drops.

        A singular Λ (``regular`` false) is dropped here as non-finite, as the per-message
        path drops it, so that it becomes neither warm start nor previous output.
        """
        est, threshold = self.est, self.settings.residual_threshold
        accepted, previous = [], {}
        last_row, segment, warm = None, -1, None
        for row, item in enumerate(admitted):
            if segments[row] != segment:
                segment, last_row = segments[row], None
                warm = self.start_warm[segment]
            result, elapsed, (kind, start) = solved[row]
            fits = result is not None and result.residual_rms <= threshold
            if not fits and not (kind == "anchor" and start is warm):
                est._warm = warm
                result, elapsed = est._solve(item.lengths, item.valid)
                solved[row] = (result, elapsed, ("anchor", warm))
                regular[row] = _regular([result])[0]
            rejection = est._rejection(item, result, elapsed)
            if rejection is None and not regular[row]:
                rejection = est._drop(DropReason.NON_FINITE_OUTPUT, item.stamp_ns,
                                      "Λ is singular: the covariance is infinite", elapsed)
            if rejection is not None:
                results[where[row]] = rejection
                continue
            warm = dq.canonical(result.pose)
            previous[row] = last_row if last_row is not None else self.start_previous[segment]
            last_row = row
            accepted.append(row)
        self._final_state(admitted, segments, solved, accepted, previous)
        return accepted, previous

    def _final_state(self, admitted, segments, solved, accepted, previous) -> None:
        """Leave the estimator as the per-message path would after the last message."""
        est, last = self.est, len(self.start_warm) - 1
        rows = [row for row in accepted if segments[row] == last]
        if rows:
            row = rows[-1]
            pose = dq.canonical(solved[row][0].pose)
            est._warm = pose
            est._previous = (pose, admitted[row].stamp_ns,
                             self._uncertainty([solved[row][0]])[0][0])
        else:
            est._warm = self.start_warm[last]
            est._previous = self.start_previous[last]

    def _estimates(self, admitted, accepted, previous, solved) -> list:
        """Return the Estimate (or non-finite Drop) of every accepted row, vectorized."""
        est = self.est
        if not accepted:
            return []
        items = [admitted[row] for row in accepted]
        results = [solved[row][0] for row in accepted]
        poses = dq.canonical(np.stack([result.pose for result in results]))
        quaternions, positions = dq.to_quaternion_translation(poses)
        rotations = dq.rotation_matrix_from_quaternion(quaternions)
        covariances, conditions = self._uncertainty(results)
        pose_covariances = pose_covariance_to_ros(covariances, rotations)
        twists = np.zeros((len(items), 6))
        twist_covariances = np.zeros((len(items), 6, 6))
        sources: list = [None] * len(items)
        self._velocity_twists(items, poses, covariances, twists, twist_covariances, sources)
        self._pose_twists(accepted, previous, items, poses, covariances, twists,
                          twist_covariances, sources)
        known = np.array([source is not None for source in sources])
        twist_ros = np.where(known[:, None, None], twist_covariance_to_ros(twist_covariances),
                             np.diag(np.full(6, UNKNOWN_VARIANCE)))
        angular, linear = dq.velocities_from_twist(twists)
        tensions = [est._tensions(item) for item in items]
        wrench_rows = [k for k, value in enumerate(tensions) if value is not None]
        torques = np.zeros((len(items), 3))
        forces = np.zeros((len(items), 3))
        if wrench_rows:
            torque, force = dq.torque_force_from_wrench(est.robot.wrench(
                poses[wrench_rows], np.stack([tensions[k] for k in wrench_rows])))
            torques[wrench_rows], forces[wrench_rows] = torque, force
        finite = np.isfinite(
            poses.sum(axis=1) + pose_covariances.sum(axis=(1, 2)) + twists.sum(axis=1)
            + twist_ros.sum(axis=(1, 2)) + torques.sum(axis=1) + forces.sum(axis=1)
            + conditions + np.array([result.residual_rms for result in results]))
        out = []
        for k, (item, result) in enumerate(zip(items, results)):
            has_twist, has_wrench = sources[k] is not None, tensions[k] is not None
            estimate = Estimate(
                stamp_ns=item.stamp_ns, pose=poses[k], position=positions[k],
                orientation=quaternions[k], twist=twists[k] if has_twist else None,
                angular_velocity=angular[k] if has_twist else None,
                linear_velocity=linear[k] if has_twist else None, twist_source=sources[k],
                pose_covariance=pose_covariances[k], twist_covariance=twist_ros[k],
                torque=torques[k] if has_wrench else None,
                force=forces[k] if has_wrench else None,
                residual_rms=float(result.residual_rms), iterations=int(result.iterations),
                condition=float(conditions[k]), cables_used=item.valid,
                degraded=bool(result.degraded), cold_start=bool(result.cold_start),
                solve_time_s=solved[accepted[k]][1],
                residuals=np.where(item.valid, est.robot.lengths(poses[k]) - item.lengths, 0.0))
            if not finite[k]:
                out.append(est._drop(DropReason.NON_FINITE_OUTPUT, item.stamp_ns,
                                     "the estimate holds a non-finite number"))
                continue
            if estimate.degraded:
                est.counts[Event.DEGRADED] += 1
            out.append(estimate)
        return out

    def _uncertainty(self, results: list) -> tuple:
        """
        Return σ²(ΛᵀΛ)⁻¹ (A, 6, 6) and cond(Λ) (A,) of the results, as FkResult defines them.

        From one batched eigen-decomposition of their stacked ΛᵀΛ (``FkResult.gram``), as
        the per-message path does for one: infinite for a singular Λ (then dropped as
        non-finite).
        """
        values, vectors = np.linalg.eigh(np.stack([result.gram for result in results]))
        sigma = self.settings.cable_length_stddev
        regular = values[:, 0] > 0.0
        safe = np.where(regular[:, None], values, 1.0)
        transposed = np.swapaxes(vectors, -1, -2)
        covariances = (sigma * sigma) * (vectors / safe[:, None, :]) @ transposed
        covariances[~regular] = math.inf
        conditions = np.where(regular, np.sqrt(values[:, -1] / safe[:, 0]), math.inf)
        return covariances, conditions

    def _velocity_twists(self, items, poses, covariances, twists, twist_covariances,
                         sources) -> None:
        """Fill the rows whose twist comes from length rates (eq. 67)."""
        rates = [self.est._rates(item) for item in items]
        rows = [k for k, value in enumerate(rates) if value is not None]
        if not rows:
            return
        valid = np.stack([items[k].valid for k in rows])
        jacobians = self.est.robot.jacobian(poses[rows]) * valid[:, :, None]
        length_sigma = self.settings.cable_length_stddev
        gram_inverse = covariances[rows] / (length_sigma * length_sigma)
        twists[rows] = twist_from_length_rates(
            jacobians, np.stack([rates[k] for k in rows]) * valid, gram_inverse)
        sigma = self.settings.cable_velocity_stddev
        twist_covariances[rows] = sigma * sigma * gram_inverse
        for k in rows:
            sources[k] = "velocity"

    def _pose_twists(self, accepted, previous, items, poses, covariances, twists,
                     twist_covariances, sources) -> None:
        """Fill the rows whose twist comes from the previous output (Theorem 3)."""
        if self.settings.twist_source == "velocity":
            return
        position = {row: k for k, row in enumerate(accepted)}
        rows, before, before_cov, dts = [], [], [], []
        for k, row in enumerate(accepted):
            if sources[k] is not None or previous[row] is None:
                continue
            earlier = previous[row]
            if isinstance(earlier, tuple):
                pose, stamp, covariance = earlier
            else:
                j = position[earlier]
                pose, stamp, covariance = poses[j], items[j].stamp_ns, covariances[j]
            rows.append(k)
            before.append(pose)
            before_cov.append(covariance)
            dts.append((items[k].stamp_ns - stamp) * 1e-9)
        if not rows:
            return
        dt = np.array(dts)
        twists[rows] = dq.log(dq.multiply(dq.unit_inverse(np.stack(before)), poses[rows])) \
            / dt[:, None]
        twist_covariances[rows] = (covariances[rows] + np.stack(before_cov)) \
            / (dt * dt)[:, None, None]
        for k in rows:
            sources[k] = "poses"
