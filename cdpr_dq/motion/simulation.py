"""
A simulated cable robot: ground-truth platform motion and the cable measurements it gives.

Two uses share this module: :func:`simulate_trajectory` samples a whole trajectory at once
(``cdpr-dq simulate`` writes it to a bag), and :class:`SimulatedRobot` steps a platform that
follows pose setpoints in real time (``sim_node``).  Measurements are what a robot's drives
report in a sensor_msgs/JointState: the winch readings that pay the cables out (the inverse
kinematics of the full cable model, :meth:`cdpr_dq.model.robot.CableRobot.winch_readings`: the
lengths over swivelling pulleys, unstretched by the tensions on elastic cables, in the
readings' units) and their rates (Λφ, eq. 66-67, the same way), each with independent Gaussian
noise on the unstretched length (m and m/s), and the cable tensions when they are known.
Elastic cables are stretched by the feed-forward tensions of the motion (the platform's
weight and inertia over the cables, :func:`cdpr_dq.motion.feedforward.feedforward_tensions`), or by
the dynamic follower's own.

The platform's motion comes from a *motion model*: :class:`KinematicFollower` (the default)
moves the pose towards the setpoint with a first-order lag, ignoring forces.  A model is any
object with ``step(pose, setpoint, dt) -> (pose, twist)``, so a model that integrates the
platform dynamics can be passed to :class:`SimulatedRobot` without changing the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.model.inputs import MAX_SAMPLES
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.trajectory import Trajectory

NS = 1_000_000_000
DEFAULT_START_NS = 1_700_000_000 * NS
"""Stamp of the first simulated sample unless told otherwise (fixed, so bags reproduce)."""


@dataclass(frozen=True)
class Measurements:
    """
    Simulated samples, one row per sample time.

    Attributes
    ----------
    stamps_ns : ndarray (N,) int64
        Sample stamps, ns.
    poses : ndarray (N, 8)
        True platform poses (unit dual quaternions, platform to world).
    twists : ndarray (N, 6)
        True body twists φ = ½w + ½εv (eq. 32), platform frame.
    lengths : ndarray (N, n)
        Measured winch readings (true readings plus noise): cable lengths in metres for a
        robot without position scales.
    velocities : ndarray (N, n)
        Their rates (true rates plus noise).
    tensions : ndarray (N, n) or None
        The true cable tensions, N, where the robot's cables are elastic (else None).

    """

    stamps_ns: np.ndarray
    poses: np.ndarray
    twists: np.ndarray
    lengths: np.ndarray
    velocities: np.ndarray
    tensions: Optional[np.ndarray] = None


def sample_times(trajectory: Trajectory, rate_hz: float) -> np.ndarray:
    """
    Return the times t_0, t_0 + 1/rate, ... up to t_n of a trajectory, s.

    Raises
    ------
    ValueError
        A rate that is not a finite number > 0, or one that gives more than MAX_SAMPLES
        samples.

    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f'rate: must be a finite number > 0 Hz, got {rate_hz!r}')
    samples = trajectory.duration * rate_hz
    if not samples < MAX_SAMPLES:
        raise ValueError(f'rate: {rate_hz:g} Hz over {trajectory.duration:g} s gives '
                         f'{samples:.3g} samples, more than the {MAX_SAMPLES} one run holds')
    count = int(math.floor(samples + 1e-9)) + 1
    return trajectory.start + np.arange(count) / rate_hz


def noisy(values: np.ndarray, stddev: float, rng: np.random.Generator) -> np.ndarray:
    """Return ``values`` plus independent Gaussian noise of standard deviation ``stddev``."""
    if stddev == 0:
        return np.array(values, dtype=float)
    return values + rng.normal(0.0, stddev, np.shape(values))


def elastic(robot: CableRobot) -> bool:
    """Return whether some cable of ``robot`` stretches (has a stiffness)."""
    return robot.cable_stiffness is not None and bool(np.any(robot.cable_stiffness > 0))


def stretching_tensions(robot: CableRobot, poses: np.ndarray, twists: np.ndarray,
                        accelerations: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
    """
    Return the tensions (..., n) that stretch elastic cables along motion, or None if rigid.

    The feed-forward tensions of the motion
    (:func:`cdpr_dq.motion.feedforward.feedforward_tensions`), which need the platform's mass
    properties (a ValueError names the missing key).
    """
    if not elastic(robot):
        return None
    from cdpr_dq.motion.dynamics import PlatformModel
    from cdpr_dq.motion.feedforward import feedforward_tensions
    tensions, _ = feedforward_tensions(PlatformModel.from_robot(robot), poses, twists,
                                       accelerations)
    return tensions


def measured_readings(robot: CableRobot, poses: np.ndarray, twists: np.ndarray,
                      tensions: Optional[np.ndarray], length_noise: float,
                      velocity_noise: float, rng: np.random.Generator) -> tuple:
    """
    Return noisy winch readings and rates (..., n) at poses moving with twists.

    The noise (m, m/s) is on the unstretched lengths, so on the readings it is divided by
    the position scales.
    """
    readings = robot.winch_readings(poses, tensions)
    rates = robot.winch_rates(poses, twists, tensions)
    scales = robot.position_scales if robot.position_scales is not None else 1.0
    return (readings + noisy(np.zeros(readings.shape), length_noise, rng) / scales,
            rates + noisy(np.zeros(rates.shape), velocity_noise, rng) / scales)


def _check_stddev(key: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f'{key}: must be a finite number >= 0, got {value!r}')


def simulate_trajectory(robot: CableRobot, trajectory: Trajectory, rate_hz: float,
                        length_noise: float = 0.0, velocity_noise: float = 0.0,
                        seed: Optional[int] = None,
                        start_ns: int = DEFAULT_START_NS) -> Measurements:
    """
    Sample a trajectory at ``rate_hz`` and return the true motion and noisy measurements.

    Parameters
    ----------
    robot : CableRobot
        The robot whose cables are measured.
    trajectory : Trajectory
        The platform motion.
    rate_hz : float
        Sample rate, Hz.
    length_noise, velocity_noise : float
        Standard deviations of the length (m) and length-rate (m/s) noise, >= 0.
    seed : int, optional
        Seed of the noise generator (None: fresh entropy).
    start_ns : int
        Stamp of the sample at t_0, ns.

    """
    _check_stddev('noise', length_noise)
    _check_stddev('velocity_noise', velocity_noise)
    times = sample_times(trajectory, rate_hz)
    sample = trajectory.sample(times)
    tensions = stretching_tensions(robot, sample.pose, sample.twist, sample.acceleration)
    rng = np.random.default_rng(seed)
    readings, rates = measured_readings(robot, sample.pose, sample.twist, tensions,
                                        length_noise, velocity_noise, rng)
    stamps = start_ns + np.round((times - trajectory.start) * NS).astype(np.int64)
    return Measurements(stamps, sample.pose, sample.twist, readings, rates, tensions)


class KinematicFollower:
    """
    Move the pose towards the setpoint with a first-order lag of ``time_constant`` s.

    Over a step Δt the pose moves the fraction k = 1 − exp(−Δt/τ) of the way along the screw
    from the pose to the setpoint: η ← η (η̄ η_sp)^k (eq. 93 with u = k); τ = 0 jumps to the
    setpoint.  The twist is the constant body twist of that step, φ = k log(η̄ η_sp) / Δt.
    """

    def __init__(self, time_constant: float = 0.0) -> None:
        """Store τ (s, >= 0)."""
        _check_stddev('time_constant', time_constant)
        self.time_constant = float(time_constant)

    def step(self, pose: np.ndarray, setpoint: np.ndarray,
             dt: float) -> Tuple[np.ndarray, np.ndarray]:
        """Return (pose after ``dt`` s, body twist over the step)."""
        fraction = 1.0 if self.time_constant == 0 else -math.expm1(-dt / self.time_constant)
        screw = dq.log(dq.multiply(dq.conjugate(pose), setpoint))
        moved = dq.normalize(dq.multiply(pose, dq.exp(fraction * screw)))
        return moved, fraction * screw / dt


class SimulatedRobot:
    """
    A platform that follows setpoints and reports noisy cable lengths and rates.

    Parameters
    ----------
    robot : CableRobot
        The cable robot.
    initial_pose : ndarray (8,)
        Starting pose (unit dual quaternion).
    model : object, optional
        Motion model with ``step(pose, setpoint, dt) -> (pose, twist)``;
        :class:`KinematicFollower` with no lag by default.
    length_noise, velocity_noise : float
        Standard deviations of the measurement noise, m and m/s.
    seed : int, optional
        Seed of the noise generator.

    """

    def __init__(self, robot: CableRobot, initial_pose: np.ndarray, model: object = None,
                 length_noise: float = 0.0, velocity_noise: float = 0.0,
                 seed: Optional[int] = None) -> None:
        """Start at rest at ``initial_pose`` with the setpoint there."""
        _check_stddev('length_noise', length_noise)
        _check_stddev('velocity_noise', velocity_noise)
        self.robot = robot
        self.model = model if model is not None else KinematicFollower()
        self.pose = dq.normalize(np.asarray(initial_pose, dtype=float))
        self.twist = np.zeros(6)
        self.setpoint = self.pose.copy()
        self.length_noise = float(length_noise)
        self.velocity_noise = float(velocity_noise)
        self._rng = np.random.default_rng(seed)

    def set_setpoint(self, pose: np.ndarray) -> None:
        """Command a new pose (unit dual quaternion (8,))."""
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (8,) or not np.all(np.isfinite(pose)):
            raise ValueError('setpoint: must be 8 finite numbers (a dual quaternion)')
        self.setpoint = dq.normalize(pose)

    def step(self, dt: float) -> None:
        """Advance the platform by ``dt`` s (> 0) towards the setpoint."""
        if not dt > 0:
            raise ValueError(f'dt: must be > 0 s, got {dt!r}')
        self.pose, self.twist = self.model.step(self.pose, self.setpoint, dt)

    def measure(self) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """
        Return noisy winch readings (n,), their rates (n,) and the tensions at this state.

        The tensions (N) are the motion model's when it has them (``tensions``, as the
        dynamic follower), else the static ones for elastic cables, else None.
        """
        tensions = getattr(self.model, 'tensions', None)
        if tensions is None:
            tensions = stretching_tensions(self.robot, self.pose, np.zeros(6))
        readings, rates = measured_readings(self.robot, self.pose, self.twist, tensions,
                                            self.length_noise, self.velocity_noise, self._rng)
        return readings, rates, tensions
