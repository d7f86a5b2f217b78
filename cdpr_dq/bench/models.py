"""
Cable models (pulleys, winch scales, elastic cables): exactness, the point model's error, cost.

Runs on CoGiRo as shipped (``config/cogiro.yaml``: swivelling pulleys of 0.05 m, motor-angle
readings, E·A of 35 GPa steel) and on a held-back random pulley robot
(:func:`random_pulley_robot`, fixed ``--robot-seed``: random anchors, radii, swivel axes,
scales and stiffnesses). Everything goes through the public core: ``CableRobot`` for the
inverse kinematics, Λ and the Hessians, ``cdpr_dq.motion.tensions`` for the tensions that stretch
the cables, ``cdpr_dq.motion.simulation`` for noisy readings and ``CableStateEstimator`` (the
node's
path) for the forward kinematics.

1. Pulley IK: ``CableRobot.lengths`` at ``--pulley-poses`` random poses of each robot, every
   cable, against :func:`cdpr_dq.bench.cable_reference.brute_force_length`, a brute-force
   search over swivel angle and tangent point. Target: 1e-9 m.
2. Derivatives: Λ (eq. 66) against central differences of the lengths along η exp(±h e_k),
   and the length Hessians (eq. 75) against central differences of Λ, symmetrized; the
   largest error relative to the row's (matrix's) norm over ``--jacobian-poses`` poses.
3. Round trips: winch readings of the full model (pulleys, scales, stretch under the static
   tensions of the platform's weight, minimum-norm within the tension bounds) at
   ``--round-trip-poses`` statically feasible poses in the workspace (±30 deg per Euler
   angle on CoGiRo, ±20 deg on the random robot), solved back by the estimator, once with the
   tensions given as efforts and once without (the elasto-geometric FK), each message on its
   own from a warm start 1 cm and 0.01 rad off the truth (:func:`nearby`) and from a cold
   start. Targets: 1e-10 m and 1e-10 rad, none dropped.
4. The point-rigid model (same anchors, pulley radii 0, no stiffness, the same scales) on the
   full model's noise-free readings over ``--workspace-poses`` feasible CoGiRo poses (±30 deg),
   each from a warm start 1 cm and 0.01 rad off the truth, as a tracking estimator would
   solve them: median and largest pose error by height and by the part of the model left
   out.
5. The noisy case of Mahnke and Caverly (CableCon 2025): ``--noisy-poses`` poses of their
   protocol (r in [-6.75, 6.75] x [-4.75, 4.75] x [0, 4.75] m, ±30 deg, 100 kg at the
   platform origin, tensions within [10, 6000] N), cables stretched with E = 35 GPa,
   A0 = 8.205e-6 m² under those tensions, 5 mm Gaussian noise on the unstretched lengths, no
   tension sensors. The full model (elasto-geometric FK; and for comparison with the true
   tensions given) against the point-rigid model, each message from a warm start 1 cm and
   0.01 rad off the truth: share within 1 cm and 1 deg of the truth (drops count as misses),
   RMS errors against the Cramér-Rao bound (the full model's covariance), and the normalized
   squared error (mean 6 for an estimator whose covariance is right).
6. Cost per message: ``CableStateEstimator.process`` along the 1 kHz CoGiRo trajectory of
   ``bench fk`` for ``--duration`` s with 0.1 mm noise, warm-started message to message, for
   the full model (elasto-geometric, and with measured tensions), its geometry with rigid
   cables, and the point model of ``CableRobot.point_model``, each on its own readings, taking
   turns over blocks of 500 messages; medians and the ratio, plus ``process_stream`` over the
   whole stream (the kernel alone). Target: full / point <= 1.5.
"""

import argparse
import dataclasses
import time
from typing import Any, Dict, List, Optional

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.bench import fk_protocol
from cdpr_dq.bench.cable_reference import brute_force_length
from cdpr_dq.bench.report import check_target
from cdpr_dq.bench.timing import no_gc
from cdpr_dq.cli.errors import CliError
from cdpr_dq.cli.progress import Progress
from cdpr_dq.cli.arguments import integer, number

ROBOT_FILE = 'cogiro.yaml'
ROBOT_SEED = 11
"""Seed of the held-back random pulley robot."""

ROUND_TRIP_ANGLE = {'cogiro': np.radians(30.0), 'random': np.radians(20.0)}
"""Largest magnitude of each sampled Euler angle of the round trips, rad."""

WARM_OFFSET = 0.01
"""Distance (m) and angle (rad) of the warm starts from the truth: the previous message of a
motion at 1 m/s and 1 rad/s sampled at 100 Hz."""

JACOBIAN_STEP = 1e-6
"""Step h of the central differences along η exp(±h e_k)."""

TRACKING_NOISE = 1e-4
"""Length noise of the cost part, m (the 0.1 mm the estimator is otherwise tuned for)."""

NOISY_RESIDUAL_THRESHOLD = 0.05
"""residual_threshold of the noisy case, m: 10 σ, so that no estimate is dropped for it."""

RIGID_RESIDUAL_THRESHOLD = 1.0
"""residual_threshold of the point-rigid model on the full model's lengths, m (never drops)."""

DEFAULT_THRESHOLD = 0.01
"""The estimator's default residual_threshold, m (the share it would drop is reported)."""

WITHIN_POSITION = 0.01
"""Position error counted as a hit in the noisy case, m."""

WITHIN_ANGLE = np.radians(1.0)
"""Orientation error counted as a hit in the noisy case, rad."""

SUCCESS_POSITION = fk_protocol.SUCCESS_POSITION
"""Position error beyond which an estimate counts as a wrong solution, m (the protocol's)."""

HEIGHT_BANDS = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
"""Edges of the height bands of the point-rigid table, m (CoGiRo's z bounds)."""

BLOCK = 500
"""Messages each estimator processes before the next takes its turn (cost part)."""

TARGET_PULLEY_M = 1e-9
TARGET_ROUND_TRIP_M = 1e-10
TARGET_ROUND_TRIP_RAD = 1e-10
TARGET_COST_RATIO = 1.5


_positive_int = integer(1, 10 ** 9)
_positive_float = number(0.0, 1e9, low_open=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``cdpr-dq bench models`` (all with defaults)."""
    parser.add_argument('--pulley-poses', type=_positive_int, default=10,
                        help='poses per robot checked by brute force, every cable (default: 10)')
    parser.add_argument('--jacobian-poses', type=_positive_int, default=200,
                        help='poses per robot for the finite differences (default: 200)')
    parser.add_argument('--round-trip-poses', type=_positive_int, default=1000,
                        help='feasible poses per robot of the round trips (default: 1000)')
    parser.add_argument('--workspace-poses', type=_positive_int, default=5000,
                        help='feasible CoGiRo poses of the point-rigid table (default: 5000)')
    parser.add_argument('--noisy-poses', type=_positive_int, default=10_000,
                        help='poses of the Mahnke-Caverly noisy case (default: 10000, as in '
                             'the protocol)')
    parser.add_argument('--duration', type=_positive_float, default=30.0,
                        help='length of the 1 kHz trajectory of the cost part, s (default: 30)')
    parser.add_argument('--seed', type=int, default=2025,
                        help='seed of poses and noise (default: 2025)')
    parser.add_argument('--robot-seed', type=int, default=ROBOT_SEED,
                        help=f'seed of the random pulley robot (default: {ROBOT_SEED})')


def run(args: argparse.Namespace) -> Dict[str, Any]:
    """Run the six parts and return their results."""
    started = time.perf_counter()
    cogiro = _load_robot()
    robots = {'cogiro': cogiro, 'random': random_pulley_robot(args.robot_seed)}
    rng = np.random.default_rng(args.seed)
    results: Dict[str, Any] = {'robot': ROBOT_FILE, 'seed': args.seed,
                               'robot_seed': args.robot_seed}
    results['pulley_ik'] = pulley_ik(robots, args.pulley_poses, rng)
    results['derivatives'] = derivatives(robots, args.jacobian_poses, rng)
    results['round_trip'] = round_trips(robots, args.round_trip_poses, rng)
    results['point_rigid_error'] = point_rigid_error(cogiro, args.workspace_poses, rng)
    results['noisy_case'] = noisy_case(cogiro, args.noisy_poses, rng)
    results['cost'] = cost(cogiro, args.duration, rng)
    results['targets'] = targets(results)
    results['wall_time_s'] = time.perf_counter() - started
    return results


def _load_robot() -> Any:
    from cdpr_dq.resources import config_path
    from cdpr_dq.model.robot import CableRobot, RobotConfigError
    try:
        return CableRobot.from_yaml(config_path(ROBOT_FILE))
    except (RobotConfigError, FileNotFoundError) as error:
        raise CliError(f'{ROBOT_FILE}: {error}') from None


def random_pulley_robot(seed: int) -> Any:
    """
    Return a random 8-cable pulley robot: every cable model key drawn from ``seed``.

    A 5 x 4 x 3 m frame (origin on the floor at its centre) with four anchors near the top
    corners and four near the floor corners, each moved by up to 0.3 m per axis, crossed to
    the corners of a 0.4 m platform moved by up to 0.05 m; pulley radii in [0.02, 0.08] m
    about random unit swivel axes, position scales in [0.01, 0.05] m per unit, E·A in
    [5e4, 5e5] N; 15 kg with its centre of mass up to 3 cm off the origin; tensions within
    [5, 3000] N.
    """
    from cdpr_dq.model.robot import CableRobot
    rng = np.random.default_rng(seed)
    sx = np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=float)
    sy = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=float)
    top = np.array([1, 1, 1, 1, 0, 0, 0, 0], dtype=float)
    frame = np.stack([2.5 * sx, 2.0 * sy, 3.0 * top], axis=1) + rng.uniform(-0.3, 0.3, (8, 3))
    updown = 2.0 * top - 1.0
    platform = 0.2 * np.stack([-sx * updown, -sy, updown], axis=1) \
        + rng.uniform(-0.05, 0.05, (8, 3))
    axes = rng.normal(size=(8, 3))
    parameters = {
        'cable_names': [f'c{k + 1}' for k in range(8)],
        'frame_anchors': frame.ravel().tolist(),
        'platform_anchors': platform.ravel().tolist(),
        'characteristic_length': 0.4,
        'workspace_min': [-1.0, -0.8, 0.8],
        'workspace_max': [1.0, 0.8, 2.2],
        'platform_mass': 15.0,
        'platform_com': rng.uniform(-0.03, 0.03, 3).tolist(),
        'platform_inertia': [0.4, 0.0, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0, 0.4],
        'min_tension': 5.0,
        'max_tension': 3000.0,
        'pulley_radii': rng.uniform(0.02, 0.08, 8).tolist(),
        'pulley_axes': (axes / np.linalg.norm(axes, axis=1, keepdims=True)).ravel().tolist(),
        'position_scales': rng.uniform(0.01, 0.05, 8).tolist(),
        'cable_stiffness': rng.uniform(5e4, 5e5, 8).tolist(),
    }
    return CableRobot.from_parameters(parameters, strict=True)


def point_rigid(robot: Any) -> Any:
    """Return ``robot`` with point anchors and rigid cables, its position scales kept."""
    return dataclasses.replace(robot, pulley_radii=None, pulley_axes=None,
                               cable_stiffness=None)


def _poses(position: np.ndarray, euler: np.ndarray) -> np.ndarray:
    return dq.from_quaternion_translation(fk_protocol.quaternion_from_euler_zyx(euler), position)


def workspace_poses(robot: Any, count: int, angle: float, rng: np.random.Generator) -> tuple:
    """
    Return ``count`` statically feasible poses in the workspace bounds and their tensions.

    Positions uniform within the robot's bounds, 3-2-1 Euler angles uniform within ±angle;
    kept where the platform's weight has a tension distribution within the robot's bounds
    (:func:`cdpr_dq.motion.feedforward.feedforward_tensions`, minimum norm). Returns (poses (count,
    8),
    tensions (count, n), the feasible fraction of the draws).
    """
    return _feasible(robot, count, rng, robot.workspace_min, robot.workspace_max, angle)


def _feasible(robot: Any, count: int, rng: np.random.Generator, low: np.ndarray,
              high: np.ndarray, angle: float, chunk: int = 2000) -> tuple:
    from cdpr_dq.motion.feedforward import feedforward_tensions
    poses: List[np.ndarray] = []
    tensions: List[np.ndarray] = []
    kept = drawn = 0
    while kept < count:
        candidates = _poses(rng.uniform(low, high, (chunk, 3)),
                            rng.uniform(-angle, angle, (chunk, 3)))
        chunk_tensions, feasible = feedforward_tensions(robot, candidates)
        drawn += chunk
        if kept == 0 and not np.any(feasible) and drawn >= 20 * chunk:
            raise CliError(f'no statically feasible pose among {drawn} drawn')
        poses.append(candidates[feasible])
        tensions.append(chunk_tensions[feasible])
        kept += int(np.sum(feasible))
    return (np.concatenate(poses)[:count], np.concatenate(tensions)[:count],
            kept / drawn)


def _errors(position: np.ndarray, orientation: np.ndarray, truth: np.ndarray) -> tuple:
    return fk_protocol.pose_errors(position, orientation, dq.translation(truth),
                                   dq.rotation(truth))


# ----------------------------------------------------------------------------------------------
# 1. Pulley IK against brute force


def pulley_ik(robots: Dict[str, Any], count: int, rng: np.random.Generator) -> Dict[str, Any]:
    """Compare ``CableRobot.lengths`` with the brute-force pulley search, every cable."""
    rows = {}
    with Progress(count * len(robots), 'bench models: pulley IK by brute force') as progress:
        for name, robot in robots.items():
            poses = _poses(rng.uniform(robot.workspace_min, robot.workspace_max, (count, 3)),
                           rng.uniform(-ROUND_TRIP_ANGLE[name], ROUND_TRIP_ANGLE[name],
                                       (count, 3)))
            lengths = robot.lengths(poses) - robot.length_offsets
            points = robot.attachment_points(poses)
            errors = np.empty(lengths.shape)
            for k in range(count):
                for i in range(robot.n):
                    errors[k, i] = abs(lengths[k, i] - brute_force_length(
                        robot.frame_anchors[i], robot.pulley_axes[i], robot.pulley_radii[i],
                        points[k, i]))
                progress.update()
            rows[name] = {'lengths': errors.size, 'max_error_m': float(np.max(errors)),
                          'median_error_m': float(np.median(errors))}
    return rows


# ----------------------------------------------------------------------------------------------
# 2. Λ and the length Hessians against central differences


def derivatives(robots: Dict[str, Any], count: int, rng: np.random.Generator) -> Dict[str, Any]:
    """Return the largest relative errors of Λ and of the length Hessians, per robot."""
    rows = {}
    h = JACOBIAN_STEP
    for name, robot in robots.items():
        poses, _, _ = workspace_poses(robot, count, ROUND_TRIP_ANGLE[name], rng)
        jacobian = robot.jacobian(poses)
        hessians = robot.length_hessians(poses)
        numeric_jacobian = np.empty(jacobian.shape)
        numeric_hessians = np.empty(hessians.shape)
        for k in range(6):
            step = np.zeros(6)
            step[k] = h
            plus, minus = dq.multiply(poses, dq.exp(step)), dq.multiply(poses, dq.exp(-step))
            numeric_jacobian[..., k] = (robot.lengths(plus) - robot.lengths(minus)) / (2 * h)
            # d/ds Λ_j(η exp(s e_k)) = L_k L_j ℓ; eq. 75 is its symmetric part.
            numeric_hessians[..., :, k] = (robot.jacobian(plus) - robot.jacobian(minus)) / (2 * h)
        numeric_hessians = 0.5 * (numeric_hessians + np.swapaxes(numeric_hessians, -1, -2))
        jacobian_error = np.linalg.norm(jacobian - numeric_jacobian, axis=-1) \
            / np.linalg.norm(jacobian, axis=-1)
        hessian_error = np.linalg.norm(hessians - numeric_hessians, axis=(-2, -1)) \
            / np.linalg.norm(hessians, axis=(-2, -1))
        rows[name] = {'poses': count, 'step': h,
                      'jacobian_max_relative_error': float(np.max(jacobian_error)),
                      'hessian_max_relative_error': float(np.max(hessian_error))}
    return rows


# ----------------------------------------------------------------------------------------------
# 3. Round trips through the full model


def _estimator(robot: Any, **settings: Any) -> Any:
    """Return an estimator without fault isolation: the figures are the models' own."""
    from cdpr_dq.estimation.estimator import CableStateEstimator, EstimatorSettings
    return CableStateEstimator(robot, EstimatorSettings(fault_isolation=False, **settings))


def solve_each(estimator: Any, readings: np.ndarray, efforts: Optional[np.ndarray] = None,
               starts: Optional[np.ndarray] = None,
               progress: Optional[Progress] = None) -> Dict[str, np.ndarray]:
    """
    Estimate each row of ``readings`` (N, n) on its own, the estimator reset first.

    From a cold start, or with ``starts`` (N, 8) from that initial pose (the warm start of a
    first message). Returns position (N, 3), orientation (N, 4), pose covariance (N, 6, 6),
    iterations, residual RMS and published flags (N,); NaN where the message was dropped,
    whose reasons are counted under ``drops``.
    """
    from cdpr_dq.estimation.estimator import Estimate
    settings = estimator.settings
    count, names = len(readings), estimator.robot.cable_names
    out = {'position': np.full((count, 3), np.nan), 'orientation': np.full((count, 4), np.nan),
           'covariance': np.full((count, 6, 6), np.nan), 'iterations': np.zeros(count),
           'residual_rms': np.full(count, np.nan), 'published': np.zeros(count, dtype=bool)}
    drops: Dict[str, int] = {}
    for k in range(count):
        if starts is not None:
            estimator.update_settings(dataclasses.replace(settings, initial_pose=starts[k]))
        estimator.reset()
        result = estimator.process(names, readings[k], (), () if efforts is None else efforts[k],
                                   stamp_ns=k + 1)
        if isinstance(result, Estimate):
            out['position'][k] = result.position
            out['orientation'][k] = result.orientation
            out['covariance'][k] = result.pose_covariance
            out['iterations'][k] = result.iterations
            out['residual_rms'][k] = result.residual_rms
            out['published'][k] = True
        else:
            drops[result.reason.value] = drops.get(result.reason.value, 0) + 1
        if progress is not None:
            progress.update()
    out['drops'] = drops
    return out


def nearby(poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Return ``poses`` moved by WARM_OFFSET m and rad in random directions (world frame)."""
    count = len(poses)
    step = rng.normal(size=(2, count, 3))
    step *= WARM_OFFSET / np.linalg.norm(step, axis=-1, keepdims=True)
    rotation = dq.quaternion_multiply(dq.quaternion_from_rotation_vector(step[0]),
                                      dq.rotation(poses))
    return dq.from_quaternion_translation(rotation, dq.translation(poses) + step[1])


def round_trips(robots: Dict[str, Any], count: int,
                rng: np.random.Generator) -> List[Dict[str, Any]]:
    """Return the round-trip errors per robot, tension path and start."""
    rows = []
    with Progress(8 * count, 'bench models: round trips') as progress:
        for name, robot in robots.items():
            poses, tensions, feasible = workspace_poses(robot, count, ROUND_TRIP_ANGLE[name], rng)
            readings = robot.winch_readings(poses, tensions)
            cases = [(path, start, efforts, starts)
                     for start, starts in (('warm', nearby(poses, rng)), ('cold', None))
                     for path, efforts in (('measured tensions', tensions),
                                           ('elasto-geometric', None))]
            for path, start, efforts, starts in cases:
                solved = solve_each(_estimator(robot), readings, efforts, starts, progress)
                position_error, angle_error = _errors(solved['position'],
                                                      solved['orientation'], poses)
                rows.append({'robot': name, 'fk': path, 'start': start, 'poses': count,
                             'feasible_draws_pct': 100.0 * feasible,
                             'published': int(np.sum(solved['published'])),
                             'max_position_error_m': _max(position_error),
                             'max_angle_error_rad': _max(angle_error),
                             'median_iterations': float(np.median(solved['iterations'])),
                             'drops': solved['drops']})
    return rows


def _max(values: np.ndarray) -> float:
    """Return the largest value over the published estimates (NaN where dropped)."""
    return float(np.nanmax(values)) if np.any(np.isfinite(values)) else float('nan')


# ----------------------------------------------------------------------------------------------
# 4. The point-rigid model on the full model's lengths


def _statistics(position_error: np.ndarray, angle_error: np.ndarray,
                residual: np.ndarray) -> Dict[str, Any]:
    """Return the error statistics of the published estimates (NaN: dropped)."""
    published = np.isfinite(position_error)
    position_error, angle_error = position_error[published], angle_error[published]
    residual = residual[published]
    return {'poses': len(published), 'published': int(np.sum(published)),
            'median_position_mm': 1e3 * float(np.median(position_error)),
            'max_position_mm': 1e3 * float(np.max(position_error)),
            'median_angle_deg': float(np.degrees(np.median(angle_error))),
            'max_angle_deg': float(np.degrees(np.max(angle_error))),
            'median_residual_mm': 1e3 * float(np.median(residual)),
            'residual_over_1cm_pct': 100.0 * float(np.mean(residual > DEFAULT_THRESHOLD))}


def point_rigid_error(robot: Any, count: int, rng: np.random.Generator) -> Dict[str, Any]:
    """
    Solve the full model's noise-free readings with models that leave parts out (warm starts).

    ``point-rigid`` leaves out pulleys and stretch (the model before issue 11),
    ``no pulleys`` only the pulleys (tensions measured, so the stretch is corrected),
    ``no stretch`` only the stretch; the full model's own error is the round trip's.
    """
    poses, tensions, feasible = workspace_poses(robot, count, fk_protocol.EULER_LIMIT, rng)
    readings = robot.winch_readings(poses, tensions)
    starts = nearby(poses, rng)
    models = {
        'point-rigid': (point_rigid(robot), None),
        'no pulleys': (dataclasses.replace(robot, pulley_radii=None, pulley_axes=None),
                       tensions),
        'no stretch': (dataclasses.replace(robot, cable_stiffness=None), None),
    }
    by_part: Dict[str, Any] = {}
    with Progress(len(models) * count, 'bench models: point-rigid model') as progress:
        for name, (model, efforts) in models.items():
            solved = solve_each(_estimator(model, residual_threshold=RIGID_RESIDUAL_THRESHOLD),
                                readings, efforts, starts, progress)
            errors = _errors(solved['position'], solved['orientation'], poses)
            by_part[name] = _statistics(*errors, solved['residual_rms'])
            by_part[name]['drops'] = solved['drops']
            if name == 'point-rigid':
                rigid_errors, rigid_residual = errors, solved['residual_rms']
    height = dq.translation(poses)[:, 2]
    by_height = {}
    for low, high in zip(HEIGHT_BANDS[:-1], HEIGHT_BANDS[1:]):
        band = (height >= low) & (height < high)
        if np.any(band):
            by_height[f'z {low:g}-{high:g} m'] = _statistics(
                rigid_errors[0][band], rigid_errors[1][band], rigid_residual[band])
    by_height['all'] = by_part['point-rigid']
    return {'feasible_draws_pct': 100.0 * feasible, 'point_rigid_by_height': by_height,
            'by_part_left_out': by_part}


# ----------------------------------------------------------------------------------------------
# 5. The Mahnke-Caverly noisy case


def noisy_robot(robot: Any) -> Any:
    """
    Return CoGiRo as the noisy case of the protocol has it.

    The protocol's 100 kg at the platform origin, tensions within [10, 6000] N and
    E A0 = 35 GPa x 8.205e-6 m² (:mod:`cdpr_dq.bench.fk_protocol`), the shipped pulleys and
    scales.
    """
    return dataclasses.replace(
        robot, platform_mass=fk_protocol.PAYLOAD_MASS, platform_com=np.zeros(3),
        min_tension=fk_protocol.TENSION_MIN, max_tension=fk_protocol.TENSION_MAX,
        cable_stiffness=np.full(robot.n, fk_protocol.YOUNG_MODULUS * fk_protocol.CABLE_SECTION))


def _error_vectors(solved: Dict[str, np.ndarray], truth: np.ndarray) -> np.ndarray:
    """Return (position, rotation-vector) errors (N, 6) of the estimates, world frame."""
    rotation = dq.quaternion_multiply(solved['orientation'],
                                      dq.quaternion_conjugate(dq.rotation(truth)))
    # q and −q are the same rotation: take the one of angle <= π.
    rotation *= np.where(rotation[:, :1] < 0.0, -1.0, 1.0)
    return np.concatenate([solved['position'] - dq.translation(truth),
                           dq.rotation_vector_from_quaternion(rotation)], axis=1)


def noisy_case(robot: Any, count: int, rng: np.random.Generator) -> Dict[str, Any]:
    """Return hit rates and RMS errors of the full and point-rigid models, and the CRLB."""
    from cdpr_dq.motion.simulation import measured_readings
    robot = noisy_robot(robot)
    poses, tensions, feasible = _feasible(robot, count, rng, fk_protocol.POSITION_LOW,
                                          fk_protocol.POSITION_HIGH, fk_protocol.EULER_LIMIT)
    sigma = fk_protocol.NOISE_STDDEV
    readings, _ = measured_readings(robot, poses, np.zeros((count, 6)), tensions, sigma, 0.0,
                                    rng)
    models = {'full model': (robot, None),
              'full model, tensions measured': (robot, tensions),
              'point-rigid': (point_rigid(robot), None)}
    starts = nearby(poses, rng)
    rows: Dict[str, Any] = {}
    with Progress(len(models) * count, 'bench models: noisy case') as progress:
        for name, (model, efforts) in models.items():
            solved = solve_each(_estimator(model, cable_length_stddev=sigma,
                                           residual_threshold=NOISY_RESIDUAL_THRESHOLD),
                                readings, efforts, starts, progress)
            published = solved['published']
            errors = _error_vectors(solved, poses)[published]
            position_error, angle_error = _errors(solved['position'], solved['orientation'],
                                                  poses)
            hits = (position_error <= WITHIN_POSITION) & (angle_error <= WITHIN_ANGLE)
            row = {'published_pct': 100.0 * float(np.mean(published)),
                   'within_1cm_1deg_pct': 100.0 * float(np.mean(hits)),
                   'within_of_published_pct': 100.0 * float(np.mean(hits[published])),
                   'rms_position_mm': 1e3 * _rms(errors[:, :3]),
                   'rms_angle_deg': float(np.degrees(_rms(errors[:, 3:]))),
                   'max_position_mm': 1e3 * _max(position_error),
                   'over_10cm': int(np.sum(position_error > SUCCESS_POSITION))}
            if model is robot:
                covariance = solved['covariance'][published]
                row['crlb_rms_position_mm'] = 1e3 * float(np.sqrt(np.mean(
                    np.trace(covariance[:, :3, :3], axis1=1, axis2=2))))
                row['crlb_rms_angle_deg'] = float(np.degrees(np.sqrt(np.mean(
                    np.trace(covariance[:, 3:, 3:], axis1=1, axis2=2)))))
                nees = np.einsum('ki,ki->k', errors,
                                 np.linalg.solve(covariance, errors[..., None])[..., 0])
                row['mean_nees'] = float(np.mean(nees))
                row['median_nees'] = float(np.median(nees))
            row['drops'] = solved['drops']
            rows[name] = row
    return {'poses': count, 'feasible_draws_pct': 100.0 * feasible,
            'length_noise_m': sigma, 'stiffness_n': float(robot.cable_stiffness[0]),
            'models': rows}


def _rms(vectors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(vectors ** 2, axis=-1))))


# ----------------------------------------------------------------------------------------------
# 6. Cost per message


def cost(robot: Any, duration: float, rng: np.random.Generator) -> Dict[str, Any]:
    """Time ``process`` per message and ``process_stream`` for the full and point models."""
    from cdpr_dq.bench.fk import trajectory
    from cdpr_dq.motion.simulation import stretching_tensions
    _, position, euler = trajectory(duration)
    count = len(position)
    if count < 2:
        raise CliError(f'--duration: {duration} s gives fewer than 2 samples at 1 kHz')
    poses = _poses(position, euler)
    still = np.zeros((count, 6))
    tensions = stretching_tensions(robot, poses, still)
    point = robot.point_model()
    rigid = dataclasses.replace(robot, cable_stiffness=None)
    noise = rng.normal(0.0, TRACKING_NOISE, (count, robot.n))
    full_readings = robot.winch_readings(poses, tensions) + noise / robot.position_scales
    streams = {
        'full, elasto-geometric': (robot, full_readings, None),
        'full, measured tensions': (robot, full_readings, tensions),
        'pulleys, rigid cables': (rigid, rigid.winch_readings(poses)
                                  + noise / robot.position_scales, None),
        'point model': (point, point.lengths(poses) + noise, None),
    }
    runners = {name: _Tracker(model, readings, efforts)
               for name, (model, readings, efforts) in streams.items()}
    with Progress(count * len(runners), 'bench models: cost per message') as progress:
        for begin in range(0, count, BLOCK):
            block = range(begin, min(begin + BLOCK, count))
            for runner in runners.values():
                with no_gc():
                    runner.advance(block)
                progress.update(len(block))
    rows = {name: runner.row(poses) for name, runner in runners.items()}
    base = rows['point model']
    for row in rows.values():
        row['ratio_to_point'] = row['median_us'] / base['median_us']
        row['stream_ratio_to_point'] = row['stream_us_per_message'] \
            / base['stream_us_per_message']
    return {'messages': count, 'length_noise_m': TRACKING_NOISE, 'models': rows}


class _Tracker:
    """One estimator along the cost part's stream, timed message by message."""

    def __init__(self, robot: Any, readings: np.ndarray, efforts: Optional[np.ndarray]) -> None:
        self.robot = robot
        self.readings = readings
        self.efforts = efforts
        self.estimator = _estimator(robot, cable_length_stddev=TRACKING_NOISE)
        self.estimator.prepare()
        count = len(readings)
        self.times_ns = np.zeros(count)
        self.position = np.full((count, 3), np.nan)
        self.orientation = np.full((count, 4), np.nan)
        self.iterations = np.zeros(count)

    def advance(self, indices: range) -> None:
        from cdpr_dq.estimation.estimator import Estimate
        clock, process, names = time.perf_counter_ns, self.estimator.process, \
            self.robot.cable_names
        for k in indices:
            efforts = () if self.efforts is None else self.efforts[k]
            begin = clock()
            result = process(names, self.readings[k], (), efforts, k + 1)
            self.times_ns[k] = clock() - begin
            if isinstance(result, Estimate):
                self.position[k] = result.position
                self.orientation[k] = result.orientation
                self.iterations[k] = result.iterations

    def stream(self, count: int) -> Any:
        """Return ``process_stream`` of the first ``count`` messages by a new estimator."""
        n = self.robot.n
        efforts = np.zeros((count, n)) if self.efforts is None else self.efforts[:count]
        return _estimator(self.robot, cable_length_stddev=TRACKING_NOISE).process_stream(
            [self.robot.cable_names], np.zeros(count, dtype=np.int64), self.readings[:count],
            np.full(count, n), np.zeros((count, n)), np.zeros(count, dtype=np.int64),
            efforts, np.full(count, 0 if self.efforts is None else n),
            np.arange(1, count + 1), np.zeros(count, dtype=np.int64))

    def row(self, truth: np.ndarray) -> Dict[str, Any]:
        """Return timing and accuracy of the run, then time ``process_stream`` on it."""
        count = len(self.readings)
        # Two messages first, so that compiling (or loading) the stream kernel is not timed.
        self.stream(2)
        with no_gc():
            stream = self.stream(count)
        position_error, angle_error = _errors(self.position, self.orientation, truth)
        micro = self.times_ns / 1e3
        return {'median_us': float(np.median(micro)), 'p99_us': float(np.percentile(micro, 99)),
                'stream_us_per_message': 1e6 * stream.solve_time_s / count,
                'median_iterations': float(np.median(self.iterations)),
                'published_pct': 100.0 * float(np.mean(np.isfinite(position_error))),
                'max_position_error_mm': 1e3 * float(np.nanmax(position_error)),
                'max_angle_error_deg': float(np.degrees(np.nanmax(angle_error)))}


# ----------------------------------------------------------------------------------------------
# Targets


def targets(results: Dict[str, Any]) -> Dict[str, Dict[str, Any]]:
    """Return each target with its measured value and whether it is met."""
    pulley = max(row['max_error_m'] for row in results['pulley_ik'].values())
    trips = results['round_trip']
    position = max(row['max_position_error_m'] for row in trips)
    angle = max(row['max_angle_error_rad'] for row in trips)
    ratio = results['cost']['models']['full, elasto-geometric']['ratio_to_point']
    measured = results['cost']['models']['full, measured tensions']['ratio_to_point']
    dropped = sum(row['poses'] - row['published'] for row in trips)
    return {'pulley_ik_max_error_m': check_target(pulley, TARGET_PULLEY_M, 'max'),
            'round_trip_dropped': check_target(dropped, 0, 'max'),
            'round_trip_max_position_error_m': check_target(position, TARGET_ROUND_TRIP_M,
                                                            'max'),
            'round_trip_max_angle_error_rad': check_target(angle, TARGET_ROUND_TRIP_RAD, 'max'),
            'cost_ratio_elasto_geometric': check_target(ratio, TARGET_COST_RATIO, 'max'),
            'cost_ratio_measured_tensions': check_target(measured, TARGET_COST_RATIO, 'max')}
