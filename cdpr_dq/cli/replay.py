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

from cdpr_dq.cli.arguments import number

WORLD_FRAME = 'world'
PLATFORM_FRAME = 'platform'
STATS_TOPIC = '/fk_stats'
STATS_NAMES = ('residual_rms', 'iterations', 'solve_time', 'condition')
BLOCK = 2000
BATCH_BLOCK = 10000
STREAM_BLOCK = 50000
"""Input messages read, estimated and written at a time."""
CACHE_LIMIT = 200000
"""Longest input kept decoded in memory between the survey and the estimation."""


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
    parser.add_argument('--cable-length-stddev', type=number(1e-9, 1.0), default=None,
                        metavar='S', help='standard deviation of a measured length, m, for '
                                          'the covariances (default: the estimator\'s)')
    parser.add_argument('--exact', action='store_true',
                        help='estimate message by message with the node\'s own code path '
                             '(bit for bit the node\'s outputs; slower)')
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


class NotReproducible(Exception):
    """The batched estimation cannot reproduce the live estimator on this stream."""


class Estimation:
    """
    Estimate consecutive blocks of one stream, carrying the live estimator's state across.

    Parameters
    ----------
    robot, settings
        The robot and the estimator settings.
    order : ndarray or None
        Column of each robot cable in the messages of a clean stream (see
        :func:`cdpr_dq.batch_estimator.clean_order`): estimate in batches; None: message by
        message with :class:`cdpr_dq.estimator.CableStateEstimator` itself.

    """

    def __init__(self, robot, settings, order: Optional[np.ndarray],
                 exact: bool = False) -> None:
        """Start from the estimator's initial state."""
        from cdpr_dq.batch_estimator import BatchState
        from cdpr_dq.estimator import CableStateEstimator
        from cdpr_dq.fk import ForwardKinematics
        self.robot, self.settings, self.order, self.exact = robot, settings, order, exact
        self.counts = Counter()
        if order is None:
            self.estimator = CableStateEstimator(robot, settings)
            self.counts = self.estimator.counts
        else:
            self.solver = ForwardKinematics(robot, tolerance=settings.tolerance,
                                            max_iterations=settings.max_iterations)
            self.state = BatchState(warm=settings.initial_pose)

    def block(self, states, progress=None) -> EstimateArrays:
        """
        Estimate the next block of messages (JointStates); the rows are local to it.

        Raises
        ------
        NotReproducible
            In batch mode, when a batch cannot reproduce the live estimator.

        """
        step = BATCH_BLOCK if self.order is not None else BLOCK
        parts = []
        for start in range(0, len(states), step):
            stop = min(start + step, len(states))
            part = (self._batched(states, start, stop) if self.order is not None
                    else self._sequential(states, start, stop))
            part.rows = part.rows + start
            parts.append(part)
            if progress is not None:
                progress.update(stop - start)
        return concatenate(parts, self.counts)

    def _batched(self, states, start: int, stop: int) -> EstimateArrays:
        from cdpr_dq.batch_estimator import estimate_clean
        n, order, rows = self.robot.n, self.order, slice(start, stop)
        lengths = states.positions[rows, :n][:, order]
        rates = states.velocities[rows, :n][:, order] if states.velocity_counts[0] else None
        tensions = states.efforts[rows, :n][:, order] if states.effort_counts[0] else None
        out = estimate_clean(self.robot, self.settings, self.solver, lengths, rates, tensions,
                             states.stamps[rows], self.state)
        if out is None:
            raise NotReproducible()
        arrays, counts = out
        self.counts.update(counts)
        return EstimateArrays(**arrays)

    def _sequential(self, states, start: int, stop: int) -> EstimateArrays:
        from cdpr_dq.estimator import estimate_batch
        messages = [states.message(i) for i in range(start, stop)]
        results, _ = estimate_batch(
            self.robot, self.settings, [m[0] for m in messages], [m[1] for m in messages],
            [m[2] for m in messages], [m[3] for m in messages],
            states.stamps[start:stop].tolist(), states.log_times[start:stop].tolist(),
            estimator=self.estimator, exact=self.exact)
        return arrays_from_results(results)


def estimate(robot, settings, states, progress=None) -> EstimateArrays:
    """
    Estimate every message of ``states`` (a :class:`cdpr_dq.bag.JointStates`) in order.

    Clean streams (see :func:`cdpr_dq.batch_estimator.clean_order`) are estimated in batches,
    which reproduces the live estimator's outputs; any other stream, or a batch that cannot
    reproduce them, goes through the live estimator itself, message by message.  Stamp zero
    falls back to the bag's log time (the node uses its clock).
    """
    from cdpr_dq.batch_estimator import clean_order
    order = clean_order(states, robot)
    if order is not None:
        try:
            return Estimation(robot, settings, order).block(states, progress)
        except NotReproducible:
            if progress is not None:
                progress.done = 0
    return estimate_sequential(robot, settings, states, progress)


def estimate_sequential(robot, settings, states, progress=None) -> EstimateArrays:
    """Estimate message by message with the live node's estimator (its exact code path)."""
    return Estimation(robot, settings, None, exact=True).block(states, progress)


class Outputs:
    """The output topics of a replay on a :class:`cdpr_dq.mcap_writer.BagWriter`."""

    def __init__(self, writer, input_topic: str, input_msgdef=None,
                 wrenches: bool = True) -> None:
        """Register the topics (a copy of the input, /pose, /twist, /odom, /wrench, stats)."""
        from cdpr_dq import cdr
        self.writer = writer
        self.input_topic = input_topic
        self.copy = (writer.add_topic(input_topic, cdr.JOINT_STATE, *input_msgdef)
                     if input_msgdef else writer.add_topic(input_topic, cdr.JOINT_STATE))
        self.channels = {topic: writer.add_topic(topic, msgtype) for topic, msgtype in (
            ('/pose', cdr.POSE_STAMPED), ('/twist', cdr.TWIST_STAMPED),
            ('/odom', cdr.ODOMETRY)) + ((('/wrench', cdr.WRENCH_STAMPED),) if wrenches else ())}
        self.channels[STATS_TOPIC] = writer.add_topic(STATS_TOPIC, cdr.JOINT_STATE)
        self.counts = Counter({topic: 0 for topic in (input_topic, *self.channels)})

    def write(self, states, arrays: EstimateArrays) -> None:
        """Write one block of inputs and their estimates."""
        blocks = self.blocks(states, arrays)
        self.writer.write_blocks(blocks)

    def blocks(self, states, arrays: EstimateArrays) -> list:
        """Return the :class:`cdpr_dq.mcap_writer.Block` of every topic for one block of inputs."""
        from cdpr_dq import cdr, mcap_writer
        rows = arrays.rows
        log_times = states.log_times[rows]
        pose = np.hstack([arrays.position, arrays.orientation[:, 1:],
                          arrays.orientation[:, :1]])
        twist = np.hstack([arrays.linear, arrays.angular])
        values = {
            '/pose': ([WORLD_FRAME], pose, None),
            '/twist': ([PLATFORM_FRAME], twist, arrays.has_twist),
            '/odom': ([WORLD_FRAME, PLATFORM_FRAME],
                      np.hstack([pose, arrays.pose_covariance.reshape(-1, 36), twist,
                                 arrays.twist_covariance.reshape(-1, 36)]), None),
            '/wrench': ([PLATFORM_FRAME], np.hstack([arrays.force, arrays.torque]),
                        arrays.has_wrench)}
        blocks = [mcap_writer.Block(self.copy, np.arange(len(states)), states.log_times,
                                    mcap_writer.block_data(states.raw))]
        self.counts[self.input_topic] += len(states)
        for topic, channel in self.channels.items():
            if topic == STATS_TOPIC:
                stats = np.stack([arrays.residual_rms, arrays.iterations.astype(float),
                                  arrays.solve_time_s, arrays.condition], axis=1)
                data = cdr.serialize_joint_states(STATS_NAMES, arrays.stamps, stats)
                blocks.append(mcap_writer.Block(channel, rows, log_times, data))
                self.counts[topic] += len(rows)
                continue
            strings, value, mask = values[topic]
            picked = slice(None) if mask is None else mask
            data = cdr.serialize_fixed(cdr.fixed_layout(strings, value.shape[1]),
                                       arrays.stamps[picked], value[picked])
            blocks.append(mcap_writer.Block(channel, rows[picked], log_times[picked], data))
            self.counts[topic] += len(data)
        return blocks


def output_blocks(writer, states, arrays: EstimateArrays, input_topic: str,
                  input_msgdef=None) -> list:
    """Register the output topics on ``writer`` and return one block of inputs' blocks."""
    outputs = Outputs(writer, input_topic, input_msgdef, bool(np.any(states.effort_counts)))
    return outputs.blocks(states, arrays)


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

    @property
    def throughput(self) -> float:
        """Input messages per second, end to end."""
        return self.messages_in / self.seconds if self.seconds > 0 else float('inf')


@dataclass
class _Survey:
    """What the first pass over the input found (decoded blocks kept when there is one)."""

    count: int = 0
    names: set = field(default_factory=set)
    efforts: bool = False
    order: Optional[np.ndarray] = None
    clean: bool = True
    last_stamp: int = -1
    presence: Optional[tuple] = None
    cached: Optional[list] = None


def _survey(blocks, robot) -> _Survey:
    """Scan decoded blocks for the cable names, efforts and whether the stream is clean."""
    from cdpr_dq.batch_estimator import clean_order
    survey = _Survey(cached=[])
    for states in blocks:
        survey.count += len(states)
        survey.names.update(*states.names)
        survey.efforts |= bool(np.any(states.effort_counts))
        order = clean_order(states, robot) if survey.clean else None
        presence = (int(states.velocity_counts[0]), int(states.effort_counts[0]))
        survey.clean = bool(
            order is not None and (survey.order is None or np.array_equal(order, survey.order))
            and (survey.presence is None or presence == survey.presence)
            and states.stamps[0] > survey.last_stamp)
        survey.order, survey.presence = order, presence
        survey.last_stamp = int(states.stamps[-1])
        if survey.cached is not None:
            survey.cached.append(states)
            if survey.count > CACHE_LIMIT:
                survey.cached = None
    if not survey.clean:
        survey.order = None
    return survey


def replay(input_path, output_path, robot, settings, input_topic: str = '/cable_states',
           overwrite: bool = False, progress: bool = True, exact: bool = False) -> ReplaySummary:
    """
    Read, estimate and write; return the summary.

    A clean stream is estimated in batches (:mod:`cdpr_dq.batch_estimator`), any other with
    the node's vectorized :func:`cdpr_dq.estimator.estimate_batch`; ``exact`` runs the node's
    per-message path instead (bit for bit the node's outputs, slower).

    The input is read in blocks of :data:`STREAM_BLOCK` messages, first for a survey (the
    cable names, whether the stream is clean), then for the estimation; inputs longer than
    :data:`CACHE_LIMIT` messages are read twice instead of being kept decoded, so memory does
    not grow with the length of the bag.

    Raises
    ------
    BagError
        For a bad bag or cable names that do not match the robot's.

    """
    from cdpr_dq import bag, cdr, mcap_writer
    start = time.perf_counter()
    output_path = Path(output_path)
    mcap_writer.check_output_path(output_path, overwrite)
    with bag.open_reader(input_path) as reader:
        connection = bag.topic_connections(reader, Path(input_path), input_topic,
                                           cdr.JOINT_STATE)[0]

    def decoded():
        for raws, log_times in bag.iter_raw(input_path, input_topic, block=STREAM_BLOCK):
            yield bag.decode_joint_states(raws, log_times, input_path, input_topic)

    survey = _survey(decoded(), robot)
    if survey.count == 0:
        raise bag.BagError(f'{input_path}: empty bag (no messages on {input_topic})')
    bag.check_cable_names([tuple(survey.names)], robot.cable_names, input_path)
    msgdef = None
    if connection.msgdef.data:
        msgdef = (connection.msgdef.data,
                  'ros2idl' if connection.msgdef.data.startswith('=' * 80 + '\nIDL: ')
                  else 'ros2msg')
    if exact:
        plans = [(None, True)]
    elif survey.order is not None:
        # A batch that cannot reproduce the node falls back to the node's own path.
        plans = [(survey.order, False), (None, True)]
    else:
        plans = [(None, False)]
    for order, exact_path in plans:
        try:
            result = _estimate_and_write(survey, decoded, Estimation(
                robot, settings, order, exact_path), output_path, overwrite, input_topic,
                msgdef, progress)
            break
        except NotReproducible:
            continue
    return ReplaySummary(survey.count, *result, time.perf_counter() - start)


def _estimate_and_write(survey, decoded, estimation: Estimation, output_path, overwrite,
                        input_topic, msgdef, progress) -> tuple:
    from cdpr_dq import mcap_writer
    from cdpr_dq.cli.progress import Progress
    from cdpr_dq.estimator import DropReason
    residuals, iterations = [], []
    with Progress(survey.count, 'replay', None if progress else _Silent()) as bar, \
            mcap_writer.BagWriter(output_path, overwrite=overwrite) as writer:
        outputs = Outputs(writer, input_topic, msgdef, survey.efforts)
        for states in (survey.cached if survey.cached is not None else decoded()):
            arrays = estimation.block(states, bar)
            outputs.write(states, arrays)
            residuals.append(arrays.residual_rms)
            iterations.append(arrays.iterations)
    residual = np.concatenate(residuals)
    reasons = {r.value for r in DropReason}
    counts = estimation.counts
    drops = Counter({k.value: v for k, v in counts.items() if k.value in reasons and v})
    events = Counter({k.value: v for k, v in counts.items() if k.value not in reasons and v})
    return (outputs.counts, drops, events,
            float(np.median(residual)) if residual.size else float('nan'),
            float(np.max(residual)) if residual.size else float('nan'),
            float(np.mean(np.concatenate(iterations))) if residual.size else float('nan'))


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
        return CableRobot.from_yaml(params, strict=True)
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
                         args.overwrite, exact=args.exact)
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
