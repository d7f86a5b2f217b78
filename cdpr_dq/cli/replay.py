"""
``cdpr-dq replay``: estimate every cable state of a bag offline, as fk_node would live.

Reads the JointState messages of ``--input-topic`` from INPUT (a rosbag2 directory with MCAP
or SQLite3 storage, or a bare .mcap), runs them through fk_node's own estimator
(:func:`cdpr_dq.bags.replay.replay`) and writes OUTPUT, a rosbag2 MCAP bag with /pose,
/twist, /odom, /wrench (when efforts exist), /fk_stats and a copy of the input topic
(:mod:`cdpr_dq.bags.topics`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cdpr_dq.cli.arguments import number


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
    parser.add_argument('--no-fault-isolation', dest='fault_isolation', action='store_false',
                        help='do not exclude a cable whose length disagrees with the others '
                             '(fk_node parameter fault_isolation)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.set_defaults(func=run)


def load_robot(params: str):
    """Return the CableRobot of a parameter file, or raise CliError naming the problem."""
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.model.robot import CableRobot
    if not Path(params).is_file():
        raise CliError(f'{params}: no such robot parameter file')
    try:
        return CableRobot.from_yaml(params, strict=True)
    except (ValueError, OSError) as error:
        raise CliError(f'{params}: {error}') from None


def run(args: argparse.Namespace) -> int:
    """Replay and print the summary."""
    from cdpr_dq.bags.reader import BagError
    from cdpr_dq.bags.replay import replay
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.cli.progress import Progress
    from cdpr_dq.estimation.estimator import EstimatorSettings
    robot = load_robot(args.params)
    options = {'twist_source': args.twist_source, 'fault_isolation': args.fault_isolation}
    if args.cable_length_stddev is not None:
        options['cable_length_stddev'] = args.cable_length_stddev
    try:
        settings = EstimatorSettings(**options)
    except ValueError as error:
        raise CliError(f'--{str(error).split(":")[0].replace("_", "-")}: '
                       f'{str(error).split(": ", 1)[-1]}') from None
    bar = Progress(0, 'replay')
    try:
        with bar:
            summary = replay(args.input, args.output, robot, settings, args.input_topic,
                             args.overwrite, bar.set)
    except BagError as error:
        raise CliError(str(error)) from None
    print(format_summary(summary, args.output))
    return 0


def format_summary(summary, output) -> str:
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
