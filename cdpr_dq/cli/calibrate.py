"""
``cdpr-dq calibrate``: identify a robot's geometry from a recording of its cable lengths.

Reads the JointState messages of ``--input-topic`` from BAG (positions, and for a robot with
elastic cables the tensions in ``effort``, which stretch them as the estimator stretches them)
and, with ``--truth-topic``, the platform poses (geometry_msgs/PoseStamped or
nav_msgs/Odometry, world frame, matched to the cable states by header stamp), picks
``--poses`` well-spread poses, fits the ``--free`` parameters of ROBOT.yaml to them
(:func:`cdpr_dq.estimation.calibration.calibrate`), prints the report and writes CALIBRATED.yaml
(ROBOT.yaml with the calibrated values and a comment header) and a plot of the report, both
atomically and only when everything succeeded.
"""

from __future__ import annotations

import argparse
import datetime
import os
from pathlib import Path
import numpy as np

from cdpr_dq.cli.arguments import integer

DEFAULT_POSES = 500
MAX_POSES = 100_000
MAX_TRUTH_GAP_S = 0.05
"""A cable state is matched to the truth when truth poses lie within this on both sides, s."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` subcommand."""
    parser = subparsers.add_parser(
        'calibrate', help='identify length offsets and anchors from a recording',
        description=__doc__.split('\n\n')[0].split(': ', 1)[1])
    parser.add_argument('bag', metavar='BAG', help='rosbag2 bag directory or .mcap file')
    parser.add_argument('--params', required=True, metavar='ROBOT.yaml',
                        help='robot parameter file to start from')
    parser.add_argument('--output', required=True, metavar='CALIBRATED.yaml',
                        help='calibrated robot parameter file to write')
    parser.add_argument('--truth-topic', metavar='TOPIC',
                        help='platform poses from motion capture (PoseStamped or Odometry, '
                             'world frame); without it the poses are fitted too')
    parser.add_argument('--free', metavar='LIST',
                        help='comma-separated parameters to identify: length_offsets, '
                             'frame_anchors, platform_anchors, pulley_radii, position_scales '
                             '(default: length_offsets, plus frame_anchors with a truth topic)')
    parser.add_argument('--poses', type=integer(1, MAX_POSES), default=DEFAULT_POSES,
                        metavar='N', help='use N well-spread poses of the bag (default: '
                                          '%(default)s; all of them when it has fewer)')
    parser.add_argument('--input-topic', default='/cable_states',
                        help='JointState topic of the cable lengths (and, for elastic '
                             'cables, their tensions in effort; default: %(default)s)')
    parser.add_argument('--plot', metavar='FILE.png',
                        help='report plot to write (default: CALIBRATED.png beside the output)')
    parser.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    parser.set_defaults(func=run)


# ----------------------------------------------------------------------------------------------
# Reading the recording


def cable_readings(states, cable_names, with_tensions: bool = False) -> tuple:
    """
    Return (stamps (M,), positions (M, n), tensions (M, n) or None) of the usable messages.

    Usable: every cable's position finite and, ``with_tensions``, one finite non-negative
    effort (tension, N) per name as well, as the estimator needs them to stretch elastic
    cables (without: the tensions are None). Columns in the robot's cable order, whatever
    each message's name order.
    """
    rows, blocks, forces = [], [], []
    for index, names in enumerate(states.names):
        where = {name: k for k, name in enumerate(names)}
        if not all(name in where for name in cable_names):
            continue
        columns = np.array([where[name] for name in cable_names])
        usable = (states.name_index == index) & (states.position_counts == len(names))
        if with_tensions:
            usable &= states.effort_counts == len(names)
        chosen = np.flatnonzero(usable)
        values = states.positions[chosen][:, columns]
        efforts = states.efforts[chosen][:, columns]
        keep = np.all(np.isfinite(values), axis=1)
        if with_tensions:
            keep &= np.all(efforts >= 0.0, axis=1)  # NaN compares false
        rows.append(chosen[keep])
        blocks.append(values[keep])
        forces.append(efforts[keep])
    n = len(cable_names)
    if not rows:
        return (np.zeros(0, dtype=np.int64), np.zeros((0, n)),
                np.zeros((0, n)) if with_tensions else None)
    order = np.argsort(np.concatenate(rows), kind='stable')
    rows = np.concatenate(rows)[order]
    tensions = np.concatenate(forces)[order] if with_tensions else None
    return states.stamps[rows], np.concatenate(blocks)[order], tensions


def read_truth(path: str, topic: str) -> tuple:
    """
    Return (stamps (T,) ns, poses (T, 8)) of a PoseStamped or Odometry topic, by stamp.

    Raises
    ------
    BagError
        The topic is missing, of another type, empty or corrupt.

    """
    from cdpr_dq.algebra import dualquat as dq
    from cdpr_dq.bags import cdr, reader as bag
    with bag.open_reader(path) as reader:
        types = {c.msgtype for c in reader.connections if c.topic == topic}
    msgtype = cdr.ODOMETRY if types == {cdr.ODOMETRY} else cdr.POSE_STAMPED
    if types and types not in ({cdr.ODOMETRY}, {cdr.POSE_STAMPED}):
        raise bag.BagError(f'{path}: topic {topic} has type {", ".join(sorted(types))}, '
                           f'expected {cdr.POSE_STAMPED} or {cdr.ODOMETRY}')
    raws, _, _ = bag.read_raw(path, topic, msgtype)
    store = cdr.typestore()
    stamps = np.empty(len(raws), dtype=np.int64)
    values = np.empty((len(raws), 7))
    for k, raw in enumerate(raws):
        try:
            message = store.deserialize_cdr(raw, msgtype)
        except Exception as error:  # rosbags raises several types for bad CDR
            raise bag.BagError(f'{path}: corrupt message {k} on {topic} ({error})') from None
        pose = message.pose.pose if msgtype == cdr.ODOMETRY else message.pose
        stamps[k] = message.header.stamp.sec * cdr.NS + message.header.stamp.nanosec
        values[k] = (pose.position.x, pose.position.y, pose.position.z, pose.orientation.w,
                     pose.orientation.x, pose.orientation.y, pose.orientation.z)
    good = np.all(np.isfinite(values), axis=1) & (np.linalg.norm(values[:, 3:], axis=1) > 0.5)
    stamps, values = stamps[good], values[good]
    stamps, first = np.unique(stamps, return_index=True)
    values = values[first]
    poses = dq.from_quaternion_translation(dq.quaternion_normalize(values[:, 3:]), values[:, :3])
    return stamps, poses


def truth_at(stamps: np.ndarray, truth_stamps: np.ndarray, truth_poses: np.ndarray) -> tuple:
    """
    Return (matched (M,) bool, poses (M, 8)): the truth at each cable-state stamp.

    Equal stamps match exactly; otherwise the truth is interpolated along the screw motion
    (eq. 93) between the truth poses on either side when both are within MAX_TRUTH_GAP_S.
    """
    from cdpr_dq.algebra import dualquat as dq
    poses = np.zeros((len(stamps), 8))
    matched = np.zeros(len(stamps), dtype=bool)
    if len(truth_stamps) == 0:
        return matched, poses
    after = np.clip(np.searchsorted(truth_stamps, stamps), 0, len(truth_stamps) - 1)
    exact = truth_stamps[after] == stamps
    poses[exact] = truth_poses[after[exact]]
    matched |= exact
    before = after - 1
    gap = MAX_TRUTH_GAP_S * 1e9
    inner = (~exact & (before >= 0) & (truth_stamps[after] > stamps)
             & (stamps - truth_stamps[np.maximum(before, 0)] <= gap)
             & (truth_stamps[after] - stamps <= gap))
    if np.any(inner):
        low, high = before[inner], after[inner]
        fraction = ((stamps[inner] - truth_stamps[low])
                    / (truth_stamps[high] - truth_stamps[low]).astype(float))
        poses[inner] = dq.slerp(truth_poses[low], truth_poses[high], fraction)
        matched |= inner
    return matched, poses


# ----------------------------------------------------------------------------------------------
# The report


def _unit_scale(kind) -> tuple:
    return (1e3, 'mm') if kind.unit == 'm' else (1e6, 'ppm')


def parameter_rows(result) -> list:
    """Return one dict per parameter: label, nominal, calibrated, change and std (shown units)."""
    rows = []
    kinds = result.layout.kinds
    for label, k, before, after, std in zip(result.layout.labels(), result.layout.kind_of(),
                                            result.initial, result.values, result.stddev):
        factor, unit = _unit_scale(kinds[k])
        rows.append({'parameter': label, 'nominal': before, 'calibrated': after,
                     'change': (after - before) * factor, 'std': std * factor, 'unit': unit})
    return rows


def _table(header: list, rows: list) -> list:
    widths = [max(len(str(text)) for text in column) for column in zip(header, *rows)]
    lines = ['  '.join(str(text).rjust(w) if k else str(text).ljust(w)
                       for k, (text, w) in enumerate(zip(items, widths))).rstrip()
             for items in [header] + rows]
    return ['  ' + line for line in lines]


def format_report(result, source: str) -> str:
    """Return the printed report: fit, residuals per cable, parameters, identifiability."""
    from cdpr_dq.estimation.calibration import OUTLIER_FACTOR, number_text
    ident = result.identifiability
    lines = [source]
    left_out = result.count - len(result.kept)
    if left_out:
        lines.append(f'left out {left_out} of {result.count} poses as outliers (RMS residual '
                     f'above {OUTLIER_FACTOR:g} times the median after the fit)')
    lines += [f'fit: converged in {result.iterations} iterations, {result.seconds:.2f} s; '
              f'residual RMS {_rms(result.rms_before) * 1e3:.4g} mm before, '
              f'{_rms(result.rms_after) * 1e3:.4g} mm after; length noise estimate '
              f'{result.noise * 1e3:.3g} mm',
              'residual RMS per cable (mm):']
    lines += _table(['cable', 'before', 'after'],
                    [[name, f'{b * 1e3:.4g}', f'{a * 1e3:.4g}'] for name, b, a in zip(
                        result.robot.cable_names, result.rms_before, result.rms_after)])
    lines.append('parameters (nominal and calibrated values in the file\'s units; change and '
                 'standard deviation in mm or ppm):')
    lines += _table(['parameter', 'nominal', 'calibrated', 'change', 'std', ''],
                    [[row['parameter'], number_text(row['nominal']),
                      number_text(row['calibrated']), f'{row["change"]:+.4g}',
                      f'{row["std"]:.2g}', row['unit']] for row in parameter_rows(result)])
    lines.append(f'identifiability: rank {ident.rank} of {ident.size}, condition number '
                 f'{ident.condition:.4g} (columns scaled to unit norm)')
    for text in ident.unobservable:
        lines.append(f'  unobservable, held at the nominal values: {text}')
    if ident.weakest:
        lines.append(f'  least determined combination: {ident.weakest} (standard deviation '
                     f'{result.stddev_of(ident.weakest_vector) * 1e3:.2g} mm)')
    return '\n'.join(lines)


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def draw(result, title: str):
    """Return the report figure: residuals per cable, parameter changes, singular values."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    from cdpr_dq.estimation.calibration import RANK_TOLERANCE
    figure, (residual_axes, change_axes, value_axes) = pyplot.subplots(
        3, 1, figsize=(10, 11), gridspec_kw={'height_ratios': [1, 1.3, 1]})
    names = result.robot.cable_names
    places = np.arange(len(names))
    residual_axes.bar(places - 0.2, result.rms_before * 1e3, 0.4, label='before',
                      color='tab:red')
    residual_axes.bar(places + 0.2, result.rms_after * 1e3, 0.4, label='after',
                      color='tab:green')
    residual_axes.set_yscale('log')
    residual_axes.set_xticks(places, names)
    residual_axes.set_ylabel('residual RMS (mm)')
    residual_axes.legend(loc='best')
    residual_axes.set_title(title)
    rows = parameter_rows(result)
    index = np.arange(len(rows))
    kinds = result.layout.kind_of()
    for k, kind in enumerate(result.layout.kinds):
        mine = kinds == k
        change_axes.errorbar(index[mine], [rows[j]['change'] for j in index[mine]],
                             yerr=[2.0 * rows[j]['std'] for j in index[mine]], fmt='o', ms=3,
                             capsize=2, label=f'{kind.name} ({_unit_scale(kind)[1]}, ±2σ)')
    change_axes.axhline(0.0, color='0.5', lw=0.8)
    change_axes.set_ylabel('change')
    change_axes.set_xlabel('parameter (cables in order, x y z for points)')
    change_axes.legend(loc='best')
    values = result.identifiability.singular_values
    value_axes.semilogy(np.arange(1, values.size + 1), np.maximum(values, 1e-18), 'o-', ms=3)
    value_axes.axhline(RANK_TOLERANCE * values[0], color='tab:red', lw=0.8, ls='--',
                       label='rank threshold')
    value_axes.set_xlabel('singular value index')
    value_axes.set_ylabel('singular value (scaled)')
    value_axes.set_title(f'identifiability: rank {result.identifiability.rank} of '
                         f'{result.identifiability.size}, condition number '
                         f'{result.identifiability.condition:.3g}')
    value_axes.legend(loc='best')
    figure.tight_layout()
    return figure


# ----------------------------------------------------------------------------------------------
# The command


def _check_output(path: Path, overwrite: bool, what: str) -> None:
    from cdpr_dq.cli.errors import CliError
    if path.is_dir():
        raise CliError(f'{path}: is a directory, not a {what}')
    if not path.parent.is_dir():
        raise CliError(f'{path}: no such directory {path.parent}')
    if os.path.lexists(path) and not overwrite:
        raise CliError(f'{path}: output exists (use --overwrite to replace it)')


def _free(args: argparse.Namespace):
    from cdpr_dq.estimation import calibration
    if args.free is None:
        return calibration.default_free(args.truth_topic is not None)
    names = [name.strip() for name in args.free.split(',') if name.strip()]
    return calibration.free_kinds(names)


def run(args: argparse.Namespace) -> int:
    """Calibrate, print the report, write the robot file and its plot."""
    from cdpr_dq.bags import reader as bag
    from cdpr_dq.estimation import calibration
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.cli.progress import Progress
    from cdpr_dq.cli.replay import load_robot
    from cdpr_dq.motion.simulation import elastic

    output = Path(args.output)
    plot = Path(args.plot) if args.plot else output.with_suffix('.png')
    if plot == output:
        raise CliError(f'--plot {plot}: is the --output file')
    _check_output(output, args.overwrite, 'robot file')
    _check_output(plot, args.overwrite, 'plot')
    robot = load_robot(args.params)
    try:
        kinds = _free(args)
        calibration.check_free(robot, kinds, args.params)
        original = calibration.read_text(args.params)
    except (OSError, ValueError) as error:
        raise CliError(str(error)) from None
    try:
        states = bag.read_joint_states(args.bag, args.input_topic)
        bag.check_cable_names(states.names, robot.cable_names, args.bag)
        stretch = elastic(robot)
        stamps, positions, tensions = cable_readings(states, robot.cable_names, stretch)
        if stretch and not np.any(states.effort_counts):
            tensions = None
        calibration.check_stretch(robot, tensions, f'{args.bag}: {args.input_topic}')
        truth = None
        if args.truth_topic is not None:
            matched, truth = truth_at(stamps, *read_truth(args.bag, args.truth_topic))
            stamps, positions, truth = stamps[matched], positions[matched], truth[matched]
            tensions = None if tensions is None else tensions[matched]
    except bag.BagError as error:
        raise CliError(str(error)) from None
    except calibration.CalibrationError as error:
        raise CliError(str(error)) from None
    if len(positions) == 0:
        raise CliError(f'{args.bag}: too few poses: no message on {args.input_topic} holds '
                       'every cable' + (' with its tension' if stretch else '')
                       + ('' if truth is None else
                          f' and has a pose on {args.truth_topic} at its stamp '
                          f'(within {MAX_TRUTH_GAP_S * 1e3:g} ms)'))
    try:
        with Progress(1, 'calibrate: initial poses') as bar:
            chosen, initial = calibration.select_poses(robot, positions, truth, args.poses,
                                                       bar.set, tensions)
        with Progress(calibration.MAX_ITERATIONS, 'calibrate: fit') as bar:
            result = calibration.calibrate(
                robot, positions[chosen], kinds, None if truth is None else truth[chosen],
                initial, bar.set, tensions=None if tensions is None else tensions[chosen])
    except calibration.CalibrationError as error:
        raise CliError(f'{args.bag}: {error}') from None
    source = (f'calibrate: {args.bag}: {len(chosen)} well-spread poses of {len(states)} '
              f'messages on {args.input_topic}'
              + (f', truth {args.truth_topic}' if truth is not None else ', no truth topic')
              + ('; elastic cables stretched by the recorded tensions' if stretch else '')
              + f'; free {", ".join(kind.name for kind in kinds)} ({result.layout.size} '
              'parameters)')
    print(format_report(result, source))
    updates = {kind.name: result.values[part].reshape(robot.n, kind.per_cable).squeeze()
               for kind, part in zip(result.layout.kinds, result.layout.slices().values())}
    header = _header(args, result, len(chosen), len(states), truth is not None)
    try:
        text = calibration.calibrated_file_text(original, args.params, updates, header)
        calibration.check_calibrated_text(original, text, str(output), updates)
    except (calibration.CalibrationError, ValueError) as error:
        raise CliError(f'{output}: {error}') from None
    _write(output, text.encode('utf-8'), plot, result, args.overwrite)
    print(f'wrote {output} and {plot}')
    return 0


def _header(args: argparse.Namespace, result, used: int, total: int, with_truth: bool) -> list:
    when = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')
    truth = f', truth {args.truth_topic}' if with_truth else ', no truth topic'
    free = ', '.join(kind.name for kind in result.layout.kinds)
    return [f'Calibrated by cdpr-dq calibrate on {when}',
            f'from the bag {_one_line(args.bag)} ({used} well-spread poses of {total} '
            f'messages on {args.input_topic}{truth})',
            f'and the robot file {_one_line(args.params)}; free: {free}.',
            f'Residual RMS {_rms(result.rms_before) * 1e3:.4g} mm before, '
            f'{_rms(result.rms_after) * 1e3:.4g} mm after; identifiability rank '
            f'{result.identifiability.rank} of {result.identifiability.size}.',
            'Every other key is as in that file.', '']


def _one_line(text: str) -> str:
    return ' '.join(str(text).split())


def _write(output: Path, data: bytes, plot: Path, result, overwrite: bool) -> None:
    """Write the plot and the robot file to staging files, then place both, or neither."""
    from matplotlib import pyplot

    from cdpr_dq import staging
    from cdpr_dq.cli.errors import CliError
    staged = []
    placed = []
    try:
        figure = draw(result, f'cdpr-dq calibrate: {output.name}')
        try:
            staged.append(staging.create_file(plot))
            figure.savefig(staged[-1], dpi=100, format='png')
        finally:
            pyplot.close(figure)
        staged.append(staging.create_file(output))
        staging.write_file(staged[-1], data)
        for source, target in zip(staged, (plot, output)):
            staging.place_file(source, target, overwrite)
            placed.append(target)
    except staging.OutputExistsError as error:
        for target in placed:
            staging.discard_file(target)
        raise CliError(str(error)) from None
    except BaseException:
        for target in placed:
            staging.discard_file(target)
        raise
    finally:
        for source in staged:
            staging.discard_file(source)
