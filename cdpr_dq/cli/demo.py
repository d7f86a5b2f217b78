"""
``cdpr-dq demo``: trajectory_node → sim_node → fk_node on the shipped lab robot, checked.

Runs the three nodes together in this process (one executor, namespace /cdpr_dq_demo) on
config/lab_frame.yaml and config/waypoints/demo.yaml: the trajectory node plays the waypoints
as pose setpoints, the simulated robot follows them and publishes noisy cable states and its
true pose, the forward-kinematics node estimates the pose from the cable states.  Everything
is recorded; at the end the demo prints a table (poses estimated, position and orientation
error RMS and max against the truth, solve time median and p99, iterations), writes the bag
and a plot into its output directory, and exits with status 1 if an error bound is exceeded.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import Counter, defaultdict
from datetime import datetime
from pathlib import Path

from cdpr_dq.cli.arguments import integer, number
from cdpr_dq.model.inputs import MAX_RATE, MAX_TIME

NAMESPACE = 'cdpr_dq_demo'
BOUNDS = {
    'position error RMS (mm)': 1.0,
    'position error max (mm)': 5.0,
    'orientation error RMS (deg)': 0.25,
    'orientation error max (deg)': 1.0,
}
MIN_COVERAGE = 0.9
"""Fraction of the cable states that must come out as estimated poses matched to the truth."""
RECORDED = (
    ('cable_states', 'sensor_msgs/msg/JointState'),
    ('true_pose', 'geometry_msgs/msg/PoseStamped'),
    ('true_twist', 'geometry_msgs/msg/TwistStamped'),
    ('pose_setpoint', 'geometry_msgs/msg/PoseStamped'),
    ('planned_path', 'nav_msgs/msg/Path'),
    ('pose', 'geometry_msgs/msg/PoseStamped'),
    ('twist', 'geometry_msgs/msg/TwistStamped'),
    ('odom', 'nav_msgs/msg/Odometry'),
    ('wrench', 'geometry_msgs/msg/WrenchStamped'),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    parser = subparsers.add_parser(
        'demo', help='run trajectory_node, sim_node and fk_node together and check the errors',
        description=__doc__.split('\n\n')[0].split(': ', 1)[1])
    parser.add_argument('--output-dir', metavar='DIR',
                        help='where to write the bag and the plot (default: '
                             './cdpr_dq_demo_<date>_<time>; must not exist)')
    parser.add_argument('--duration', type=number(0.0, MAX_TIME, low_open=True), default=None,
                        metavar='S',
                        help='how long to run, s (default: the whole waypoint tour + 0.5 s)')
    parser.add_argument('--params', metavar='ROBOT.yaml',
                        help='robot parameter file (default: the shipped lab_frame.yaml)')
    parser.add_argument('--waypoints', metavar='FILE',
                        help='waypoint file (default: the shipped waypoints/demo.yaml)')
    parser.add_argument('--rate', type=number(0.0, MAX_RATE, low_open=True), default=100.0,
                        metavar='HZ', help='cable state and setpoint rate (default: '
                                           '%(default)s Hz)')
    parser.add_argument('--noise', type=number(0.0, 1.0), default=0.0002, metavar='M',
                        help='standard deviation of the length noise (default: %(default)s m)')
    parser.add_argument('--seed', type=integer(0, 2 ** 63 - 1), default=0,
                        help='noise seed (default: %(default)s)')
    parser.set_defaults(func=run)


def _parameters(values: dict) -> list:
    from rclpy.parameter import Parameter
    return [Parameter(name, value=value) for name, value in values.items()]


class _Recorder:
    """Serialized messages of the demo topics with their receive times (ns), and the offers."""

    def __init__(self, node, names) -> None:
        import importlib

        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from cdpr_dq import qos
        self.node = node
        self.topics = [topic for topic, _ in names]
        self.messages = defaultdict(list)
        self.offers = {}
        for topic, msgtype in names:
            package, _, name = msgtype.split('/')
            message_class = getattr(importlib.import_module(f'{package}.msg'), name)
            # Transient local where the publisher latches, so nothing published before
            # discovery (the planned path) is missed.
            latched = qos.OFFERED[topic].durability == 'transient_local'
            profile = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                                 else DurabilityPolicy.VOLATILE)
            node.create_subscription(message_class, topic,
                                     lambda raw, topic=topic: self._store(topic, raw),
                                     profile, raw=True)

    def _store(self, topic: str, raw: bytes) -> None:
        self.messages[topic].append((time.time_ns(), raw))

    def record_offers(self) -> None:
        """Keep what the publishers of each topic offer, as ``ros2 bag record`` does."""
        from cdpr_dq.nodes.qos import recorded_offer
        for topic in self.topics:
            name = self.node.resolve_topic_name(topic)
            self.offers[topic] = [recorded_offer(info.qos_profile)
                                  for info in self.node.get_publishers_info_by_topic(name)]


class _Solves:
    """Statistics of every result of the fk node's estimator (observed in process)."""

    def __init__(self, estimator) -> None:
        self.rows = []
        self.drops = Counter()
        # The node's path (serialized) and its fallback (deserialized); neither calls the other.
        for name in ('process_serialized', 'process'):
            setattr(estimator, name, self._observed(getattr(estimator, name)))

    def _observed(self, process):
        def observed(*args, **kwargs):
            result = process(*args, **kwargs)
            if hasattr(result, 'reason'):
                self.drops[result.reason.value] += 1
            else:
                self.rows.append((result.stamp_ns, result.residual_rms, result.iterations,
                                  result.solve_time_s, result.condition))
            return result
        return observed


def run_nodes(robot, waypoints_file: Path, duration: float, rate: float, noise: float,
              seed: int) -> tuple:
    """Run the three nodes and a recorder for ``duration`` s; return (recorder, solves)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from cdpr_dq.cli.termination import raise_if_terminated
    from cdpr_dq.nodes.fk_node import FkNode
    from cdpr_dq.nodes.dynamics_parameters import DYNAMICS_PARAMETERS
    from cdpr_dq.nodes.params import ROBOT_PARAMETERS
    from cdpr_dq.nodes.sim_node import SimNode
    from cdpr_dq.nodes.trajectory_node import TrajectoryNode
    # The mass properties too: elastic cables are stretched (sim_node) and solved (fk_node)
    # under the platform's weight.
    geometry = {k: v for k, v in robot.to_parameters().items()
                if k in {spec.name for spec in ROBOT_PARAMETERS + DYNAMICS_PARAMETERS}}
    context = Context()
    rclpy.init(args=[], context=context)
    nodes = []
    try:
        common = {'context': context, 'namespace': NAMESPACE}
        recorder_node = rclpy.create_node('cdpr_demo_recorder', **common)
        nodes.append(recorder_node)
        recorder = _Recorder(recorder_node, RECORDED)
        fk = FkNode(parameter_overrides=_parameters(geometry), **common)
        nodes.append(fk)
        solves = _Solves(fk.estimator)
        nodes.append(SimNode(parameter_overrides=_parameters(
            {**geometry, 'rate': rate, 'length_noise': noise, 'velocity_noise': 0.001,
             'seed': seed}), **common))
        nodes.append(TrajectoryNode(parameter_overrides=_parameters(
            {'waypoints_file': str(waypoints_file), 'rate': rate}), **common))
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            raise_if_terminated()
        recorder.record_offers()
        # Stop the simulated robot, then let the last cable states reach the fk node.
        for timer in list(nodes[2].timers):
            nodes[2].destroy_timer(timer)
        drain = time.monotonic() + 0.3
        while time.monotonic() < drain:
            executor.spin_once(timeout_sec=0.02)
            raise_if_terminated()
        executor.shutdown()
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return recorder, solves


def write_recording(path: Path, recorder: _Recorder, solves: _Solves, cable_names) -> None:
    """Write the recorded topics (names without the namespace) and /fk_stats to a bag."""
    import numpy as np

    from cdpr_dq.bags import cdr, mcap_writer
    from cdpr_dq.bags.topics import STATS_NAMES, STATS_TOPIC
    with mcap_writer.BagWriter(path) as writer:
        blocks = []
        for topic, msgtype in RECORDED:
            messages = recorder.messages.get(topic, [])
            channel = writer.add_topic(f'/{topic}', msgtype,
                                       offers=recorder.offers.get(topic, []))
            times = np.array([t for t, _ in messages], dtype=np.int64)
            blocks.append(mcap_writer.Block(channel, times, times, [raw for _, raw in messages]))
        if solves.rows:
            rows = np.array(solves.rows, dtype=float)
            stamps = rows[:, 0].astype(np.int64)
            data = cdr.serialize_joint_states(STATS_NAMES, stamps, rows[:, 1:])
            channel = writer.add_topic(STATS_TOPIC, cdr.JOINT_STATE)
            blocks.append(mcap_writer.Block(channel, stamps, stamps, data))
        writer.write_blocks(blocks)


def check(values: dict) -> list:
    """Return the bound violations of the measured ``values`` as lines."""
    problems = [f'{name} {values[name]:.4g} exceeds the bound {bound:g}'
                for name, bound in BOUNDS.items()
                if not values[name] <= bound]
    if not values['coverage'] >= MIN_COVERAGE:
        problems.append(f'only {values["coverage"]:.0%} of the cable states gave poses matched '
                        f'to the truth (bound {MIN_COVERAGE:.0%})')
    return problems


def default_output_dir() -> Path:
    """Return ./cdpr_dq_demo_<date>_<time>."""
    return Path(f'cdpr_dq_demo_{datetime.now().strftime("%Y%m%d_%H%M%S")}')


def run(args: argparse.Namespace) -> int:
    """Run the demo, print the table, write the outputs, check the bounds."""
    from cdpr_dq import staging
    from cdpr_dq.cli import report
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.cli.simulate import load_inputs
    from cdpr_dq.resources import config_path
    params = Path(args.params) if args.params else config_path('lab_frame.yaml')
    waypoints = Path(args.waypoints) if args.waypoints else config_path('waypoints/demo.yaml')
    robot, trajectory = load_inputs(str(params), str(waypoints))
    duration = trajectory.duration + 0.5 if args.duration is None else args.duration
    output = Path(args.output_dir) if args.output_dir else default_output_dir()
    if os.path.lexists(output):
        raise CliError(f'{output}: output directory exists; name a new one with --output-dir')
    if not output.absolute().parent.is_dir():
        raise CliError(f'{output}: parent directory does not exist')
    print(f'demo: {params.name} + {waypoints.name}: trajectory_node -> sim_node -> fk_node '
          f'for {duration:g} s at {args.rate:g} Hz, length noise {args.noise:g} m', flush=True)
    directory = staging.create(output.absolute())
    try:
        recorder, solves = run_nodes(robot, waypoints, duration, args.rate, args.noise,
                                     args.seed)
        bag_path = directory / 'bag'
        write_recording(bag_path, recorder, solves, robot.cable_names)
        values, rows = _evaluate(report, bag_path, recorder, solves)
        report.plot(directory / 'demo.png', values.pop('estimated'), values.pop('truth'),
                    values.pop('errors'), values.pop('stats'),
                    f'cdpr-dq demo: {params.name}, {waypoints.name}')
        table = report.format_table(rows)
        bounds = '\n'.join(f'  {name} <= {bound:g}' for name, bound in BOUNDS.items())
        text = (f'{table}\nbounds:\n{bounds}\n  coverage >= {MIN_COVERAGE:.0%}\n')
        (directory / 'summary.txt').write_text(text, encoding='utf-8')
        staging.place(directory, output.absolute(), overwrite=False)
    except staging.OutputExistsError as error:
        raise CliError(f'{error}; name a new one with --output-dir') from None
    finally:
        staging.discard(directory)
    print(text, end='')
    print(f'demo: wrote {output}/bag, {output}/demo.png, {output}/summary.txt')
    problems = check(values)
    if problems:
        for problem in problems:
            print(f'demo: FAILED: {problem}')
        return 1
    print('demo: all bounds hold')
    return 0


def _evaluate(report, bag_path, recorder, solves):
    """Return the measured values (and the arrays to plot) and the table rows."""
    import numpy as np

    from cdpr_dq.bags.reader import BagError
    from cdpr_dq.cli.errors import CliError
    try:
        estimated = report.read_poses(bag_path, report.POSE)
        truth = report.read_poses(bag_path, report.TRUE_POSE)
    except BagError as error:
        raise CliError(f'the demo recorded no usable poses ({error})') from None
    stats = report.read_stats(bag_path)
    errors = report.errors_against(estimated, truth)
    cable_states = len(recorder.messages.get('cable_states', []))
    rows = report.summary_rows(estimated, errors, stats)
    rows.insert(0, ('cable states published', f'{cable_states}'))
    if solves.drops:
        rows.append(('dropped', ', '.join(f'{k} {v}' for k, v in sorted(solves.drops.items()))))
    values = {
        'position error RMS (mm)': report.rms(errors.position) * 1e3,
        'position error max (mm)': float(np.max(errors.position, initial=0)) * 1e3,
        'orientation error RMS (deg)': math.degrees(report.rms(errors.orientation)),
        'orientation error max (deg)': math.degrees(float(np.max(errors.orientation,
                                                                 initial=0))),
        'coverage': errors.matched / max(cable_states, 1),
        'estimated': estimated, 'truth': truth, 'errors': errors, 'stats': stats,
    }
    return values, rows
