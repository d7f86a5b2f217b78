"""
``cdpr-dq simulate``: a synthetic bag of cable states along a trajectory, with the truth.

Writes a rosbag2 bag (MCAP) with ``/cable_states`` (sensor_msgs/JointState: the robot's cable
names, lengths with ``--noise`` m of Gaussian noise, length rates with ``--velocity-noise``
m/s) and the ground truth ``/true_pose`` (geometry_msgs/PoseStamped, world frame) and
``/true_twist`` (geometry_msgs/TwistStamped, platform frame), all stamped alike.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from cdpr_dq.cli.arguments import integer, number
from cdpr_dq.model.inputs import MAX_RATE

CABLE_STATES = '/cable_states'
TRUE_POSE = '/true_pose'
TRUE_TWIST = '/true_twist'
PLATFORM_FRAME = 'platform'


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    parser = subparsers.add_parser(
        'simulate', help='write a synthetic cable-state bag along a trajectory, with the truth',
        description=__doc__.split('\n\n')[0].split(': ', 1)[1])
    parser.add_argument('--params', required=True, metavar='ROBOT.yaml',
                        help='robot parameter file')
    parser.add_argument('--waypoints', required=True, metavar='FILE',
                        help='waypoint file (YAML)')
    parser.add_argument('--output', required=True, metavar='BAG', help='output bag directory')
    parser.add_argument('--rate', type=number(0.0, MAX_RATE, low_open=True), default=200.0,
                        metavar='HZ', help='sample rate (default: %(default)s Hz)')
    parser.add_argument('--noise', type=number(0.0, 1.0), default=0.0005, metavar='M',
                        help='standard deviation of the length noise (default: %(default)s m)')
    parser.add_argument('--velocity-noise', type=number(0.0, 10.0), default=0.001,
                        metavar='M/S', help='standard deviation of the length-rate noise '
                                            '(default: %(default)s m/s)')
    parser.add_argument('--seed', type=integer(0, 2 ** 63 - 1), default=0,
                        help='noise seed (default: %(default)s)')
    parser.add_argument('--mode', default='separate',
                        choices=('separate', 'dual_quaternion', 'screw'),
                        help='interpolation between waypoints (default: %(default)s)')
    parser.add_argument('--efforts', action='store_true',
                        help='write the true cable tensions (N) into cable_states.effort '
                             '(known for elastic cables)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.set_defaults(func=run)


def load_inputs(params: str, waypoints: str, mode: str = 'separate'):
    """Return (robot, trajectory) from a parameter and a waypoint file, or raise CliError."""
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.model.robot import CableRobot
    from cdpr_dq.motion.trajectory import Trajectory
    from cdpr_dq.motion.waypoints import load
    if not Path(params).is_file():
        raise CliError(f'{params}: no such robot parameter file')
    if not Path(waypoints).is_file():
        raise CliError(f'{waypoints}: no such waypoint file')
    try:
        robot = CableRobot.from_yaml(params, strict=True)
    except (ValueError, OSError) as error:
        raise CliError(f'{params}: {error}') from None
    try:
        trajectory = Trajectory(load(waypoints), mode=mode)
    except (ValueError, OSError) as error:
        raise CliError(str(error)) from None
    return robot, trajectory


def write_bag(path: Path, cable_names: Sequence[str], measurements, frame_id: str = 'world',
              overwrite: bool = False, with_velocities: bool = True,
              with_efforts: bool = False) -> int:
    """Write simulated measurements and their truth to a bag; return the message count."""
    import numpy as np

    from cdpr_dq.algebra import dualquat as dq

    from cdpr_dq.bags import cdr, mcap_writer
    stamps = measurements.stamps_ns
    rows = np.arange(len(stamps))
    quaternion, position = dq.to_quaternion_translation(measurements.poses)
    with mcap_writer.BagWriter(path, overwrite=overwrite) as writer:
        blocks = []
        for topic, msgtype, data in (
                (CABLE_STATES, cdr.JOINT_STATE, cdr.serialize_joint_states(
                    cable_names, stamps, measurements.lengths,
                    measurements.velocities if with_velocities else None,
                    measurements.tensions if with_efforts else None)),
                (TRUE_POSE, cdr.POSE_STAMPED, cdr.serialize_fixed(
                    cdr.fixed_layout([frame_id], 7), stamps,
                    cdr.pose_values(position, quaternion))),
                (TRUE_TWIST, cdr.TWIST_STAMPED, cdr.serialize_fixed(
                    cdr.fixed_layout([PLATFORM_FRAME], 6), stamps,
                    cdr.twist_values(measurements.twists)))):
            blocks.append(mcap_writer.Block(writer.add_topic(topic, msgtype), rows, stamps, data))
        writer.write_blocks(blocks)
    return 3 * len(stamps)


def run(args: argparse.Namespace) -> int:
    """Simulate and write the bag; print one summary line."""
    from cdpr_dq.bags.reader import BagError
    from cdpr_dq.bags.mcap_writer import check_output_path
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.motion.simulation import simulate_trajectory
    output = Path(args.output)
    try:
        check_output_path(output, args.overwrite)
    except BagError as error:
        raise CliError(str(error)) from None
    robot, trajectory = load_inputs(args.params, args.waypoints, args.mode)
    try:
        measurements = simulate_trajectory(robot, trajectory, args.rate, args.noise,
                                           args.velocity_noise, args.seed)
    except ValueError as error:
        raise CliError(f'--{error}') from None
    try:
        if args.efforts and measurements.tensions is None:
            raise CliError("--efforts: the robot's cables are rigid, their tensions unknown "
                           '(give cable_stiffness)')
        count = write_bag(output, robot.cable_names, measurements,
                          trajectory.waypoints.frame_id, args.overwrite,
                          with_efforts=args.efforts)
    except BagError as error:
        raise CliError(str(error)) from None
    print(f'simulate: wrote {output}: {len(measurements.stamps_ns)} samples at {args.rate:g} Hz '
          f'over {trajectory.duration:g} s ({count} messages on {CABLE_STATES}, {TRUE_POSE}, '
          f'{TRUE_TWIST})')
    return 0
