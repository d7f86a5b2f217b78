"""
Calibration from simulated recordings: recovered parameters, estimator errors, run time.

For the lab robot and CoGiRo a true robot is drawn from the shipped file (``--seed``): every
frame and platform anchor moved by up to ±``--anchor-error`` per axis, every length offset by
up to ±``--offset-error`` (uniform). A tour through ``--waypoints`` random poses of the inner
workspace (rotations up to ±20° for the lab robot, ±15° for CoGiRo) is simulated with the
true robot's full cable model at ``--rate`` Hz
(:func:`cdpr_dq.motion.simulation.simulate_trajectory`: CoGiRo's swivelling pulleys, winch position
scales and elastic cables stretched by the feed-forward tensions of the motion, recorded as
efforts) with ``--noise`` m of length noise and written to a bag, which is read back as
``cdpr-dq calibrate`` reads it; ``--poses`` well-spread poses are calibrated from the shipped
(nominal) file in four cases: with the truth topic and without, each with
every perturbed parameter free and with the command's default ``--free``.

Reported per case: the largest error of the calibrated offsets and anchors against the truth
(the anchors' identifiable part: without a truth the common shift and rotation of each anchor
set are held at the nominal values, so that part of the perturbation is not recoverable and
is taken out), the largest error over its standard deviation from the fit covariance, the
estimator's pose errors (RMS, on a second tour simulated the same way, estimated by
:func:`cdpr_dq.estimation.estimator.estimate_batch` as fk_node would, with the nominal and with the
calibrated robot) and their ratio, and the run time (``fit_s``: the least-squares fit;
``total_s``: reading the bag, choosing the poses and their forward kinematics, the fit;
medians of ``--repeat`` runs).
Issue targets: offsets within 0.2 mm, anchors within 1 mm where identifiable, pose RMS >= 10x
lower after calibration.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from cdpr_dq.estimation import calibration
from cdpr_dq.algebra import dualquat as dq

ROBOTS = {
    # name: (fractions of the workspace half-extents of the calibration tour and of the
    # estimator check, largest roll, pitch and yaw in degrees)
    'lab_frame': (0.95, 0.8, 20.0),
    'cogiro': (0.6, 0.5, 15.0),
}
CASES = (
    ('truth, all perturbed free', True, ('length_offsets', 'frame_anchors', 'platform_anchors')),
    ('truth, default free', True, None),
    ('no truth, all perturbed free', False,
     ('length_offsets', 'frame_anchors', 'platform_anchors')),
    ('no truth, default free', False, None),
)
OFFSET_TARGET_MM = 0.2
ANCHOR_TARGET_MM = 1.0
POSE_RATIO_TARGET = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark options (all with defaults)."""
    parser.add_argument('--robots', default='lab_frame,cogiro',
                        help='comma-separated shipped robots (default: %(default)s)')
    parser.add_argument('--poses', type=int, default=500,
                        help='well-spread poses calibrated (default: %(default)s)')
    parser.add_argument('--waypoints', type=int, default=80,
                        help='random waypoints of the simulated tour (default: %(default)s)')
    parser.add_argument('--rate', type=float, default=20.0,
                        help='sample rate of the tour, Hz (default: %(default)s)')
    parser.add_argument('--noise', type=float, default=1e-4,
                        help='length noise, m (default: %(default)s)')
    parser.add_argument('--anchor-error', type=float, default=5e-3,
                        help='largest anchor perturbation per axis, m (default: %(default)s)')
    parser.add_argument('--offset-error', type=float, default=0.02,
                        help='largest length-offset perturbation, m (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=1, help='seed (default: %(default)s)')
    parser.add_argument('--repeat', type=int, default=3,
                        help='calibrations per case whose median times are reported (the '
                             'results are the same every time; default: %(default)s)')


def _check(args: argparse.Namespace) -> None:
    from cdpr_dq.cli.errors import CliError
    unknown = [name for name in args.robots.split(',') if name not in ROBOTS]
    if unknown:
        raise CliError(f'--robots: unknown {", ".join(unknown)} (known: {", ".join(ROBOTS)})')
    if args.repeat < 1:
        raise CliError(f'--repeat must be at least 1, got {args.repeat}')
    for name in ('poses', 'waypoints'):
        if getattr(args, name) < 2:
            raise CliError(f'--{name} must be at least 2, got {getattr(args, name)}')
    for name in ('rate', 'noise', 'anchor_error', 'offset_error'):
        value = getattr(args, name)
        if not (np.isfinite(value) and value >= 0.0) or (name == 'rate' and value <= 0.0):
            raise CliError(f'--{name.replace("_", "-")} must be a finite number '
                           f'{"> 0" if name == "rate" else ">= 0"}, got {value}')


def tour(robot, count: int, fraction: float, max_angle_deg: float, seed: int,
         step_s: float = 2.0):
    """
    Return waypoints through ``count`` random poses that excite every parameter direction.

    Positions uniform in the workspace box shrunk to ``fraction`` of its half-extents about
    its centre, roll, pitch and yaw uniform in ±``max_angle_deg``, one every ``step_s`` s.
    """
    from cdpr_dq.motion.waypoints import make_waypoints
    rng = np.random.default_rng(seed)
    low, high = robot.workspace_min, robot.workspace_max
    centre, half = 0.5 * (low + high), 0.5 * (high - low) * fraction
    positions = rng.uniform(centre - half, centre + half, (count, 3))
    angles = np.radians(rng.uniform(-max_angle_deg, max_angle_deg, (count, 3)))
    quaternions = dq.quaternion_from_rpy(angles[:, 0], angles[:, 1], angles[:, 2])
    return make_waypoints(np.arange(count) * step_s, quaternions, positions)


def perturbed(robot, anchor_error: float, offset_error: float, seed: int):
    """Return ``robot`` with anchors and length offsets moved by uniform random amounts."""
    rng = np.random.default_rng(seed)
    n = robot.n
    return dataclasses.replace(
        robot,
        frame_anchors=robot.frame_anchors + rng.uniform(-anchor_error, anchor_error, (n, 3)),
        platform_anchors=robot.platform_anchors + rng.uniform(-anchor_error, anchor_error,
                                                              (n, 3)),
        length_offsets=robot.length_offsets + rng.uniform(-offset_error, offset_error, n))


def _simulate(robot, waypoints, rate: float, noise: float, seed: int, path: Path) -> None:
    from cdpr_dq.cli.simulate import write_bag
    from cdpr_dq.motion.simulation import simulate_trajectory
    from cdpr_dq.motion.trajectory import Trajectory
    measurements = simulate_trajectory(robot, Trajectory(waypoints), rate, noise, 0.0, seed)
    write_bag(path, robot.cable_names, measurements, with_velocities=False,
              with_efforts=measurements.tensions is not None)


def _check_samples(nominal, fraction: float, angle: float, seed: int):
    """
    Return the poses, twists and accelerations of a second tour (30 waypoints, 10 Hz).

    Only the samples 2 cm inside the workspace: the spline overshoots its waypoints, and
    the estimator holds positions within the bounds.
    """
    from cdpr_dq.motion.simulation import sample_times
    from cdpr_dq.motion.trajectory import Trajectory
    trajectory = Trajectory(tour(nominal, 30, fraction, angle, seed))
    sample = trajectory.sample(sample_times(trajectory, 10.0))
    inside = nominal.in_workspace(sample.pose, margin=-0.02)
    return sample.pose[inside], sample.twist[inside], sample.acceleration[inside]


def check_readings(true_robot, samples: tuple, noise: float, seed: int) -> tuple:
    """
    Return (poses, readings, tensions or None) of the true robot at the check samples.

    Measured as :func:`cdpr_dq.motion.simulation.simulate_trajectory` measures: the full cable
    model,
    elastic cables stretched by the motion's feed-forward tensions, ``noise`` m on the lengths.
    """
    from cdpr_dq.motion.simulation import measured_readings, stretching_tensions
    poses, twists, accelerations = samples
    tensions = stretching_tensions(true_robot, poses, twists, accelerations)
    readings, _ = measured_readings(true_robot, poses, twists, tensions, noise, 0.0,
                                    np.random.default_rng(seed))
    return poses, readings, tensions


def _pose_errors(robot, check: tuple, noise: float) -> tuple:
    """
    Return the RMS position (mm) and orientation (deg) errors of the estimator with ``robot``.

    The readings (and tensions) of :func:`check_readings` estimated in order by
    :func:`cdpr_dq.estimation.estimator.estimate_batch` as fk_node would (warm starts; the tensions
    stretch elastic cables), at σ = ``noise`` and with no residual threshold (the nominal
    robot's residuals are centimetres). Fault isolation is off: the figure is the error of
    the geometry, not of cables excluded for disagreeing with it (the node, on a robot this
    far off, would flag faults). A dropped message is an error.
    """
    from cdpr_dq.estimation.estimator import Estimate, EstimatorSettings, estimate_batch
    poses, readings, tensions = check
    settings = EstimatorSettings(residual_threshold=1.0, cable_length_stddev=max(noise, 1e-6),
                                 fault_isolation=False)
    results, _ = estimate_batch(robot, settings, [robot.cable_names] * len(poses), readings,
                                efforts=tensions,
                                stamps_ns=np.arange(1, len(poses) + 1) * 100_000_000)
    dropped = sum(not isinstance(result, Estimate) for result in results)
    if dropped:
        raise RuntimeError(f'bench calibrate: the estimator dropped {dropped} of '
                           f'{len(results)} check messages')
    estimate = np.array([result.pose for result in results])
    position = np.linalg.norm(dq.translation(estimate) - dq.translation(poses), axis=1)
    dot = np.abs(np.sum(estimate[:, :4] * poses[:, :4], axis=1))
    angle = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
    return (float(np.sqrt(np.mean(position ** 2)) * 1e3),
            float(np.degrees(np.sqrt(np.mean(angle ** 2)))))


def _rigid_fit(source: np.ndarray, target: np.ndarray) -> tuple:
    """Return (R, t) minimizing Σ |R s_i + t − t_i|² (Kabsch)."""
    mean_s, mean_t = source.mean(axis=0), target.mean(axis=0)
    left, _, right = np.linalg.svd((target - mean_t).T @ (source - mean_s))
    sign = np.sign(np.linalg.det(left @ right))
    rotation = left @ np.diag([1.0, 1.0, sign]) @ right
    return rotation, mean_t - rotation @ mean_s


def aligned(result, true_robot):
    """
    Return the calibrated robot moved along its unobservable gauges to best match the truth.

    Without a truth the world and platform frames of a calibration are those of the nominal
    anchors (held); a rigid motion of the frame anchors, or of the platform anchors, changes
    no length. This robot is the calibrated one with each free anchor set moved by the rigid
    motion that best fits it to the true anchors: the estimator then gives poses in the true
    frames, and its errors are what the calibration determined.
    """
    fields = {}
    for name in ('frame_anchors', 'platform_anchors'):
        if name in result.layout.slices():
            points = getattr(result.robot, name)
            rotation, shift = _rigid_fit(points, getattr(true_robot, name))
            fields[name] = points @ rotation.T + shift
    return dataclasses.replace(result.robot, **fields)


def _calibrate(nominal, path: Path, with_truth: bool, free, poses: int):
    """Calibrate from a bag as the command does; return (result, total seconds)."""
    from cdpr_dq.bags import reader as bag
    from cdpr_dq.cli import calibrate as command
    from cdpr_dq.motion.simulation import elastic
    start = time.perf_counter()
    states = bag.read_joint_states(path)
    stamps, positions, tensions = command.cable_readings(states, nominal.cable_names,
                                                         elastic(nominal))
    truth = None
    if with_truth:
        matched, truth = command.truth_at(stamps, *command.read_truth(path, '/true_pose'))
        positions, truth = positions[matched], truth[matched]
        tensions = None if tensions is None else tensions[matched]
    chosen, initial = calibration.select_poses(nominal, positions, truth, poses, None,
                                               tensions)
    kinds = calibration.default_free(with_truth) if free is None else \
        calibration.free_kinds(free)
    result = calibration.calibrate(nominal, positions[chosen], kinds,
                                   None if truth is None else truth[chosen], initial,
                                   tensions=None if tensions is None else tensions[chosen])
    return result, time.perf_counter() - start


def _errors(result, true_robot) -> dict:
    """Return the largest offset and anchor errors (mm) and the largest error / std."""
    layout = result.layout
    error = result.identifiable_part(result.values - layout.values(true_robot))
    out = {}
    for name, part in layout.slices().items():
        key = 'offset' if name == 'length_offsets' else name.split('_')[0] + '_anchor'
        out[f'{key}_max_error_mm'] = float(np.max(np.abs(error[part])) * 1e3)
    out['max_error_over_std'] = float(np.max(np.abs(error) / result.stddev))
    return out


def _row(name: str, scenario: str, label: str, result, true_robot, total: float,
         before: tuple, after: tuple, after_aligned: tuple) -> dict:
    return {'robot': name, 'perturbed': scenario, 'case': label,
            'free': ','.join(kind.name.split('_')[0] for kind in result.layout.kinds),
            'rank': f'{result.identifiability.rank}/{result.identifiability.size}',
            **_errors(result, true_robot),
            'position_rms_before_mm': before[0], 'position_rms_after_mm': after[0],
            'orientation_rms_before_deg': before[1], 'orientation_rms_after_deg': after[1],
            'position_ratio': before[0] / after[0],
            'position_rms_after_aligned_mm': after_aligned[0],
            'aligned_ratio': before[0] / after_aligned[0], 'fit_s': result.seconds,
            'total_s': total}


def run(args: argparse.Namespace) -> dict:
    """Run every robot, perturbation and case; return the results table."""
    from cdpr_dq.resources import config_path
    from cdpr_dq.model.robot import CableRobot
    _check(args)
    rows = []
    scenarios = (('anchors+offsets', args.anchor_error, CASES),
                 ('offsets', 0.0, tuple(case for case in CASES if case[2] is None)))
    with tempfile.TemporaryDirectory(prefix='cdpr_dq_bench_calibrate_') as scratch:
        for name in args.robots.split(','):
            fraction, check_fraction, angle = ROBOTS[name]
            nominal = CableRobot.from_yaml(config_path(name + '.yaml'))
            samples = _check_samples(nominal, check_fraction, angle, args.seed + 1)
            for scenario, anchor_error, cases in scenarios:
                true_robot = perturbed(nominal, anchor_error, args.offset_error, args.seed)
                path = Path(scratch) / f'{name}_{scenario}'
                _simulate(true_robot, tour(nominal, args.waypoints, fraction, angle,
                                           args.seed), args.rate, args.noise, args.seed, path)
                # Untimed: loads the compiled kernels (about a second) before the timings.
                _calibrate(nominal, path, True, None, 50)
                _calibrate(nominal, path, False, None, 50)
                check = check_readings(true_robot, samples, args.noise, args.seed + 2)
                before = _pose_errors(nominal, check, args.noise)
                for label, with_truth, free in cases:
                    runs = [_calibrate(nominal, path, with_truth, free, args.poses)
                            for _ in range(args.repeat)]
                    result = dataclasses.replace(
                        runs[0][0], seconds=float(np.median([r.seconds for r, _ in runs])))
                    total = float(np.median([seconds for _, seconds in runs]))
                    after = _pose_errors(result.robot, check, args.noise)
                    after_aligned = after if not result.held.shape[1] else _pose_errors(
                        aligned(result, true_robot), check, args.noise)
                    rows.append(_row(name, scenario, label, result, true_robot, total, before,
                                     after, after_aligned))
    return {'calibrate': rows,
            'settings': {'poses': args.poses, 'noise_m': args.noise,
                         'anchor_error_m': args.anchor_error,
                         'offset_error_m': args.offset_error, 'seed': args.seed},
            'targets': {'offset_max_error_mm': OFFSET_TARGET_MM,
                        'anchor_max_error_mm': ANCHOR_TARGET_MM,
                        'position_ratio': POSE_RATIO_TARGET}}
