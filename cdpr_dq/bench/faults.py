"""
Fault isolation: one cable's length jumps, and the estimator must name it.

Each robot (``--robots``: the lab robot and CoGiRo with its pulleys, winch scales and
stretch, its tensions measured) follows a slow path through the middle of its workspace at
1 kHz with ``--stddev`` noise on every length. For every cable and every jump of ``--jumps``
mm, the cable's reading is offset from a tenth of the way in to the end of the path (a
slip on the drum), and the stream goes through the node's own per-message kernel
(``CableStateEstimator.process_stream``). Over the faulty messages, each one is classed as
``isolated`` (exactly that cable excluded), ``wrong`` (another excluded), ``suspected`` (not
isolated, the cable named among the two suspects the geometry cannot tell apart), ``missed``
(nothing flagged) or ``dropped``; shares are per jump, with the cable that fared worst and
best. ``--clean`` messages without a fault count the false isolations. Costs are medians of
``process()`` per message in the same run: clean with and without fault isolation, a
message whose exclusion carries on from the previous one, and the first faulty message (the
search over every cable).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.estimator import CableStateEstimator, EstimatorSettings
from cdpr_dq.bench.robots import robot_named
from cdpr_dq.kernel import estimation as kernel

RATE_HZ = 1000.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark options (all with defaults)."""
    parser.add_argument('--robots', default='lab_frame,cogiro',
                        help='comma-separated shipped robot names or paths (default: '
                             '%(default)s)')
    parser.add_argument('--jumps', default='1,2,5,20',
                        help='comma-separated jumps of the faulty cable, mm (default: '
                             '%(default)s)')
    parser.add_argument('--messages', type=int, default=3000,
                        help='messages per case at 1 kHz (default: %(default)s)')
    parser.add_argument('--clean', type=int, default=100_000,
                        help='fault-free messages per robot for the false isolations '
                             '(default: %(default)s)')
    parser.add_argument('--stddev', type=float, default=1e-4,
                        help='length noise σ, m; also the estimator\'s cable_length_stddev '
                             '(default: %(default)s)')
    parser.add_argument('--calls', type=int, default=2000,
                        help='process() calls per timing (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=7, help='noise seed (default: %(default)s)')


def _path(robot, count: int, phase: float = 0.0) -> np.ndarray:
    """Return poses (count, 8) of a slow Lissajous path through the middle of the workspace."""
    low, high = np.asarray(robot.workspace_min), np.asarray(robot.workspace_max)
    t = np.arange(count) / RATE_HZ + phase
    wave = np.stack([np.sin(0.6 * np.pi * t), np.sin(0.4 * np.pi * t + 1.0),
                     np.sin(0.5 * np.pi * t + 2.0)], axis=1)
    rotation = dq.quaternion_from_rpy(0.05 * np.sin(0.3 * t), 0.05 * np.cos(0.35 * t),
                                      0.1 * np.sin(0.2 * t))
    return dq.from_quaternion_translation(rotation, (low + high) / 2 + 0.25 * (high - low) * wave)


class Stream:
    """One robot's noisy readings and measured tensions along a path."""

    def __init__(self, robot, poses: np.ndarray, stddev: float, rng: np.random.Generator):
        """Simulate the readings (the full model) and, for an elastic robot, the tensions."""
        from cdpr_dq.motion import simulation
        self.robot = robot
        self.poses = poses
        self.tensions = simulation.stretching_tensions(robot, poses, np.zeros((len(poses), 6)))
        self.scales = robot.position_scales if robot.position_scales is not None else \
            np.ones(robot.n)
        self.readings = robot.winch_readings(poses, self.tensions) + rng.normal(
            0.0, stddev, (len(poses), robot.n)) / self.scales

    def arrays(self, readings: np.ndarray) -> tuple:
        """Return ``readings`` as the arguments of :meth:`CableStateEstimator.process_stream`."""
        count, n = readings.shape
        efforts = self.tensions if self.tensions is not None else np.zeros((count, n))
        efforts_count = np.full(count, n if self.tensions is not None else 0)
        stamps = 1_000_000 * (np.arange(count, dtype=np.int64) + 1)
        return ([self.robot.cable_names], np.zeros(count, dtype=np.int64), readings,
                np.full(count, n), np.zeros((count, n)), np.zeros(count, dtype=np.int64),
                efforts, efforts_count, stamps, np.zeros(count, dtype=np.int64))

    def message(self, readings: np.ndarray, k: int) -> tuple:
        """Return message k as the arguments of :meth:`CableStateEstimator.process`."""
        efforts = self.tensions[k] if self.tensions is not None else ()
        return self.robot.cable_names, readings[k], (), efforts, 1_000_000 * (k + 1)


def _estimator(stream: Stream, stddev: float, isolation: bool = True) -> CableStateEstimator:
    return CableStateEstimator(stream.robot, EstimatorSettings(
        cable_length_stddev=stddev, initial_pose=stream.poses[0], fault_isolation=isolation))


def _classes(stream: Stream, readings: np.ndarray, cable: int, start: int,
             stddev: float) -> dict:
    """Return the share of each outcome over the faulty messages ``start:``."""
    result = _estimator(stream, stddev).process_stream(*stream.arrays(readings))
    n = stream.robot.n
    codes = result.ints[start:, kernel.I_CABLES_USED:kernel.I_CABLES_USED + n]
    published = result.status[start:] == kernel.PUBLISHED
    excluded = codes == kernel.CABLE_EXCLUDED
    isolated = published & excluded[:, cable] & (excluded.sum(axis=1) == 1)
    wrong = published & excluded.any(axis=1) & ~isolated
    suspected = published & ~excluded.any(axis=1) & (codes[:, cable] == kernel.CABLE_SUSPECTED)
    count = len(published)
    first = np.flatnonzero(isolated)
    return {'isolated': isolated.sum() / count, 'wrong': wrong.sum() / count,
            'to_isolate_ms': first[0] * 1e3 / RATE_HZ if first.size else math.inf,
            'suspected': suspected.sum() / count,
            'missed': (published.sum() - isolated.sum() - wrong.sum() - suspected.sum()) / count,
            'dropped': 1.0 - published.sum() / count}


def _jump_rows(stream: Stream, jumps_mm: list, stddev: float, progress) -> list:
    robot, rows = stream.robot, []
    start = len(stream.poses) // 10
    for jump in jumps_mm:
        per_cable = []
        for cable in range(robot.n):
            readings = stream.readings.copy()
            readings[start:, cable] += jump * 1e-3 / stream.scales[cable]
            per_cable.append(_classes(stream, readings, cable, start, stddev))
            progress()
        isolated = [entry['isolated'] for entry in per_cable]
        delays = [entry.pop('to_isolate_ms') for entry in per_cable]
        rows.append({
            'jump_mm': jump,
            **{key: float(np.mean([entry[key] for entry in per_cable]))
               for key in per_cable[0]},
            'to_isolate_median_ms': float(np.median(delays)),
            'to_isolate_max_ms': float(max(delays)),
            'worst_cable': robot.cable_names[int(np.argmin(isolated))],
            'worst_isolated': float(min(isolated)),
            'best_isolated': float(max(isolated)),
            'cables_isolated_99': sum(value >= 0.99 for value in isolated),
        })
    return rows


def _false_alarms(robot, count: int, stddev: float, rng: np.random.Generator) -> dict:
    """Run ``count`` fault-free messages in blocks; return the exclusions and alarms."""
    excluded = suspected = published = 0
    block = 20_000
    for first in range(0, count, block):
        stream = Stream(robot, _path(robot, min(block, count - first), phase=first / RATE_HZ),
                        stddev, rng)
        estimator = _estimator(stream, stddev)
        result = estimator.process_stream(*stream.arrays(stream.readings))
        codes = result.ints[:, kernel.I_CABLES_USED:kernel.I_CABLES_USED + robot.n]
        ok = result.status == kernel.PUBLISHED
        published += int(ok.sum())
        excluded += int((ok & (codes == kernel.CABLE_EXCLUDED).any(axis=1)).sum())
        suspected += int((ok & (codes == kernel.CABLE_SUSPECTED).any(axis=1)).sum())
    return {'messages': count, 'published': published, 'false_isolations': excluded,
            'false_suspicions': suspected}


def _times(estimator: CableStateEstimator, messages: list) -> list:
    times = []
    for message in messages:
        start = time.perf_counter()
        estimator.process(*message)
        times.append(time.perf_counter() - start)
    return times


def _medians_us(make: dict, messages: dict, rounds: int = 3) -> dict:
    """Return the median µs per message of each case, its rounds interleaved with the others'."""
    times: dict = {name: [] for name in make}
    for _ in range(rounds):
        for name, factory in make.items():
            times[name] += _times(factory(), messages[name])
    return {name: float(np.median(values) * 1e6) for name, values in times.items()}


def _isolable_fault(stream: Stream, stddev: float) -> np.ndarray:
    """Return the readings with a 20 mm fault, from message 1 on, on a cable it isolates."""
    for cable in range(stream.robot.n):
        readings = stream.readings.copy()
        readings[1:, cable] += 0.02 / stream.scales[cable]
        estimator = _estimator(stream, stddev)
        estimator.process(*stream.message(readings, 0))
        if getattr(estimator.process(*stream.message(readings, 1)), 'excluded_cables',
                   ()) == (cable,):
            return readings
    return readings


def _costs(stream: Stream, stddev: float, calls: int) -> dict:
    """Return process() medians, µs: clean with and without isolation, a held fault, onsets."""
    count = min(calls, len(stream.poses))
    clean = [stream.message(stream.readings, k) for k in range(count)]
    readings = _isolable_fault(stream, stddev)

    def held_estimator():
        estimator = _estimator(stream, stddev)
        estimator.process(*stream.message(readings, 0))
        return estimator

    medians = _medians_us(
        {'baseline': lambda: _estimator(stream, stddev, isolation=False),
         'clean': lambda: _estimator(stream, stddev), 'held': held_estimator},
        {'baseline': clean, 'clean': clean,
         'held': [stream.message(readings, k) for k in range(1, count)]})
    baseline, tested, held = medians['baseline'], medians['clean'], medians['held']
    onsets = []
    for k in range(1, min(200, count)):
        fresh = _estimator(stream, stddev)
        fresh.process(*stream.message(stream.readings, k - 1))
        start = time.perf_counter()
        fresh.process(*stream.message(readings, k))
        onsets.append(time.perf_counter() - start)
    return {'clean_without_isolation_us': baseline, 'clean_us': tested,
            'clean_ratio': tested / baseline, 'held_fault_us': held,
            'held_fault_ratio': held / baseline,
            'fault_onset_us': float(np.median(onsets) * 1e6),
            'fault_onset_ratio': float(np.median(onsets) * 1e6) / baseline}


def run(args: argparse.Namespace) -> dict:
    """Run every robot; return the figures."""
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.cli.progress import Progress
    try:
        jumps = [float(value) for value in args.jumps.split(',')]
    except ValueError:
        raise CliError(f'--jumps: expected comma-separated numbers, got {args.jumps!r}') \
            from None
    if args.messages < 20 or args.clean < 1 or args.calls < 10 or not args.stddev > 0:
        raise CliError('--messages >= 20, --clean >= 1, --calls >= 10 and --stddev > 0 '
                       'are needed')
    robots = [robot_named(name, '--robots') for name in args.robots.split(',')]
    rng = np.random.default_rng(args.seed)
    results = {'stddev_m': args.stddev, 'messages_per_case': args.messages,
               'false_alarm_probability': EstimatorSettings().fault_false_alarm_probability}
    total = sum(robot.n for robot in robots) * len(jumps)
    with Progress(total, 'faults') as bar:
        for name, robot in zip(args.robots.split(','), robots):
            stream = Stream(robot, _path(robot, args.messages), args.stddev, rng)
            _estimator(stream, args.stddev).prepare()
            results[name] = {
                'cables': robot.n,
                'jumps': _jump_rows(stream, jumps, args.stddev, bar.update),
                'clean': _false_alarms(robot, args.clean, args.stddev, rng),
                'cost': _costs(stream, args.stddev, args.calls),
            }
    return results
