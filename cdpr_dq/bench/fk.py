"""
Forward kinematics on CoGiRo: 1 kHz tracking, robustness from bad starts, batch throughput.

All three parts run in one process on the same robot (``config/cogiro.yaml``), and every
baseline runs next to the solver under test, so that ratios compare like with like.

1. Tracking. A smooth 60 s trajectory sampled at 1 kHz (Lissajous sinusoids of position
   about (0, 0, 2.5) m and of the 3-2-1 Euler angles, scaled so that the peak speed is
   1 m/s and the peak angular rate 1 rad/s), cable lengths by inverse kinematics, each solve
   warm-started from the previous result (the first from the true pose). Reported: µs per
   solve (median, p99), iterations (median, max), worst position and orientation error
   against the truth, for :class:`cdpr_dq.estimation.fk.ForwardKinematics` and for
   ``scipy.optimize.least_squares(method='lm')`` on (rotation vector, translation) with the
   same warm starts, once with its finite-difference Jacobian and once with the analytic one
   of :class:`cdpr_dq.bench.fk_baselines.RotationVectorProblem`. The three take turns over
   blocks of 500 samples so that load changes hit all alike; the garbage collector is
   paused while timing.
2. Robustness, after H. Mahnke and R. J. Caverly, CableCon 2025 (doi
   10.1007/978-3-031-94608-0_1): ``--poses`` (10,000) statically feasible poses with r
   uniform in [-6.75, 6.75] x [-4.75, 4.75] x [0, 4.75] m and 3-2-1 Euler angles within
   +-30 deg (feasible: 100 kg at the platform origin, gravity -z, some tensions within
   [10, 6000] N in equilibrium); starts at the truth plus dr uniform in +-1 m per axis and
   d(Euler) uniform in +-theta per angle for theta = 2, 5, 10, 15, 20, 25, 30, 35, 40 deg
   (one set of uniform draws scaled by every theta); tolerance 1e-9, at most 30 iterations;
   success = within 0.1 m and 1 deg of the truth. Our solver starts from the perturbed
   guess only (no cold start), and a second row reports it with its own cold-start
   fallback (told the 5 mm noise level in the noisy case); the baseline is a classic
   Levenberg-Marquardt on (r, Euler angles) with damping 1e-6
   (:class:`cdpr_dq.bench.fk_baselines.EulerLM`). Then the same with 5 mm Gaussian noise
   on the lengths plus cable stretch y_i = |l_i| / (1 + T_i / (E A0)),
   E = 35 GPa, A0 = 8.205e-6 m^2, T the minimum-norm tensions within the bounds; success is
   still measured against the truth, so it is bounded by the estimation error itself: the
   least-squares solution reached from the true pose (``reference_success_pct``) already
   misses 0.1 m or 1 deg for about half of the noisy poses, and ``at_reference_pct`` tells
   how often a run ends at that solution; ``success_start_in_bounds_pct`` counts only the
   starts whose position lies inside the workspace bounds of the robot file (the others
   begin clipped onto a bound). Per theta: success rate, mean and p99
   iterations, amortized µs per pose of the vectorized run, and median and p99 µs of
   single solves on a subset of ``--timing-subset`` poses.
3. Batch. ``--batch`` (100,000) measurements along the same trajectory (continued past
   60 s) solved by ``solve_batch`` warm-started from the true pose of the previous sample,
   and from starts perturbed as in the robustness protocol at theta = 10 deg; poses/s (the
   median of three runs, the kernel loaded before), against a Python loop over ``solve`` on
   the first ``--loop-subset`` rows (and the largest difference between the two).

4. Multistart (issue 15). The estimator (:class:`cdpr_dq.estimation.estimator.CableStateEstimator`,
   default settings but σ = 1 mm, the node's path) runs the cold multistart when a warm
   solve's residual exceeds the χ² bound of its m − 6 redundant lengths at σ. On CoGiRo
   (its point model, as above) and on ``lab_frame.yaml``: ``--multistart-messages``
   (100,000) messages along a slow Lissajous path inside the workspace bounds at 1 kHz
   with σ Gaussian noise count the false triggers (the lengths carry only the noise the
   bound is for); then ``--multistart-jumps`` (20,000) messages at poses drawn uniformly in
   the central 80 % of the bounds with Euler angles within ±20°, each warm-started from the
   previous one (a jump of metres), once with exact lengths and once with σ noise, count the
   wrong poses published: more than 1 mm or 0.1° from the least-squares pose that Newton
   reaches from the truth on the same lengths (the truth itself on exact lengths), so that
   the noise's own error is not counted. Each rate comes with its 95 % Poisson upper bound;
   beside it, the wrong poses of the rule before issue 15 on the same jumps
   (``ForwardKinematics.solve_batch`` warm from the previous truth, cold start only above
   its 5σ residual limit: ``wrong_poses_5sigma_rule``).

Targets (reported, not enforced): tracking median <= 10 µs per solve, >= 10x faster than
the finite-difference scipy baseline and >= 25x faster than the analytic one (issue 10),
median iterations <= 3; robustness success >= 99.5 % at every theta noise-free and never
below the LM baseline; batch >= 1,000,000 poses/s on one core (issue 10); multistart false
triggers < 1e-4 per message (the 95 % upper bound) and no wrong pose published after a jump.
"""

import argparse
import os
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List

import numpy as np

from cdpr_dq.algebra import dualquat
from cdpr_dq.bench import fk_baselines, fk_protocol
from cdpr_dq.bench.report import check_target
from cdpr_dq.bench.timing import no_gc
from cdpr_dq.cli.errors import CliError
from cdpr_dq.cli.arguments import integer, number

ROBOT_FILE = 'cogiro.yaml'
SAMPLE_RATE = 1000.0
PEAK_SPEED = 1.0
PEAK_ANGULAR_RATE = 1.0
BATCH_THETA_DEG = 10.0
BATCH_RUNS = 3
"""solve_batch runs per start set; their median is the figure."""

TRAJECTORY_CENTRE = np.array([0.0, 0.0, 2.5])
TRAJECTORY_AMPLITUDE = np.array([4.0, 2.5, 1.0])
TRAJECTORY_FREQUENCY = np.array([1.0, 1.6, 2.3])
TRAJECTORY_PHASE = np.array([0.0, 0.7, 1.9])
EULER_AMPLITUDE = np.array([0.35, 0.2, 0.2])
EULER_FREQUENCY = np.array([1.0, 1.4, 1.9])
EULER_PHASE = np.array([0.3, 1.1, 2.0])

TARGET_MEDIAN_US = 10.0
TARGET_RATIO_FD = 10.0
TARGET_RATIO_ANALYTIC = 25.0
TARGET_MEDIAN_ITERATIONS = 3
TARGET_SUCCESS = 0.995
TARGET_POSES_PER_S = 1_000_000.0
TARGET_FALSE_TRIGGER_RATE = 1e-4
TARGET_WRONG_POSES = 0

MULTISTART_ROBOTS = (ROBOT_FILE, 'lab_frame.yaml')
MULTISTART_STDDEV = 0.001
MULTISTART_EULER_LIMIT = np.radians(20.0)
WRONG_POSITION = 1e-3
WRONG_ANGLE = np.radians(0.1)


_positive_int = integer(1, 10 ** 9)
_positive_float = number(0.0, 1e9, low_open=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``cdpr-dq bench fk`` (all with defaults)."""
    parser.add_argument('--poses', type=_positive_int, default=10_000,
                        help='robustness sample size (default: 10000, as in the protocol)')
    parser.add_argument('--seed', type=int, default=2025,
                        help='random seed of poses, starts and noise (default: 2025)')
    parser.add_argument('--duration', type=_positive_float, default=60.0,
                        help='tracking trajectory length at 1 kHz, s (default: 60)')
    parser.add_argument('--batch', type=_positive_int, default=100_000,
                        help='measurements in the batch part (default: 100000)')
    parser.add_argument('--loop-subset', type=_positive_int, default=2000,
                        help='rows solved one by one to compare with the batch (default: 2000)')
    parser.add_argument('--timing-subset', type=_positive_int, default=200,
                        help='poses per theta timed one solve at a time (default: 200)')
    parser.add_argument('--skip-robustness', action='store_true',
                        help='leave out the robustness protocol')
    parser.add_argument('--multistart-messages', type=_positive_int, default=100_000,
                        help='noisy messages per robot counting false multistart triggers '
                        '(default: 100000)')
    parser.add_argument('--multistart-jumps', type=_positive_int, default=20_000,
                        help='jumps per robot and case counting wrong poses (default: 20000)')
    parser.add_argument('--skip-multistart', action='store_true',
                        help='leave out the multistart part')
    parser.add_argument('--plot', metavar='FILE.png', default=None,
                        help='write success rate against theta_max to this PNG file')


def run(args: argparse.Namespace) -> Dict[str, Any]:
    """Run tracking, robustness and batch parts and return their results."""
    if args.plot is not None and not args.plot.lower().endswith('.png'):
        raise CliError(f'--plot: expected a .png file name, got {args.plot!r}')
    if args.plot is not None and args.skip_robustness:
        raise CliError('--plot needs the robustness part; drop --skip-robustness')
    started = time.perf_counter()
    robot = _load_robot()
    progress = Progress(sys.stderr)
    results: Dict[str, Any] = {'robot': ROBOT_FILE, 'seed': args.seed}
    results['tracking'] = tracking(robot, args.duration, progress)
    if not args.skip_robustness:
        results['robustness'] = robustness(robot, args.poses, args.seed, args.timing_subset,
                                           progress)
    results['batch'] = batch(robot, args.batch, args.loop_subset, args.seed, progress)
    if not args.skip_multistart:
        results['multistart'] = multistart(args.multistart_messages, args.multistart_jumps,
                                           args.seed, progress)
    results['targets'] = targets(results)
    results['wall_time_s'] = time.perf_counter() - started
    progress.done()
    if args.plot is not None:
        write_plot(results['robustness']['rows'], args.plot)
        results['plot'] = args.plot
    return results


def _load_robot(name: str = ROBOT_FILE) -> Any:
    # The trajectory and the protocol's pose box are CoGiRo's, so no other robot is offered;
    # the protocol's cables are straight and rigid, its lengths in metres: the point model.
    from cdpr_dq.model.robot import CableRobot, RobotConfigError
    from cdpr_dq.resources import config_path
    try:
        return CableRobot.from_yaml(config_path(name)).point_model()
    except (RobotConfigError, FileNotFoundError) as error:
        raise CliError(f'{name}: {error}') from None


def _solver(robot: Any, **options: Any) -> Any:
    from cdpr_dq.estimation.fk import ForwardKinematics
    return ForwardKinematics(robot, **options)


def _geometry(robot: Any) -> fk_baselines.CableGeometry:
    return fk_baselines.CableGeometry(np.asarray(robot.frame_anchors),
                                      np.asarray(robot.platform_anchors),
                                      np.asarray(robot.length_offsets))


class Progress:
    """One self-overwriting status line on a terminal; silent when not attached to one."""

    def __init__(self, stream: Any) -> None:
        """Write to ``stream`` only if it is a terminal."""
        self.stream = stream
        self.enabled = bool(getattr(stream, 'isatty', lambda: False)())
        self.started = time.perf_counter()

    def show(self, text: str) -> None:
        """Replace the status line by ``text`` with the elapsed time."""
        if self.enabled:
            elapsed = time.perf_counter() - self.started
            self.stream.write(f'\r\x1b[Kbench fk [{elapsed:6.1f} s] {text}')
            self.stream.flush()

    def done(self) -> None:
        """Clear the status line."""
        if self.enabled:
            self.stream.write('\r\x1b[K')
            self.stream.flush()


# ----------------------------------------------------------------------------------------------
# Trajectory


def trajectory(duration: float, rate: float = SAMPLE_RATE) -> tuple:
    """
    Return times (N,), positions (N, 3) (m, world) and 3-2-1 Euler angles (N, 3) (rad).

    Position c + A sin(w_p f t + phi) and Euler angles E sin(w_o g t + psi); the base
    frequencies w_p and w_o are set so that the peak speed over a long window is 1 m/s and
    the peak angular rate 1 rad/s. Defined for any duration, so the batch part continues the
    tracking trajectory.
    """
    times = np.arange(int(round(duration * rate))) / rate
    grid = np.linspace(0.0, 600.0, 60_001)
    speed_scale = PEAK_SPEED / np.max(_linear_speed(grid, 1.0))
    for _ in range(3):
        speed_scale *= PEAK_SPEED / np.max(_linear_speed(grid, speed_scale))
    turn_scale = PEAK_ANGULAR_RATE / np.max(_angular_rate(grid, 1.0))
    for _ in range(3):
        turn_scale *= PEAK_ANGULAR_RATE / np.max(_angular_rate(grid, turn_scale))
    position = TRAJECTORY_CENTRE + TRAJECTORY_AMPLITUDE * np.sin(
        speed_scale * TRAJECTORY_FREQUENCY * times[:, None] + TRAJECTORY_PHASE)
    euler = EULER_AMPLITUDE * np.sin(turn_scale * EULER_FREQUENCY * times[:, None]
                                     + EULER_PHASE)
    return times, position, euler


def _linear_speed(times: np.ndarray, scale: float) -> np.ndarray:
    rate = scale * TRAJECTORY_FREQUENCY
    return np.linalg.norm(TRAJECTORY_AMPLITUDE * rate
                          * np.cos(rate * times[:, None] + TRAJECTORY_PHASE), axis=-1)


def _angular_rate(times: np.ndarray, scale: float) -> np.ndarray:
    rate = scale * EULER_FREQUENCY
    euler = EULER_AMPLITUDE * np.sin(rate * times[:, None] + EULER_PHASE)
    euler_rate = EULER_AMPLITUDE * rate * np.cos(rate * times[:, None] + EULER_PHASE)
    omega = np.einsum('nk,nkj->nj', euler_rate, fk_baselines.euler_rate_axes(euler))
    return np.linalg.norm(omega, axis=-1)


def measured_peaks(times: np.ndarray, position: np.ndarray, euler: np.ndarray) -> tuple:
    """Return the peak speed (m/s) and angular rate (rad/s) of sampled motion (differences)."""
    step = times[1] - times[0]
    speed = np.linalg.norm(np.diff(position, axis=0), axis=-1) / step
    quaternion = fk_protocol.quaternion_from_euler_zyx(euler)
    turn = fk_protocol.quaternion_angle(quaternion[:-1], quaternion[1:]) / step
    return float(np.max(speed)), float(np.max(turn))


def _poses(position: np.ndarray, euler: np.ndarray) -> np.ndarray:
    return dualquat.from_quaternion_translation(fk_protocol.quaternion_from_euler_zyx(euler),
                                                position)


def _pose_errors(poses: np.ndarray, position: np.ndarray, quaternion: np.ndarray) -> tuple:
    return fk_protocol.pose_errors(dualquat.translation(poses), dualquat.rotation(poses),
                                   position, quaternion)


# ----------------------------------------------------------------------------------------------
# 1. Tracking


def _timing_row(times_ns: np.ndarray, iterations: np.ndarray, position_error: np.ndarray,
                angle_error: np.ndarray, **extra: Any) -> Dict[str, Any]:
    micro = times_ns / 1e3
    return {'median_us': float(np.median(micro)), 'p99_us': float(np.percentile(micro, 99)),
            'median_iterations': float(np.median(iterations)),
            'max_iterations': int(np.max(iterations)),
            'max_position_error_m': float(np.max(position_error)),
            'max_angle_error_deg': float(np.degrees(np.max(angle_error))), **extra}


TRACKING_BLOCK = 500
"""Samples each solver tracks before the next takes its turn (see :func:`tracking`)."""


def tracking(robot: Any, duration: float, progress: Progress) -> Dict[str, Any]:
    """
    Track the trajectory with warm starts: ours against scipy LM (FD and analytic).

    The solvers take turns over blocks of :data:`TRACKING_BLOCK` samples, each continuing
    from its own last result, so that a change in the load of the machine during the run
    affects all of them alike and the ratios stay fair.
    """
    times, position, euler = trajectory(duration)
    if len(times) < 2:
        raise CliError(f'--duration: {duration} s gives fewer than 2 samples at 1 kHz')
    truth = _poses(position, euler)
    quaternion = dualquat.rotation(truth)
    lengths = robot.lengths(truth)
    peak_speed, peak_rate = measured_peaks(times, position, euler)
    geometry = _geometry(robot)
    trackers = {'dq_newton': OursTracker(_solver(robot), lengths, truth[0]),
                'scipy_lm_fd': ScipyTracker(geometry, lengths, truth[0], analytic=False),
                'scipy_lm_analytic': ScipyTracker(geometry, lengths, truth[0], analytic=True)}
    for begin in range(0, len(times), TRACKING_BLOCK):
        block = range(begin, min(begin + TRACKING_BLOCK, len(times)))
        progress.show(f'tracking: samples {begin}..{block[-1]} of {len(times)}')
        for tracker in trackers.values():
            with no_gc():
                tracker.advance(block)
    rows = {name: tracker.row(position, quaternion) for name, tracker in trackers.items()}
    ours = rows['dq_newton']['median_us']
    return {
        'samples': len(times), 'rate_hz': SAMPLE_RATE,
        'peak_speed_m_s': peak_speed, 'peak_angular_rate_rad_s': peak_rate,
        'ratio_scipy_fd': rows['scipy_lm_fd']['median_us'] / ours,
        'ratio_scipy_analytic': rows['scipy_lm_analytic']['median_us'] / ours,
        'solvers': rows,
    }


class OursTracker:
    """Solve samples in order, each warm-started from the previous solution; ns per solve."""

    def __init__(self, solver: Any, lengths: np.ndarray, start: np.ndarray) -> None:
        """Prepare result arrays for every sample of ``lengths`` (N, n), from pose ``start``."""
        count = len(lengths)
        self.solver, self.lengths, self.pose = solver, lengths, start
        self.poses = np.empty((count, 8))
        self.times_ns = np.empty(count)
        self.iterations = np.empty(count, dtype=int)
        self.converged = np.empty(count, dtype=bool)

    def advance(self, indices: range) -> None:
        """Solve the samples ``indices`` (consecutive, after those already solved)."""
        clock, solve = time.perf_counter_ns, self.solver.solve
        for k in indices:
            begin = clock()
            result = solve(self.lengths[k], initial=self.pose)
            self.times_ns[k] = clock() - begin
            self.pose = result.pose
            self.poses[k] = result.pose
            self.iterations[k] = result.iterations
            self.converged[k] = result.converged

    def row(self, position: np.ndarray, quaternion: np.ndarray) -> Dict[str, Any]:
        """Return timing, iterations and worst errors against the true poses."""
        position_error, angle_error = _pose_errors(self.poses, position, quaternion)
        return _timing_row(self.times_ns, self.iterations, position_error, angle_error,
                           converged_pct=100.0 * float(np.mean(self.converged)))


class ScipyTracker:
    """
    ``least_squares(method='lm')`` on (rotation vector, t), warm-started like :class:`OursTracker`.

    Iterations are scipy's function evaluations (``nfev``); with the analytic Jacobian the
    row also gives the median number of Jacobian evaluations (``njev``). scipy's default
    tolerances (ftol = xtol = gtol = 1e-8) are kept; the rows report the accuracy reached.
    """

    def __init__(self, geometry: fk_baselines.CableGeometry, lengths: np.ndarray,
                 start: np.ndarray, analytic: bool) -> None:
        """Prepare result arrays; ``analytic`` selects the Jacobian (else finite differences)."""
        from scipy.optimize import least_squares
        self.least_squares = least_squares
        self.problem = fk_baselines.RotationVectorProblem(geometry)
        self.jac = self.problem.jacobian if analytic else '2-point'
        self.analytic = analytic
        count = len(lengths)
        self.lengths = lengths
        self.states = np.empty((count, 6))
        self.times_ns = np.empty(count)
        self.evaluations = np.empty(count, dtype=int)
        self.jacobians = np.zeros(count, dtype=int)
        self.state = np.concatenate([fk_baselines.rotation_vector_from_quaternion(
            dualquat.rotation(start)), dualquat.translation(start)])

    def advance(self, indices: range) -> None:
        """Solve the samples ``indices`` (consecutive, after those already solved)."""
        clock, problem = time.perf_counter_ns, self.problem
        for k in indices:
            problem.measured = self.lengths[k]
            begin = clock()
            result = self.least_squares(problem.residuals, self.state, jac=self.jac,
                                        method='lm')
            self.times_ns[k] = clock() - begin
            self.state = result.x
            self.states[k] = result.x
            self.evaluations[k] = result.nfev
            self.jacobians[k] = result.njev or 0

    def row(self, position: np.ndarray, quaternion: np.ndarray) -> Dict[str, Any]:
        """Return timing, evaluations and worst errors against the true poses."""
        position_error, angle_error = fk_protocol.pose_errors(
            self.states[:, 3:], fk_baselines.quaternion_from_rotation_vector(self.states[:, :3]),
            position, quaternion)
        extra = {'median_jacobians': float(np.median(self.jacobians))} if self.analytic else {}
        return _timing_row(self.times_ns, self.evaluations, position_error, angle_error, **extra)


# ----------------------------------------------------------------------------------------------
# 2. Robustness


def robustness(robot: Any, count: int, seed: int, timing_subset: int,
               progress: Progress) -> Dict[str, Any]:
    """
    Run the robustness protocol noise-free and noisy for our solver and the LM baseline.

    Besides success against the truth, each row gives ``at_reference_pct``: how often the
    run ends at the least-squares solution reached from the true pose (within 0.1 mm and
    0.01 deg), which separates failures of the iteration from the estimation error the
    noise and stretch cause by themselves (``reference_success_pct`` per case).
    """
    rng = np.random.default_rng(seed)
    offsets = np.asarray(robot.length_offsets)
    progress.show(f'robustness: drawing {count} statically feasible poses')
    began = time.perf_counter()
    try:
        sample = fk_protocol.sample_feasible_poses(np.asarray(robot.frame_anchors),
                                                   np.asarray(robot.platform_anchors),
                                                   offsets, count, rng)
    except RuntimeError as error:
        raise CliError(f'{ROBOT_FILE}: {error}') from None
    sampling_s = time.perf_counter() - began
    unit_position, unit_euler = fk_protocol.unit_perturbations(count, rng)
    cases = {'noise-free': sample.lengths,
             'noisy': fk_protocol.noisy_lengths(sample, offsets, rng)}
    subset = np.arange(min(timing_subset, count))
    plain = _solver(robot, tolerance=1e-9, max_iterations=30, fallback=False)
    solvers = {
        'dq_newton': _ours_runner(plain),
        'dq_newton+cold_start': _ours_runner(_solver(robot, tolerance=1e-9, max_iterations=30,
                                                     fallback=True)),
        'euler_lm': _lm_runner(fk_baselines.EulerLM(_geometry(robot), tolerance=1e-9,
                                                    max_iterations=30, damping=1e-6)),
    }
    start_position = sample.position + fk_protocol.POSITION_PERTURBATION * unit_position
    inside = _inside(robot, start_position)
    # The fallback's residual test needs to know the noise level of the noisy case (5 sigma).
    stddevs = {'noise-free': None, 'noisy': fk_protocol.NOISE_STDDEV}
    truth = _poses(sample.position, sample.euler)
    rows: List[Dict[str, Any]] = []
    failures: Dict[str, Any] = {}
    references: Dict[str, Any] = {}
    for case, lengths in cases.items():
        reference = np.asarray(plain.solve_batch(lengths, truth).pose)
        ref_position, ref_quaternion = dualquat.translation(reference), dualquat.rotation(
            reference)
        references[case] = 100.0 * float(np.mean(fk_protocol.successes(
            *fk_protocol.pose_errors(ref_position, ref_quaternion, sample.position,
                                     sample.quaternion))))
        for theta in fk_protocol.THETA_MAX_DEG:
            start_euler = sample.euler + np.radians(theta) * unit_euler
            for name, runner in solvers.items():
                progress.show(f'robustness: {case}, theta {theta} deg, {name}')
                row, position, quaternion = runner(lengths, start_position, start_euler, subset,
                                                   stddevs[case])
                success = fk_protocol.successes(*fk_protocol.pose_errors(
                    position, quaternion, sample.position, sample.quaternion))
                distance, angle = fk_protocol.pose_errors(position, quaternion, ref_position,
                                                          ref_quaternion)
                at_reference = (distance <= 1e-4) & (angle <= np.radians(0.01))
                rows.append({'case': case, 'theta_deg': theta, 'solver': name,
                             'success_pct': 100.0 * float(np.mean(success)),
                             'success_start_in_bounds_pct': _percent(success, inside),
                             'at_reference_pct': 100.0 * float(np.mean(at_reference)), **row})
                if name == 'dq_newton' and not np.all(success):
                    failures[f'{case} {theta} deg'] = np.flatnonzero(~success)[:20].tolist()
    return {'poses': count, 'drawn_for_feasibility': sample.drawn,
            'feasible_fraction': count / sample.drawn, 'sampling_s': sampling_s,
            'starts_in_bounds_pct': 100.0 * float(np.mean(inside)),
            'reference_success_pct': references,
            'rows': rows, 'dq_newton_failures_first_20': failures}


def _inside(robot: Any, position: np.ndarray) -> np.ndarray:
    if robot.workspace_min is None:
        return np.ones(len(position), dtype=bool)
    return np.all((position >= robot.workspace_min) & (position <= robot.workspace_max), axis=1)


def _percent(flags: np.ndarray, where: np.ndarray) -> float:
    return 100.0 * float(np.mean(flags[where])) if np.any(where) else float('nan')


def _summary(iterations: np.ndarray, elapsed: float, single_ns: np.ndarray,
             converged: np.ndarray) -> Dict[str, Any]:
    return {'mean_iterations': float(np.mean(iterations)),
            'p99_iterations': float(np.percentile(iterations, 99)),
            'converged_pct': 100.0 * float(np.mean(converged)),
            'batch_us_per_pose': 1e6 * elapsed / len(iterations),
            'single_median_us': float(np.median(single_ns)) / 1e3,
            'single_p99_us': float(np.percentile(single_ns, 99)) / 1e3}


def _ours_runner(solver: Any) -> Callable:
    def run_ours(lengths: np.ndarray, start_position: np.ndarray, start_euler: np.ndarray,
                 subset: np.ndarray, stddev: Any) -> tuple:
        starts = _poses(start_position, start_euler)
        stddev = stddev if solver.fallback else None
        with no_gc():
            began = time.perf_counter()
            result = solver.solve_batch(lengths, starts, stddev=stddev)
            elapsed = time.perf_counter() - began
            single = _time_each(lambda k: solver.solve(lengths[k], initial=starts[k],
                                                       stddev=stddev), subset)
        row = _summary(np.asarray(result.iterations), elapsed, single,
                       np.asarray(result.converged))
        row['cold_start_pct'] = 100.0 * float(np.mean(result.cold_start))
        pose = np.asarray(result.pose)
        return row, dualquat.translation(pose), dualquat.rotation(pose)
    return run_ours


def _lm_runner(solver: fk_baselines.EulerLM) -> Callable:
    def run_lm(lengths: np.ndarray, start_position: np.ndarray, start_euler: np.ndarray,
               subset: np.ndarray, stddev: Any) -> tuple:
        starts = np.concatenate([start_position, start_euler], axis=1)
        with no_gc():
            began = time.perf_counter()
            result = solver.solve(lengths, starts)
            elapsed = time.perf_counter() - began
            single = _time_each(lambda k: solver.solve(lengths[k:k + 1], starts[k:k + 1]),
                                subset)
        row = _summary(result['iterations'], elapsed, single, result['converged'])
        state = result['state']
        return row, state[:, :3], fk_protocol.quaternion_from_euler_zyx(state[:, 3:])
    return run_lm


def _time_each(solve: Callable[[int], Any], indices: np.ndarray) -> np.ndarray:
    clock = time.perf_counter_ns
    out = np.empty(len(indices))
    for slot, k in enumerate(indices):
        begin = clock()
        solve(int(k))
        out[slot] = clock() - begin
    return out


# ----------------------------------------------------------------------------------------------
# 3. Batch


def batch(robot: Any, count: int, loop_subset: int, seed: int,
          progress: Progress) -> Dict[str, Any]:
    """Measure solve_batch throughput against a loop over solve on the same rows."""
    _, position, euler = trajectory(count / SAMPLE_RATE)
    truth = _poses(position, euler)
    quaternion = dualquat.rotation(truth)
    lengths = robot.lengths(truth)
    rng = np.random.default_rng(seed + 1)
    unit_position, unit_euler = fk_protocol.unit_perturbations(count, rng)
    starts = {
        'previous_sample': np.concatenate([truth[:1], truth[:-1]]),
        'perturbed_10deg': _poses(position + fk_protocol.POSITION_PERTURBATION * unit_position,
                                  euler + np.radians(BATCH_THETA_DEG) * unit_euler),
    }
    solver = _solver(robot)
    subset = np.arange(min(loop_subset, count))
    out: Dict[str, Any] = {'measurements': count, 'loop_subset': len(subset)}
    rows = {}
    # Load the batch kernel from its cache first: the tracking part used only the single-solve
    # entry point, and loading another costs 0.1-0.2 s, which the first timing included.
    solver.solve_batch(lengths[:2], truth[:2])
    for name, initial in starts.items():
        progress.show(f'batch: solve_batch of {count}, {name}, {BATCH_RUNS} runs')
        with no_gc():
            times = []
            for _ in range(BATCH_RUNS):
                began = time.perf_counter()
                result = solver.solve_batch(lengths, initial)
                times.append(time.perf_counter() - began)
            elapsed = float(np.median(times))
            progress.show(f'batch: loop over solve on {len(subset)}, {name}')
            looped = np.empty((len(subset), 8))
            began = time.perf_counter()
            for k in subset:
                looped[k] = solver.solve(lengths[k], initial=initial[k]).pose
            loop_elapsed = time.perf_counter() - began
        poses = np.asarray(result.pose)
        position_error, angle_error = _pose_errors(poses, position, quaternion)
        same = np.where(np.sum(poses[subset] * looped, axis=-1, keepdims=True) < 0, -1.0, 1.0)
        rows[name] = {
            'batch_poses_per_s': count / elapsed,
            'loop_poses_per_s': len(subset) / loop_elapsed,
            'ratio': (count / elapsed) / (len(subset) / loop_elapsed),
            'mean_iterations': float(np.mean(result.iterations)),
            'converged_pct': 100.0 * float(np.mean(result.converged)),
            'max_position_error_m': float(np.max(position_error)),
            'max_angle_error_deg': float(np.degrees(np.max(angle_error))),
            'max_batch_vs_loop': float(np.max(np.abs(poses[subset] - same * looped))),
        }
    out['starts'] = rows
    return out


# ----------------------------------------------------------------------------------------------
# Multistart


def multistart(messages: int, jumps: int, seed: int, progress: Progress) -> Dict[str, Any]:
    """Count the multistart's false triggers and the wrong poses after jumps, per robot."""
    clean, jumped = [], []
    # Compile or load the stream kernel first: from an empty numba cache the first stream's
    # us_per_message included the compilation (45 µs a message against 6.6 warm, 12-24).
    warm_up = _load_robot(MULTISTART_ROBOTS[0])
    _stream(warm_up, path_poses(warm_up, 3), 0.0, np.random.default_rng(seed))
    for name in MULTISTART_ROBOTS:
        robot = _load_robot(name)
        rng = np.random.default_rng(seed)
        progress.show(f'multistart: {name}, {messages} noisy messages along a path')
        clean.append({'robot': name, **false_triggers(robot, path_poses(robot, messages + 1),
                                                      MULTISTART_STDDEV, rng)})
        truth = jump_poses(robot, jumps + 1, rng)
        for case, stddev in (('exact', 0.0), ('noisy', MULTISTART_STDDEV)):
            progress.show(f'multistart: {name}, {jumps} jumps, {case} lengths')
            jumped.append({'robot': name, 'lengths': case,
                           **jump_outcomes(robot, truth, stddev, rng)})
    return {'stddev_m': MULTISTART_STDDEV, 'messages': messages, 'jumps': jumps,
            'clean_streams': clean, 'jump_streams': jumped}


def path_poses(robot: Any, count: int, rate: float = SAMPLE_RATE) -> np.ndarray:
    """Return poses (count, 8) of a slow Lissajous path over the middle of the bounds."""
    low, high = np.asarray(robot.workspace_min), np.asarray(robot.workspace_max)
    t = np.arange(count)[:, None] / rate
    position = (low + high) / 2 + 0.3 * (high - low) * np.sin(
        2 * np.pi * np.array([0.05, 0.07, 0.09]) * t + np.array([0.0, 1.0, 2.0]))
    angles = 0.2 * np.sin(2 * np.pi * np.array([0.06, 0.08, 0.1]) * t + np.array([0.5, 0.0, 1.5]))
    return dualquat.from_quaternion_translation(
        dualquat.quaternion_from_rpy(angles[:, 0], angles[:, 1], angles[:, 2]), position)


def jump_poses(robot: Any, count: int, rng: np.random.Generator) -> np.ndarray:
    """Return independent poses (count, 8): consecutive ones are jumps of metres."""
    low, high = np.asarray(robot.workspace_min), np.asarray(robot.workspace_max)
    position = low + (high - low) * rng.uniform(0.1, 0.9, size=(count, 3))
    angles = rng.uniform(-MULTISTART_EULER_LIMIT, MULTISTART_EULER_LIMIT, size=(count, 3))
    return dualquat.from_quaternion_translation(
        dualquat.quaternion_from_rpy(angles[:, 0], angles[:, 1], angles[:, 2]), position)


def _stream(robot: Any, poses: np.ndarray, stddev: float, rng: np.random.Generator) -> tuple:
    """Return the estimator (warm at poses[0]), the lengths of poses[1:] and the outcome."""
    from cdpr_dq.estimation.estimator import CableStateEstimator, EstimatorSettings
    lengths = robot.lengths(poses[1:])
    lengths = lengths + rng.normal(0.0, stddev, lengths.shape) if stddev > 0 else lengths
    count, n = lengths.shape
    estimator = CableStateEstimator(robot, EstimatorSettings(
        cable_length_stddev=MULTISTART_STDDEV, initial_pose=poses[0]))
    no_values = np.zeros(count, dtype=np.int64)
    result = estimator.process_stream(
        [robot.cable_names], no_values, lengths, np.full(count, n), np.zeros((count, n)),
        no_values, np.zeros((count, n)), no_values,
        1_000_000 * (np.arange(count, dtype=np.int64) + 1), no_values)
    return estimator, lengths, result


def _upper_95(events: int, trials: int) -> float:
    """Return the one-sided 95 % Poisson upper bound of a rate: χ²_{2k+2}(0.95) / 2 / N."""
    from cdpr_dq.estimation import chi2
    return chi2.quantile(0.05, 2 * events + 2) / 2.0 / trials


def false_triggers(robot: Any, poses: np.ndarray, stddev: float,
                   rng: np.random.Generator) -> Dict[str, Any]:
    """Return the multistarts (and other events) on lengths with σ noise only."""
    from cdpr_dq.estimation.estimator import DropReason, Event
    estimator, _, result = _stream(robot, poses, stddev, rng)
    counts, count = estimator.counts, len(poses) - 1
    triggers = counts[Event.MULTISTART]
    return {'messages': count, 'false_triggers': triggers, 'false_trigger_rate': triggers / count,
            'false_trigger_rate_upper_95': _upper_95(triggers, count),
            'fault_isolations': counts[Event.FAULT_ISOLATED],
            'dropped': sum(counts[reason] for reason in DropReason),
            'us_per_message': 1e6 * result.solve_time_s / count}


def jump_outcomes(robot: Any, truth: np.ndarray, stddev: float,
                  rng: np.random.Generator) -> Dict[str, Any]:
    """Return how the messages at ``truth[1:]``, each a jump from the last, were published."""
    from cdpr_dq.estimation.estimator import DropReason, Event
    estimator, lengths, result = _stream(robot, truth, stddev, rng)
    counts, count = estimator.counts, len(truth) - 1
    rows = result.rows
    target = truth[1:][rows]
    plain = _solver(robot, fallback=False)
    reference = np.asarray(plain.solve_batch(lengths[rows], target).pose)
    distance, angle = _pose_errors(result.pose, dualquat.translation(reference),
                                   dualquat.rotation(reference))
    wrong = ~((distance <= WRONG_POSITION) & (angle <= WRONG_ANGLE))
    right = ~wrong
    position_error, angle_error = _pose_errors(result.pose, dualquat.translation(target),
                                               dualquat.rotation(target))
    old_rule = _solver(robot).solve_batch(lengths, truth[:-1], stddev=MULTISTART_STDDEV)
    reference = np.asarray(plain.solve_batch(lengths, truth[1:]).pose)
    old_distance, old_angle = _pose_errors(np.asarray(old_rule.pose),
                                           dualquat.translation(reference),
                                           dualquat.rotation(reference))
    old_wrong = old_rule.converged & ((old_distance > WRONG_POSITION) | (old_angle > WRONG_ANGLE))
    return {'published': len(rows), 'wrong_poses': int(np.sum(wrong)),
            'wrong_pose_rate': float(np.sum(wrong)) / count,
            'wrong_pose_rate_upper_95': _upper_95(int(np.sum(wrong)), count),
            'wrong_poses_5sigma_rule': int(np.sum(old_wrong)),
            'multistarts': counts[Event.MULTISTART], 'cold_starts': counts[Event.COLD_START],
            'dropped': sum(counts[reason] for reason in DropReason),
            'max_right_position_error_m': float(np.max(position_error[right], initial=0.0)),
            'max_right_angle_error_deg': float(np.degrees(np.max(angle_error[right],
                                                                 initial=0.0))),
            'us_per_message': 1e6 * result.solve_time_s / count}


# ----------------------------------------------------------------------------------------------
# Targets and plot


def targets(results: Dict[str, Any]) -> Dict[str, Dict[str, Any]]:
    """Return each target with its measured value and whether it is met."""
    track = results['tracking']
    ours = track['solvers']['dq_newton']
    out = {
        'tracking_median_us': check_target(ours['median_us'], TARGET_MEDIAN_US, 'max'),
        'ratio_scipy_fd': check_target(track['ratio_scipy_fd'], TARGET_RATIO_FD, 'min'),
        'ratio_scipy_analytic': check_target(track['ratio_scipy_analytic'],
                                             TARGET_RATIO_ANALYTIC, 'min'),
        'tracking_median_iterations': check_target(ours['median_iterations'],
                                                   TARGET_MEDIAN_ITERATIONS, 'max'),
    }
    if 'robustness' in results:
        rows = results['robustness']['rows']
        for solver, suffix in (('dq_newton', ''), ('dq_newton+cold_start', '_with_cold_start')):
            ours_rows = [row for row in rows if row['solver'] == solver]
            clean = [row['success_pct'] for row in ours_rows if row['case'] == 'noise-free']
            out['worst_success_pct_noise_free' + suffix] = check_target(
                min(clean), 100.0 * TARGET_SUCCESS, 'min')
            margin = min(row['success_pct'] - _lm_success(rows, row) for row in ours_rows)
            out['worst_margin_over_lm_pct' + suffix] = check_target(margin, 0.0, 'min')
    out['batch_poses_per_s'] = check_target(
        results['batch']['starts']['previous_sample']['batch_poses_per_s'],
        TARGET_POSES_PER_S, 'min')
    if 'multistart' in results:
        for row in results['multistart']['clean_streams']:
            out[f"false_trigger_rate_upper_95_{row['robot'].removesuffix('.yaml')}"] = \
                check_target(row['false_trigger_rate_upper_95'], TARGET_FALSE_TRIGGER_RATE,
                             'max')
        for row in results['multistart']['jump_streams']:
            out[f"wrong_poses_{row['lengths']}_jumps_{row['robot'].removesuffix('.yaml')}"] = \
                check_target(row['wrong_poses'], TARGET_WRONG_POSES, 'max')
    return out


def _lm_success(rows: List[Dict[str, Any]], row: Dict[str, Any]) -> float:
    return next(other['success_pct'] for other in rows if other['solver'] == 'euler_lm'
                and other['case'] == row['case'] and other['theta_deg'] == row['theta_deg'])


def write_plot(rows: List[Dict[str, Any]], path: str) -> None:
    """Write success and at-reference rates against theta_max to a PNG, atomically."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    figure, panels = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    solvers = list(dict.fromkeys(row['solver'] for row in rows))
    for axes, key, title in ((panels[0], 'success_pct', 'within 0.1 m and 1 deg of the truth'),
                             (panels[1], 'at_reference_pct',
                              'at the least-squares solution found from the truth')):
        for case, style in (('noise-free', '-'), ('noisy', '--')):
            for colour, solver in enumerate(solvers):
                chosen = [row for row in rows if row['case'] == case and row['solver'] == solver]
                axes.plot([row['theta_deg'] for row in chosen], [row[key] for row in chosen],
                          style, marker='o', color=f'C{colour}', label=f'{solver}, {case}')
        axes.set_xlabel('theta_max, deg (start: ±1 m, ±theta_max per Euler angle)')
        axes.set_title(title, fontsize='medium')
        axes.grid(True, alpha=0.3)
    panels[0].set_ylabel('runs, %')
    panels[1].legend(fontsize='small')
    figure.suptitle('CoGiRo forward kinematics from perturbed starts')
    figure.tight_layout()
    directory = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(suffix='.png', dir=directory)
    os.close(handle)
    try:
        figure.savefig(temporary, dpi=120)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
    finally:
        plt.close(figure)
