"""
Trajectory sampling speed: poses, and poses with twist and its derivative, per second.

A ``--waypoints`` trajectory (random rotations, positions in a 2 m box, 0.5-2 s apart) is
sampled at ``--samples`` equally spaced times covering it, ``--repeat`` times; medians are
reported as samples/s for every mode (ramp on, natural splines).  Baselines, in the same
process and on the same data: ``scipy.interpolate.CubicSpline`` evaluated at the ramp's spline
times, followed by the same quaternion normalization and pose assembly (``separate`` poses;
skipped when scipy is missing), and a per-sample Python loop calling the library one time at a
time (on ``--loop-samples`` times).  Issue target: at least 1 million samples/s (10^6 sample
times, 20 waypoints).
"""

import argparse
from typing import Any, Callable, Dict

import numpy as np

from cdpr_dq.algebra import dualquat
from cdpr_dq.motion import trajectory as tr
from cdpr_dq.motion.waypoints import make_waypoints
from cdpr_dq.bench.timing import median_seconds

TARGET_SAMPLES_PER_S = 1e6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark options (all with defaults)."""
    parser.add_argument('--samples', type=int, default=1_000_000,
                        help='sample times per call (default: %(default)s)')
    parser.add_argument('--waypoints', type=int, default=20,
                        help='waypoints of the trajectory (default: %(default)s)')
    parser.add_argument('--loop-samples', type=int, default=2000,
                        help='sample times of the per-sample loop baseline '
                             '(default: %(default)s)')
    parser.add_argument('--repeat', type=int, default=3,
                        help='timings to take the median of (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=0,
                        help='random seed of the waypoints (default: %(default)s)')


def _check(args: argparse.Namespace) -> None:
    from cdpr_dq.cli.errors import CliError
    for name, low in (('samples', 1), ('waypoints', 2), ('loop_samples', 1), ('repeat', 1)):
        if getattr(args, name) < low:
            option = '--' + name.replace('_', '-')
            raise CliError(f'{option} must be at least {low}, got {getattr(args, name)}')


def _scipy_poses(waypoints: Any, times: np.ndarray) -> Callable[[], np.ndarray]:
    """Return a call computing ramped ``separate`` poses with scipy's CubicSpline, or None."""
    try:
        from scipy.interpolate import CubicSpline
    except ImportError:
        return None
    quaternions = waypoints.quaternions * tr.consistent_signs(waypoints.quaternions)[:, None]
    spline = CubicSpline(tr.ramp_knots(waypoints.times),
                         np.hstack([quaternions, waypoints.positions]), bc_type='natural')

    def poses() -> np.ndarray:
        values = spline(tr.ramp(times, waypoints.times)[0])
        rotation = values[:, :4] / np.linalg.norm(values[:, :4], axis=1, keepdims=True)
        return dualquat.from_quaternion_translation(rotation, values[:, 4:])
    return poses


def run(args: argparse.Namespace) -> Dict[str, Any]:
    """Time trajectory sampling and its baselines; return rates, ratios and the target."""
    _check(args)
    rng = np.random.default_rng(args.seed)
    count = args.waypoints
    waypoints = make_waypoints(np.cumsum(rng.uniform(0.5, 2.0, count)),
                               rng.normal(size=(count, 4)), rng.uniform(-1.0, 1.0, (count, 3)))
    times = np.linspace(waypoints.times[0], waypoints.times[-1], args.samples)
    modes = {}
    for mode in tr.MODES:
        construct = median_seconds(lambda: tr.Trajectory(waypoints, mode), args.repeat)
        trajectory = tr.Trajectory(waypoints, mode)
        modes[mode] = {
            'pose_per_s': args.samples / median_seconds(lambda: trajectory.pose(times),
                                                        args.repeat),
            'sample_per_s': args.samples / median_seconds(lambda: trajectory.sample(times),
                                                          args.repeat),
            'construct_us': construct * 1e6,
        }
    default = tr.Trajectory(waypoints)
    few = times[np.linspace(0, args.samples - 1, args.loop_samples).astype(int)]
    loop_pose = args.loop_samples / median_seconds(
        lambda: [default.pose(t) for t in few.tolist()], args.repeat)
    loop_sample = args.loop_samples / median_seconds(
        lambda: [default.sample(t) for t in few.tolist()], args.repeat)
    baselines: Dict[str, Any] = {'python_loop_pose_per_s': loop_pose,
                                 'python_loop_sample_per_s': loop_sample}
    separate = modes['separate']
    ratios = {'pose_vs_python_loop': separate['pose_per_s'] / loop_pose,
              'sample_vs_python_loop': separate['sample_per_s'] / loop_sample}
    scipy_poses = _scipy_poses(waypoints, times)
    if scipy_poses is not None:
        baselines['scipy_cubicspline_pose_per_s'] = args.samples / median_seconds(
            scipy_poses, args.repeat)
        baselines['scipy_max_pose_difference'] = float(
            np.abs(scipy_poses() - default.pose(times)).max())
        ratios['pose_vs_scipy'] = (separate['pose_per_s']
                                   / baselines['scipy_cubicspline_pose_per_s'])
    return {
        'samples': args.samples,
        'waypoints': count,
        'modes': modes,
        'baselines': baselines,
        'ratios': ratios,
        'target_samples_per_s': TARGET_SAMPLES_PER_S,
        'meets_target': {'pose': separate['pose_per_s'] >= TARGET_SAMPLES_PER_S,
                         'sample': separate['sample_per_s'] >= TARGET_SAMPLES_PER_S},
    }
