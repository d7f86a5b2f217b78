"""
``cdpr-dq replay``: estimate every cable state of a bag offline, as fk_node would live.

Reads the JointState messages of ``--input-topic`` from INPUT (a rosbag2 directory with MCAP
or SQLite3 storage, or a bare .mcap), runs them through the same estimator as fk_node and
writes OUTPUT, a rosbag2 MCAP bag with /pose, /twist, /odom, /wrench (when efforts exist) and
a copy of the input topic, each output stamped with its input's header stamp and log time.
/fk_stats (sensor_msgs/JointState, one per pose) carries the solve's residual_rms (m),
iterations, solve_time (s) and condition (of Λ) as named positions.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

WORLD_FRAME = 'world'
PLATFORM_FRAME = 'platform'
OUTPUT_TOPICS = ('/pose', '/twist', '/odom', '/wrench', '/fk_stats')
STATS_TOPIC = '/fk_stats'
STATS_NAMES = ('residual_rms', 'iterations', 'solve_time', 'condition')
BLOCK = 2000
BATCH_BLOCK = 10000


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``replay`` subcommand."""
    parser = subparsers.add_parser(
        'replay', help='estimate the poses of a recorded bag offline (as fk_node would)',
        description=__doc__.split('\n\n')[0].split(': ', 1)[1])
    parser.add_argument('input', metavar='INPUT', help='rosbag2 bag directory or .mcap file')
    parser.add_argument('--output', required=True, metavar='OUTPUT',
                        help='output bag directory (rosbag2, MCAP storage)')
    parser.add_argument('--params', required=True, metavar='ROBOT.yaml',
                        help='robot parameter file')
    parser.add_argument('--input-topic', default='/cable_states',
                        help='JointState topic to estimate from (default: %(default)s)')
    parser.add_argument('--twist-source', default='auto', choices=('auto', 'velocity', 'poses'),
                        help='twist from the length rates, from pose differences, or auto '
                             '(rates when present; default: %(default)s)')
    parser.add_argument('--cable-length-stddev', type=float, default=None, metavar='S',
                        help='standard deviation of a measured length, m, for the '
                             'covariances (default: the estimator\'s)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.set_defaults(func=run)


@dataclass
class EstimateArrays:
    """
    Published estimates of a replay as arrays, one row per output (M rows).

    ``rows`` are the input message indices; twists and wrenches exist where the masks say.
    """

    rows: np.ndarray
    stamps: np.ndarray
    position: np.ndarray
    orientation: np.ndarray          # (M, 4) w, x, y, z
    pose_covariance: np.ndarray      # (M, 6, 6) nav_msgs order
    has_twist: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    twist_covariance: np.ndarray
    has_wrench: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    residual_rms: np.ndarray
    iterations: np.ndarray
    solve_time_s: np.ndarray
    condition: np.ndarray
    counts: Counter = field(default_factory=Counter)


def arrays_from_results(results, rows_offset: int = 0) -> EstimateArrays:
    """Stack the :class:`~cdpr_dq.estimator.Estimate` objects of a result list."""
    from cdpr_dq.estimator import Estimate
    rows = np.array([i for i, r in enumerate(results) if isinstance(r, Estimate)],
                    dtype=np.int64)
    kept = [results[i] for i in rows]
    count = len(kept)

    def stack(name, shape, missing=None):
        if not count:
            return np.zeros((0,) + shape)
        return np.array([getattr(e, name) if getattr(e, name) is not None else missing
                         for e in kept], dtype=float).reshape((count,) + shape)

    zeros3 = np.zeros(3)
    return EstimateArrays(
        rows=rows + rows_offset,
        stamps=np.array([e.stamp_ns for e in kept], dtype=np.int64),
        position=stack('position', (3,)), orientation=stack('orientation', (4,)),
        pose_covariance=stack('pose_covariance', (6, 6)),
        has_twist=np.array([e.linear_velocity is not None for e in kept], dtype=bool),
        linear=stack('linear_velocity', (3,), zeros3),
        angular=stack('angular_velocity', (3,), zeros3),
        twist_covariance=stack('twist_covariance', (6, 6)),
        has_wrench=np.array([e.force is not None for e in kept], dtype=bool),
        force=stack('force', (3,), zeros3), torque=stack('torque', (3,), zeros3),
        residual_rms=np.array([e.residual_rms for e in kept], dtype=float),
        iterations=np.array([e.iterations for e in kept], dtype=np.int64),
        solve_time_s=np.array([e.solve_time_s for e in kept], dtype=float),
        condition=np.array([e.condition for e in kept], dtype=float))


def concatenate(parts, counts: Counter) -> EstimateArrays:
    """Join per-block arrays."""
    names = [f for f in EstimateArrays.__dataclass_fields__ if f != 'counts']
    joined = {name: np.concatenate([getattr(p, name) for p in parts]) for name in names}
    return EstimateArrays(**joined, counts=Counter(counts))


def estimate(robot, settings, states, progress=None) -> EstimateArrays:
    """
    Estimate every message of ``states`` (a :class:`cdpr_dq.bag.JointStates`) in order.

    Clean streams (see :func:`cdpr_dq.batch_estimator.clean_order`) are estimated in batches,
    which reproduces the live estimator's outputs; any other stream, or a batch that cannot
    reproduce them, goes through the live estimator itself, message by message.
    """
    from cdpr_dq.batch_estimator import clean_order
    order = clean_order(states, robot)
    if order is not None:
        arrays = _estimate_batched(robot, settings, states, order, progress)
        if arrays is not None:
            return arrays
        if progress is not None:
            progress.done = 0
    return estimate_sequential(robot, settings, states, progress)


def _estimate_batched(robot, settings, states, order, progress) -> Optional[EstimateArrays]:
    from cdpr_dq.batch_estimator import BatchState, estimate_clean
    from cdpr_dq.fk import ForwardKinematics
    solver = ForwardKinematics(robot, tolerance=settings.tolerance,
                               max_iterations=settings.max_iterations)
    n = robot.n
    lengths = states.positions[:, :n][:, order]
    rates = states.velocities[:, :n][:, order] if states.velocity_counts[0] else None
    tensions = states.efforts[:, :n][:, order] if states.effort_counts[0] else None
    state = BatchState(warm=settings.initial_pose)
    parts, counts = [], Counter()
    for start in range(0, len(states), BATCH_BLOCK):
        block = slice(start, min(start + BATCH_BLOCK, len(states)))
        out = estimate_clean(robot, settings, solver, lengths[block],
                             None if rates is None else rates[block],
                             None if tensions is None else tensions[block],
                             states.stamps[block], state)
        if out is None:
            return None
        arrays, block_counts = out
        arrays['rows'] = arrays['rows'] + start
        parts.append(EstimateArrays(**arrays))
        counts.update(block_counts)
        if progress is not None:
            progress.update(block.stop - start)
    return concatenate(parts, counts)


def estimate_sequential(robot, settings, states, progress=None) -> EstimateArrays:
    """
    Estimate message by message with the live node's estimator (its exact code path).

    This drives :func:`cdpr_dq.estimator.estimate_batch` block by block with its state
    carried over.  Stamp zero falls back to the bag's log time (the node uses its clock).
    """
    from cdpr_dq.estimator import CableStateEstimator, estimate_batch
    estimator = CableStateEstimator(robot, settings)
    parts = []
    for start in range(0, len(states), BLOCK):
        stop = min(start + BLOCK, len(states))
        messages = [states.message(i) for i in range(start, stop)]
        results, counts = estimate_batch(
            robot, settings, [m[0] for m in messages], [m[1] for m in messages],
            [m[2] for m in messages], [m[3] for m in messages],
            states.stamps[start:stop].tolist(), states.log_times[start:stop].tolist(),
            estimator=estimator)
        parts.append(arrays_from_results(results, start))
        if progress is not None:
            progress.update(stop - start)
    return concatenate(parts, estimator.counts)


def output_blocks(writer, states, arrays: EstimateArrays, input_topic: str,
                  input_msgdef=None) -> list:
    """Register the output topics on ``writer`` and return the blocks to write."""
    from cdpr_dq import bag
    rows = arrays.rows
    log_times = states.log_times[rows]
    pose = np.hstack([arrays.position, arrays.orientation[:, 1:], arrays.orientation[:, :1]])
    twist = np.hstack([arrays.linear, arrays.angular])
    odom = np.hstack([pose, arrays.pose_covariance.reshape(-1, 36), twist,
                      arrays.twist_covariance.reshape(-1, 36)])
    wrench = np.hstack([arrays.force, arrays.torque])
    copy_channel = (writer.add_topic(input_topic, bag.JOINT_STATE, *input_msgdef)
                    if input_msgdef else writer.add_topic(input_topic, bag.JOINT_STATE))
    blocks = [bag.Block(copy_channel, np.arange(len(states)), states.log_times,
                        bag.block_data(states.raw))]
    for topic, msgtype, strings, values, mask in (
            ('/pose', bag.POSE_STAMPED, [WORLD_FRAME], pose, None),
            ('/twist', bag.TWIST_STAMPED, [PLATFORM_FRAME], twist, arrays.has_twist),
            ('/odom', bag.ODOMETRY, [WORLD_FRAME, PLATFORM_FRAME], odom, None),
            ('/wrench', bag.WRENCH_STAMPED, [PLATFORM_FRAME], wrench, arrays.has_wrench)):
        if topic == '/wrench' and not np.any(states.effort_counts):
            continue
        channel = writer.add_topic(topic, msgtype)
        picked = slice(None) if mask is None else mask
        data = bag.serialize_fixed(bag.fixed_layout(strings, values.shape[1]),
                                   arrays.stamps[picked], values[picked])
        blocks.append(bag.Block(channel, rows[picked], log_times[picked], data))
    stats = np.stack([arrays.residual_rms, arrays.iterations.astype(float),
                      arrays.solve_time_s, arrays.condition], axis=1)
    blocks.append(bag.Block(writer.add_topic(STATS_TOPIC, bag.JOINT_STATE), rows, log_times,
                            bag.serialize_joint_states(STATS_NAMES, arrays.stamps, stats)))
    return blocks


@dataclass
class ReplaySummary:
    """What a replay did."""

    messages_in: int
    messages_out: Counter
    drops: Counter
    events: Counter
    residual_median: float
    residual_max: float
    iterations_mean: float
    seconds: float
    arrays: Optional[EstimateArrays] = None

    @property
    def throughput(self) -> float:
        """Input messages per second, end to end."""
        return self.messages_in / self.seconds if self.seconds > 0 else float('inf')


def replay(input_path, output_path, robot, settings, input_topic: str = '/cable_states',
           overwrite: bool = False, progress: bool = True) -> ReplaySummary:
    """Read, estimate and write; return the summary.  Raises BagError for a bad bag."""
    from cdpr_dq import bag
    from cdpr_dq.cli.progress import Progress
    from cdpr_dq.estimator import DropReason
    start = time.perf_counter()
    output_path = Path(output_path)
    bag.check_output_path(output_path, overwrite)
    raws, log_times, connection = bag.read_raw(input_path, input_topic, bag.JOINT_STATE)
    states = bag.decode_joint_states(raws, log_times, input_path, input_topic)
    bag.check_cable_names(states, robot.cable_names, input_path)
    with Progress(len(states), 'replay', None if progress else _Silent()) as bar:
        arrays = estimate(robot, settings, states, bar)
    msgdef = None
    if connection.msgdef.data:
        msgdef = (connection.msgdef.data,
                  'ros2idl' if connection.msgdef.data.startswith('=' * 80 + '\nIDL: ')
                  else 'ros2msg')
    with bag.BagWriter(output_path, overwrite=overwrite) as writer:
        blocks = output_blocks(writer, states, arrays, input_topic, msgdef)
        writer.write_blocks(blocks)
    out = Counter({input_topic: len(states), '/pose': len(arrays.rows),
                   '/odom': len(arrays.rows), '/twist': int(arrays.has_twist.sum()),
                   STATS_TOPIC: len(arrays.rows)})
    if np.any(states.effort_counts):
        out['/wrench'] = int(arrays.has_wrench.sum())
    reasons = {r.value for r in DropReason}
    drops = Counter({k.value: v for k, v in arrays.counts.items() if k.value in reasons and v})
    events = Counter({k.value: v for k, v in arrays.counts.items()
                      if k.value not in reasons and v})
    residual = arrays.residual_rms
    return ReplaySummary(
        len(states), out, drops, events,
        float(np.median(residual)) if residual.size else float('nan'),
        float(np.max(residual)) if residual.size else float('nan'),
        float(np.mean(arrays.iterations)) if residual.size else float('nan'),
        time.perf_counter() - start, arrays)


class _Silent:
    def isatty(self) -> bool:
        return False


def load_robot(params: str):
    """Return the CableRobot of a parameter file, or raise CliError naming the problem."""
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.robot import CableRobot
    if not Path(params).is_file():
        raise CliError(f'{params}: no such robot parameter file')
    try:
        return CableRobot.from_yaml(params)
    except (ValueError, OSError) as error:
        raise CliError(f'{params}: {error}') from None


def run(args: argparse.Namespace) -> int:
    """Replay and print the summary."""
    from cdpr_dq.bag import BagError
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.estimator import EstimatorSettings
    robot = load_robot(args.params)
    options = {'twist_source': args.twist_source}
    if args.cable_length_stddev is not None:
        options['cable_length_stddev'] = args.cable_length_stddev
    try:
        settings = EstimatorSettings(**options)
    except ValueError as error:
        raise CliError(f'--{str(error).split(":")[0].replace("_", "-")}: '
                       f'{str(error).split(": ", 1)[-1]}') from None
    try:
        summary = replay(args.input, args.output, robot, settings, args.input_topic,
                         args.overwrite)
    except BagError as error:
        raise CliError(str(error)) from None
    print(format_summary(summary, args.output))
    return 0


def format_summary(summary: ReplaySummary, output) -> str:
    """Return the end-of-replay summary lines."""
    dropped = sum(summary.drops.values())
    lines = [
        f'replay: wrote {output}',
        f'  messages in:   {summary.messages_in}',
        '  messages out:  ' + ', '.join(f'{t} {n}' for t, n in summary.messages_out.items()),
        f'  dropped:       {dropped}' + (' (' + ', '.join(
            f'{k} {v}' for k, v in sorted(summary.drops.items())) + ')' if dropped else ''),
        f'  residual RMS:  median {summary.residual_median:.3g} m, '
        f'max {summary.residual_max:.3g} m',
        f'  iterations:    mean {summary.iterations_mean:.2f}',
        f'  throughput:    {summary.throughput:,.0f} messages/s '
        f'({summary.seconds:.2f} s end to end)',
    ]
    if summary.events:
        lines.insert(4, '  events:        ' + ', '.join(
            f'{k} {v}' for k, v in sorted(summary.events.items())))
    return '\n'.join(lines)
