"""
Cable-length control under the dynamics: tensions that pull the platform onto its set-point.

:func:`length_control_tensions` is a static distribution plus stiffness and damping on the
cable lengths; :class:`DynamicFollower`, sim_node's ``dynamics`` motion model, integrates the
platform under them.
"""

import math
from typing import Any, Optional, Tuple

import numpy as np

from cdpr_dq.motion.dynamics import inverse_dynamics
from cdpr_dq.motion.feedforward import platform_model
from cdpr_dq.motion.tensions import distribute, tension_bounds


def length_control_tensions(model: Any, pose: np.ndarray, twist: np.ndarray,
                            target_lengths: np.ndarray,
                            target_rates: Optional[np.ndarray] = None,
                            stiffness: float = 2.0e4, damping: float = 1.0e3,
                            preload: Optional[float] = None) -> np.ndarray:
    """
    Return the tensions (n,) of a simple cable-length controller, N, within the bounds.

    t = t_static + K (ℓ − ℓ*) + D (ℓ̇ − ℓ̇*), clipped to [min_tension, max_tension]: a cable
    longer than its set-point pulls harder.  t_static is the minimum-norm distribution holding
    the platform against gravity at the current pose, with every tension at least ``preload``
    (N; default ``min_tension``) where that is feasible, so that a fully constrained robot
    stays stiff in every direction.

    Parameters
    ----------
    model : PlatformModel or CableRobot
        Mass properties and cables (a robot must carry the dynamics fields).
    pose, twist : numpy.ndarray
        (8,) and (6,) current state.
    target_lengths, target_rates : numpy.ndarray
        (n,) cable-length set-points (m, as ``robot.lengths``) and their rates (m/s).
    stiffness, damping : float
        K (N/m) and D (N·s/m) per cable.
    preload : float, optional
        Least static tension, N (applied only where feasible).

    """
    model = platform_model(model)
    robot = model.robot
    jac = np.asarray(robot.jacobian(pose), dtype=float)
    lengths = np.asarray(robot.lengths(pose), dtype=float)
    rates = jac @ np.asarray(twist, dtype=float)
    target_rates = np.zeros_like(rates) if target_rates is None else target_rates
    low, high = tension_bounds(robot)
    weight = inverse_dynamics(model, pose, np.zeros(6), np.zeros(6), jacobian=jac)
    static = distribute(jac, weight, low if preload is None else min(max(low, preload), high),
                        high)
    if not static.feasible and preload is not None:
        static = distribute(jac, weight, low, high)
    command = (static.tensions + stiffness * (lengths - np.asarray(target_lengths))
               + damping * (rates - np.asarray(target_rates)))
    return np.clip(command, low, high)


class DynamicFollower:
    """
    Motion model of a simulated robot: the platform moves by its dynamics under cable tensions.

    Each cable is driven by the length controller of :func:`length_control_tensions` toward the
    set-point pose's cable lengths (their rate estimated from successive set-points); the
    platform then moves by :class:`cdpr_dq.motion.dynamics.Simulator`, the controller running every
    ``max_step`` s at most.  The gains follow from the platform mass m and the cable count n:
    K = 3 m ω² / n and D = 6 ζ m ω / n per cable (about m ω² and 2 ζ m ω for translations of a
    well spread robot).  Same interface as :class:`cdpr_dq.motion.simulation.KinematicFollower`:
    ``step(pose, setpoint, dt) -> (pose, twist)``.

    Parameters
    ----------
    model : PlatformModel or CableRobot
        Mass properties and cables (a robot must carry the dynamics fields).
    bandwidth : float
        ω, rad/s, > 0.
    damping_ratio : float
        ζ, > 0.
    max_step : float
        Longest integration and control step, s, > 0.
    preload : float, optional
        Least static tension, N (default: a tenth of the way from ``min_tension`` to
        ``max_tension``, or ``min_tension`` when unbounded).

    """

    def __init__(self, model: Any, bandwidth: float = 20.0, damping_ratio: float = 1.0,
                 max_step: float = 2e-3, preload: Optional[float] = None) -> None:
        """Check the gains; the state starts at rest where the first step finds the platform."""
        self.model = platform_model(model)
        for name, value in (('bandwidth', bandwidth), ('damping_ratio', damping_ratio),
                            ('max_step', max_step)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name}: must be a finite number > 0, got {value!r}')
        n = self.model.robot.n
        self.stiffness = 3.0 * self.model.mass * bandwidth ** 2 / n
        self.damping = 6.0 * damping_ratio * self.model.mass * bandwidth / n
        self.max_step = float(max_step)
        low, high = tension_bounds(self.model.robot)
        self.preload = (low + 0.1 * (high - low) if math.isfinite(high) else low) \
            if preload is None else float(preload)
        self.simulator: Optional[Any] = None
        self.tensions = np.zeros(n)
        self._previous_target: Optional[np.ndarray] = None

    def step(self, pose: np.ndarray, setpoint: np.ndarray,
             dt: float) -> Tuple[np.ndarray, np.ndarray]:
        """Return (pose after ``dt`` s, body twist at its end) moving toward ``setpoint``."""
        from cdpr_dq.motion.dynamics import Simulator
        pose = np.asarray(pose, dtype=float)
        if self.simulator is None or not np.array_equal(pose, self.simulator.pose):
            twist = None if self.simulator is None else self.simulator.twist
            self.simulator = Simulator(self.model, pose, twist)
        robot = self.model.robot
        target = robot.lengths(setpoint)
        previous = target if self._previous_target is None else self._previous_target
        rates = (target - previous) / dt
        self._previous_target = target
        steps = max(1, int(math.ceil(dt / self.max_step - 1e-9)))
        sim = self.simulator
        for k in range(steps):
            # the set-point lengths move on linearly over the interval
            lengths = previous + (target - previous) * (k + 1) / steps
            self.tensions = length_control_tensions(self.model, sim.pose, sim.twist, lengths,
                                                    rates, self.stiffness, self.damping,
                                                    self.preload)
            sim.step(self.tensions, dt / steps)
        return sim.pose.copy(), sim.twist.copy()
