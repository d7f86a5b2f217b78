"""
Inverse dynamics plus tension distribution per trajectory sample (``cdpr_dq.motion.tensions``).

A planned trajectory of the chosen robot (``--robot``, default CoGiRo with its published mass
properties and 100..5000 N bounds) is sampled at ``--samples`` times. Timed, as medians of
``--repeat`` runs: :func:`cdpr_dq.motion.feedforward.feedforward_tensions` on one sample per call
(a loop of ``--calls`` calls) and on all samples at once, with the batched stages (Λ, inverse
dynamics, distribution) separately, both for the robot's own bounds and for a raised minimum
tension (the 20th percentile of the unbounded least-norm tensions) under which many samples need
the active-set search (``active_bounds_fraction``) and some have no feasible distribution.
Baseline, in the same process: the same inverse dynamics, then ``scipy.optimize.lsq_linear``
(bounded least squares, the balance enforced by a weight of 1e4) on each of ``--baseline-samples``
samples; ``vs_lsq_linear`` is its time per sample over ours.
Issue targets: at most 200 µs per single sample, at least 50,000 samples/s batched.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cdpr_dq.motion import dynamics as dyn
from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.motion import feedforward
from cdpr_dq.motion import tensions as ten
from cdpr_dq.bench.robots import robot_named
from cdpr_dq.bench.timing import median_seconds

SINGLE_US_TARGET = 200.0
BATCHED_PER_S_TARGET = 50_000.0
BALANCE_WEIGHT = 1e4
RAISED_PERCENTILE = 20.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark options (all with defaults)."""
    parser.add_argument('--robot', default='cogiro',
                        help='shipped robot file name (cogiro, lab_frame) or a path to one '
                             '(default: %(default)s)')
    parser.add_argument('--samples', type=int, default=20_000,
                        help='trajectory samples of the batched timing (default: %(default)s)')
    parser.add_argument('--calls', type=int, default=2_000,
                        help='single-sample calls per timing (default: %(default)s)')
    parser.add_argument('--baseline-samples', type=int, default=300,
                        help='samples solved by the scipy baseline (default: %(default)s)')
    parser.add_argument('--repeat', type=int, default=5,
                        help='timings to take the median of (default: %(default)s)')


def _check(args: argparse.Namespace) -> None:
    from cdpr_dq.cli.errors import CliError
    for name in ('samples', 'calls', 'baseline_samples', 'repeat'):
        if getattr(args, name) < 1:
            raise CliError(f'--{name.replace("_", "-")} must be at least 1, '
                           f'got {getattr(args, name)}')


def _trajectory(model: dyn.PlatformModel):
    from cdpr_dq.motion.trajectory import Trajectory
    from cdpr_dq.motion.waypoints import make_waypoints
    robot = model.robot
    if robot.workspace_min is not None:
        low, high = robot.workspace_min, robot.workspace_max
    else:
        centre = robot.frame_anchors.mean(axis=0)
        low, high = centre - 0.5, centre + 0.5
    centre, half = 0.5 * (low + high), 0.5 * (high - low)
    # a loop through four points at a third of the workspace, yawing and tilting a little
    corners = np.array([[0, 0, 0], [1, 0, 0.5], [1, 1, -0.5], [0, 1, 0], [-1, 0, 0.3],
                        [0, 0, 0]], dtype=float)
    positions = centre + corners * half / 3.0
    angles = np.linspace(0.0, 1.0, len(corners))[:, None] * [0.05, -0.05, 0.3]
    quaternions = dq.quaternion_from_rpy(angles[:, 0], angles[:, 1], angles[:, 2])
    times = np.linspace(0.0, 20.0, len(corners))
    return Trajectory(make_waypoints(times, quaternions, positions))


def _baseline(model, poses, twists, accelerations, low, high):
    # inverse dynamics as ours, then bounded least squares on [W Λᵀ; I] t ≈ [−W τ; 0]
    from scipy.optimize import lsq_linear
    out = np.empty((poses.shape[0], model.robot.n))
    eye = np.eye(model.robot.n)
    upper = high if np.isfinite(high) else np.inf
    for k in range(poses.shape[0]):
        jac = model.robot.jacobian(poses[k])
        tau = dyn.inverse_dynamics(model, poses[k], twists[k], accelerations[k], jacobian=jac,
                                   actuators=False)
        matrix = np.vstack([BALANCE_WEIGHT * jac.T, eye])
        rhs = np.r_[-BALANCE_WEIGHT * tau, np.zeros(model.robot.n)]
        out[k] = lsq_linear(matrix, rhs, bounds=(low, upper), method='bvls').x
    return out


def _case(model, sample, args, low, high) -> dict:
    poses, twists, accelerations = sample
    calls = min(args.calls, poses.shape[0])

    def loop() -> None:
        for k in range(calls):
            feedforward.feedforward_tensions(model, poses[k], twists[k], accelerations[k], low,
                                             high)

    single_s = median_seconds(loop, args.repeat) / calls
    jac = model.robot.jacobian(poses)
    wrench = dyn.inverse_dynamics(model, poses, twists, accelerations, jacobian=jac,
                                  actuators=False)
    result = ten.distribute(jac, wrench, low, high)
    stages = {
        'jacobian': median_seconds(lambda: model.robot.jacobian(poses), args.repeat),
        'inverse_dynamics': median_seconds(
            lambda: dyn.inverse_dynamics(model, poses, twists, accelerations, jacobian=jac,
                                         actuators=False),
            args.repeat),
        'distribute': median_seconds(lambda: ten.distribute(jac, wrench, low, high),
                                     args.repeat),
    }
    batched_s = median_seconds(
        lambda: feedforward.feedforward_tensions(model, poses, twists, accelerations, low, high),
        args.repeat)
    free = (np.linalg.pinv(np.swapaxes(jac, -1, -2)) @ -wrench[..., None])[..., 0]
    active = np.any((free < low) | (free > high), axis=-1)
    out = {
        'min_tension_N': low,
        'active_bounds_fraction': float(active.mean()),
        'max_tension_N': high,
        'feasible_fraction': float(result.feasible.mean()),
        'max_residual_feasible': float(result.residual[result.feasible].max(initial=0.0)),
        'single_us_per_sample': 1e6 * single_s,
        'batched_samples_per_s': poses.shape[0] / batched_s,
        'batched_us_per_sample': 1e6 * batched_s / poses.shape[0],
        'batched_stages_us_per_sample': {name: 1e6 * seconds / poses.shape[0]
                                         for name, seconds in stages.items()},
    }
    return out, result


def run(args: argparse.Namespace) -> dict:
    """Time inverse dynamics plus tension distribution and the scipy baseline."""
    _check(args)
    model = dyn.PlatformModel.from_robot(robot_named(args.robot))
    trajectory = _trajectory(model)
    sample = trajectory.sample(trajectory.sample_times(args.samples))
    low, high = ten.tension_bounds(model.robot)
    cases, results = {}, {}
    cases['robot bounds'], results['robot bounds'] = _case(model, sample, args, low, high)
    # a minimum tension above a fifth of the unbounded least-norm tensions t_p = (Λᵀ)⁺(−τ)
    jac = model.robot.jacobian(sample.pose)
    wrench = dyn.inverse_dynamics(model, sample.pose, sample.twist, sample.acceleration,
                                  actuators=False)
    free = (np.linalg.pinv(np.swapaxes(jac, -1, -2)) @ -wrench[..., None])[..., 0]
    raised = max(low, float(np.percentile(free, RAISED_PERCENTILE)))
    cases['raised min tension'], results['raised min tension'] = _case(
        model, sample, args, raised, high)
    out = {'robot': args.robot, 'samples': args.samples, 'calls': args.calls,
           'repeat': args.repeat, 'cases': cases}
    out['baseline'] = _baseline_results(model, sample, args, low, high,
                                        results['robot bounds'], cases['robot bounds'])
    single_us = cases['robot bounds']['single_us_per_sample']
    rate = cases['robot bounds']['batched_samples_per_s']
    out['targets'] = {
        'single us per sample': {'measured': single_us, 'target': SINGLE_US_TARGET,
                                 'met': bool(single_us <= SINGLE_US_TARGET)},
        'batched samples/s': {'measured': rate, 'target': BATCHED_PER_S_TARGET,
                              'met': bool(rate >= BATCHED_PER_S_TARGET)},
    }
    return out


def _baseline_results(model, sample, args, low, high, result, case) -> dict:
    try:
        import scipy  # noqa: F401
    except ImportError:
        return {'skipped': 'scipy is not installed (pip install .[bench])'}
    count = min(args.baseline_samples, sample.pose.shape[0])
    parts = tuple(x[:count] for x in sample)
    start = time.perf_counter()
    reference = _baseline(model, *parts, low, high)
    seconds = (time.perf_counter() - start) / count
    feasible = result.feasible[:count]
    gap = np.abs(reference[feasible] - result.tensions[:count][feasible])
    return {
        'method': 'scipy.optimize.lsq_linear (bvls) per sample, balance weight 1e4',
        'samples': count,
        'us_per_sample': 1e6 * seconds,
        'vs_lsq_linear_single': 1e6 * seconds / case['single_us_per_sample'],
        'vs_lsq_linear_batched': 1e6 * seconds / case['batched_us_per_sample'],
        'max_tension_difference_N': float(gap.max()) if gap.size else None,
    }
