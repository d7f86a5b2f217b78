"""
Feed-forward cable tensions of a motion: its inverse dynamics (eq. 87), distributed.

:func:`feedforward_tensions` gives the tensions along sampled motion, :func:`actuator_forces`
what the drives apply with actuator inertia, :func:`check_feasible` refuses trajectories that
no tensions within the bounds can drive, and :class:`FeedforwardRunner` is the trajectory
runner that also knows its tensions (trajectory_node ``publish_tensions``).
"""

from typing import Any, Optional, Tuple

import numpy as np

from cdpr_dq.motion.dynamics import PlatformModel, inverse_dynamics, no_load_forces
from cdpr_dq.motion.tensions import distribute, tension_bounds
from cdpr_dq.motion.trajectory import CHECK_SAMPLES, TrajectoryError, TrajectoryRunner


def platform_model(model: Any) -> PlatformModel:
    """Return ``model`` as a PlatformModel (a CableRobot carrying the dynamics fields)."""
    return model if isinstance(model, PlatformModel) else PlatformModel.from_robot(model)


def feedforward_tensions(model: Any, poses: np.ndarray, twists: Optional[np.ndarray] = None,
                         accelerations: Optional[np.ndarray] = None,
                         min_tension: Optional[Any] = None, max_tension: Optional[Any] = None
                         ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (cable tensions (..., n) in N, feasible (...,) bool) along sampled motion.

    The wrench the cables must apply to the platform is its inverse dynamics τ = μ + Mα
    (eq. 87, platform part); the tensions are its minimum-norm distribution within the robot's
    ``min_tension``/``max_tension``.  With actuator inertia the drives must also accelerate
    the winches: :func:`actuator_forces` gives what they apply.

    Parameters
    ----------
    model : PlatformModel or CableRobot
        A robot must carry the dynamics fields (``platform_mass``, ``platform_inertia``...).
    poses : numpy.ndarray
        (..., 8) unit dual quaternions.
    twists, accelerations : numpy.ndarray, optional
        (..., 6) φ and α = φ̇ of the samples; zero (static) when omitted.
    min_tension, max_tension : float or numpy.ndarray, optional
        Bounds (N) instead of the robot's own.

    """
    model = platform_model(model)
    poses = np.asarray(poses, dtype=float)
    zero = np.zeros(poses.shape[:-1] + (6,))
    twists = zero if twists is None else np.asarray(twists, dtype=float)
    accelerations = zero if accelerations is None else np.asarray(accelerations, dtype=float)
    jac = model.robot.jacobian(poses)
    wrench = inverse_dynamics(model, poses, twists, accelerations, jacobian=jac,
                              actuators=False)
    low, high = tension_bounds(model.robot)
    result = distribute(jac, wrench, low if min_tension is None else min_tension,
                        high if max_tension is None else max_tension)
    return result.tensions, result.feasible


def actuator_forces(model: Any, poses: np.ndarray, twists: np.ndarray,
                    accelerations: np.ndarray, tensions: np.ndarray) -> np.ndarray:
    """
    Return the actuator forces f = f_0 − t (eq. 64, N, power f·ℓ̇) that move the cables.

    Each winch of no-load mass M_0 (eq. 83) is pulled out by its cable's tension t and driven
    by f: M_0 ℓ̈ = f + t, so f = f_0 − t with the no-load forces f_0 = M_0 ℓ̈ of eq. (92);
    then Λᵀ f = μ + Mα, the whole equation of motion of Theorem 1.  Without actuator inertia
    f = −t.  Shapes: poses (..., 8), twists and accelerations (..., 6), tensions (..., n).
    """
    model = platform_model(model)
    tensions = np.asarray(tensions, dtype=float)
    if model.actuator_inertia is None:
        return -tensions
    return no_load_forces(model, poses, twists, accelerations) - tensions


class TensionError(TrajectoryError):
    """
    A motion that no admissible cable tensions can produce; the message says where.

    A :class:`cdpr_dq.motion.trajectory.TrajectoryError`, so whatever rejects bad trajectories
    rejects these too.
    """


def check_feasible(model: Any, trajectory: Any, samples: int = CHECK_SAMPLES) -> None:
    """
    Raise TensionError if the tensions a trajectory needs leave [min_tension, max_tension].

    ``trajectory`` is a :class:`cdpr_dq.motion.trajectory.Trajectory` (``sample_times``,
    ``waypoints.times``, ``sample(t)`` giving pose, twist and acceleration); it is checked at
    ``samples`` equally spaced times and at every waypoint, and the message names the first
    infeasible time and how many sampled times are infeasible.
    """
    model = platform_model(model)
    times = np.union1d(trajectory.sample_times(samples), trajectory.waypoints.times)
    sample = trajectory.sample(times)
    _, feasible = feedforward_tensions(model, sample.pose, sample.twist, sample.acceleration)
    if not feasible.all():
        bad = np.flatnonzero(~feasible)
        low, high = tension_bounds(model.robot)
        raise TensionError(
            f'no cable tensions within [{low:g}, {high:g}] N produce the motion at '
            f't = {times[bad[0]]:.3f} s ({bad.size} of {times.size} sampled times infeasible)')


class FeedforwardRunner(TrajectoryRunner):
    """
    A trajectory runner that also knows the tensions of the motion.

    A :class:`cdpr_dq.motion.trajectory.TrajectoryRunner` subclass.

    Every trajectory it builds must pass :func:`check_feasible` (a :class:`TensionError`,
    which is a TrajectoryError, rejects it like any other bad trajectory), and
    :meth:`tensions` gives the feed-forward tensions of a setpoint.

    Parameters
    ----------
    model : PlatformModel or CableRobot
        Mass properties, cables and tension bounds (a robot must carry the dynamics fields).
    mode, boundary, ramp, start_from_current, robot, min_cable_length, max_cable_length
        As for TrajectoryRunner; ``robot`` defaults to the model's.
    check_samples : int
        Sampled times of the feasibility check.

    """

    def __init__(self, model: Any, mode: str = 'separate', boundary: str = 'natural',
                 ramp: bool = True, start_from_current: bool = False, robot: Any = None,
                 min_cable_length: Optional[float] = None,
                 max_cable_length: Optional[float] = None,
                 check_samples: int = CHECK_SAMPLES) -> None:
        """Keep the model; the rest goes to TrajectoryRunner."""
        self.model = platform_model(model)
        super().__init__(mode, boundary, ramp, start_from_current,
                         self.model.robot if robot is None else robot, min_cable_length,
                         max_cable_length)
        self.check_samples = check_samples

    def build(self, waypoints: Any) -> Any:
        """Return the checked trajectory (raises TrajectoryError, TensionError included)."""
        trajectory = super().build(waypoints)
        check_feasible(self.model, trajectory, self.check_samples)
        return trajectory

    def tensions(self, sample: Any) -> np.ndarray:
        """Return the feed-forward cable tensions of a setpoint, (n,) N."""
        tensions, _ = feedforward_tensions(self.model, sample.pose, sample.twist,
                                           sample.acceleration)
        return tensions

    def stretching_tensions(self, sample: Any) -> np.ndarray:
        """Return the feed-forward tensions, which stretch elastic cables (see tensions)."""
        return self.tensions(sample)
