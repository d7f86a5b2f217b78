"""
``cdpr-dq report``: plot an estimated bag (path, residuals, iterations, errors vs a truth).

BAG holds estimated poses on /pose (a ``cdpr-dq replay`` output or a ``cdpr-dq demo``
recording) and, optionally, the solver statistics on /fk_stats.  The truth is /true_pose of
``--truth BAG`` (e.g. the ``cdpr-dq simulate`` input), or of BAG itself when it has one; poses
are matched to it by header stamp.  The PNG is written under a temporary name and renamed.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional

import numpy as np

POSE = '/pose'
TRUE_POSE = '/true_pose'
STATS = '/fk_stats'
STATS_FIELDS = ('residual_rms', 'iterations')
"""Names every /fk_stats message must have (as JointState.name) for the report."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``report`` subcommand."""
    parser = subparsers.add_parser(
        'report', help='plot an estimated bag: path, residuals, iterations, errors vs truth',
        description=__doc__.split('\n\n')[0].split(': ', 1)[1])
    parser.add_argument('bag', metavar='BAG', help='bag with /pose (a replay or demo output)')
    parser.add_argument('--truth', metavar='BAG', help='bag with the true poses on /true_pose')
    parser.add_argument('--plot', required=True, metavar='FILE.png', help='PNG to write')
    parser.set_defaults(func=run)


@dataclass
class Poses:
    """Stamped poses of one topic: stamps (N,) ns, positions (N, 3) m, quaternions (N, 4) wxyz."""

    stamps: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray


def read_poses(path, topic: str) -> Poses:
    """Read the geometry_msgs/PoseStamped messages of ``topic``; raise BagError if unusable."""
    from cdpr_dq.bags import cdr, reader as bag
    raws, _, _ = bag.read_raw(path, topic, cdr.POSE_STAMPED)
    sizes = {len(r) for r in raws}
    if len(sizes) == 1:
        size = sizes.pop()
        matrix = np.frombuffer(b''.join(raws), dtype=np.uint8).reshape(len(raws), size)
        stamps = cdr.stamps_ns(matrix)
        values = matrix[:, size - 56:].copy().view('<f8')
    else:
        store = cdr.typestore()
        messages = [store.deserialize_cdr(r, cdr.POSE_STAMPED) for r in raws]
        stamps = np.array([m.header.stamp.sec * cdr.NS + m.header.stamp.nanosec
                           for m in messages], dtype=np.int64)
        values = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z,
                            m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                            m.pose.orientation.w] for m in messages])
    return Poses(stamps, values[:, :3], np.hstack([values[:, 6:7], values[:, 3:6]]))


def read_stats(path) -> Optional[Dict[str, np.ndarray]]:
    """
    Return the /fk_stats values by name (and ``stamps``), or None without that topic.

    Raises
    ------
    BagError
        /fk_stats lacks the fields a report plots (STATS_FIELDS), or they change along it.

    """
    from cdpr_dq.bags import reader as bag
    from cdpr_dq.model.inputs import quoted
    try:
        states = bag.read_joint_states(path, STATS)
    except bag.BagError:
        return None
    names = states.names[0]
    if len(states.names) > 1 or not set(STATS_FIELDS) <= set(names):
        raise bag.BagError(f'{path}: {STATS} has the fields {quoted(states.names)}, not '
                           f'{", ".join(STATS_FIELDS)} in every message (as cdpr-dq replay '
                           'and demo write them)')
    out = {'stamps': states.stamps}
    for i, name in enumerate(names):
        out[name] = states.positions[:, i]
    return out


@dataclass
class Errors:
    """Estimate-minus-truth errors at the stamps both have."""

    stamps: np.ndarray
    position: np.ndarray      # (M,) m, Euclidean
    orientation: np.ndarray   # (M,) rad, angle of the relative rotation
    matched: int


def errors_against(estimated: Poses, truth: Poses) -> Errors:
    """Return position and orientation errors of the estimated poses matched by stamp."""
    common, here, there = np.intersect1d(estimated.stamps, truth.stamps, return_indices=True)
    position = np.linalg.norm(estimated.positions[here] - truth.positions[there], axis=1)
    dot = np.abs(np.sum(estimated.quaternions[here] * truth.quaternions[there], axis=1))
    orientation = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
    return Errors(common, position, orientation, len(common))


def rms(values: np.ndarray) -> float:
    """Return the root mean square (NaN for no values)."""
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else float('nan')


def plot(path: Path, estimated: Poses, truth: Optional[Poses], errors: Optional[Errors],
         stats: Optional[Dict[str, np.ndarray]], title: str) -> None:
    """Draw the report figure and write it to ``path`` atomically (PNG)."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    t0 = int(estimated.stamps[0]) if len(estimated.stamps) else 0
    seconds = (estimated.stamps - t0) * 1e-9
    panels = 2 + (errors is not None)
    figure, axes = pyplot.subplots(panels, 1, figsize=(9, 3.2 * panels + 1.5))
    path_axes = axes[0]
    if truth is not None:
        path_axes.plot(truth.positions[:, 0], truth.positions[:, 1], color='0.6', lw=3,
                       label='true path')
    path_axes.plot(estimated.positions[:, 0], estimated.positions[:, 1], color='tab:blue',
                   lw=1, label='estimated path')
    path_axes.set_xlabel('x (m)')
    path_axes.set_ylabel('y (m)')
    path_axes.set_aspect('equal', adjustable='datalim')
    path_axes.legend(loc='best')
    path_axes.set_title(title)
    stat_axes = axes[1]
    if stats is not None:
        stat_seconds = (stats['stamps'] - t0) * 1e-9
        stat_axes.semilogy(stat_seconds, np.maximum(stats['residual_rms'], 1e-12),
                           color='tab:purple', lw=0.8, label='residual RMS (m)')
        stat_axes.set_ylabel('residual RMS (m)')
        twin = stat_axes.twinx()
        twin.step(stat_seconds, stats['iterations'], color='tab:orange', lw=0.8,
                  where='post', label='iterations')
        twin.set_ylabel('iterations')
    else:
        stat_axes.plot(seconds, estimated.positions, lw=0.8)
        stat_axes.set_ylabel('position (m)')
        stat_axes.legend(['x', 'y', 'z'], loc='best')
    stat_axes.set_xlabel('time (s)')
    if errors is not None:
        error_axes = axes[2]
        error_seconds = (errors.stamps - t0) * 1e-9
        error_axes.plot(error_seconds, errors.position * 1e3, color='tab:red', lw=0.8,
                        label='position error (mm)')
        error_axes.set_ylabel('position error (mm)')
        error_axes.set_xlabel('time (s)')
        twin = error_axes.twinx()
        twin.plot(error_seconds, np.degrees(errors.orientation), color='tab:green', lw=0.8,
                  label='orientation error (deg)')
        twin.set_ylabel('orientation error (deg)')
        lines = error_axes.get_lines() + twin.get_lines()
        error_axes.legend(lines, [line.get_label() for line in lines], loc='upper right')
    figure.tight_layout()
    path = Path(path)
    temporary = path.parent / f'.{path.name}.partial-{os.getpid()}.png'
    try:
        figure.savefig(temporary, dpi=100)
        os.replace(temporary, path)
    finally:
        pyplot.close(figure)
        if temporary.exists():
            temporary.unlink()


def summary_rows(estimated: Poses, errors: Optional[Errors],
                 stats: Optional[Dict[str, np.ndarray]]) -> list:
    """Return (label, value) rows summarizing a run."""
    rows = [('poses estimated', f'{len(estimated.stamps)}')]
    if errors is not None:
        rows += [
            ('poses matched to truth', f'{errors.matched}'),
            ('position error RMS / max', f'{rms(errors.position) * 1e3:.3f} / '
                                         f'{np.max(errors.position, initial=0) * 1e3:.3f} mm'),
            ('orientation error RMS / max',
             f'{np.degrees(rms(errors.orientation)):.4f} / '
             f'{np.degrees(np.max(errors.orientation, initial=0)):.4f} deg')]
    if stats is not None and len(stats['stamps']):
        rows += [('residual RMS median / max', f'{np.median(stats["residual_rms"]):.3g} / '
                                               f'{np.max(stats["residual_rms"]):.3g} m'),
                 ('iterations mean / max', f'{np.mean(stats["iterations"]):.2f} / '
                                           f'{int(np.max(stats["iterations"]))}')]
        if 'solve_time' in stats:
            times = stats['solve_time'] * 1e6
            rows.append(('solve time median / p99', f'{np.median(times):.0f} / '
                                                    f'{np.percentile(times, 99):.0f} us'))
    return rows


def format_table(rows: list) -> str:
    """Return rows as an aligned two-column table."""
    width = max(len(label) for label, _ in rows)
    return '\n'.join(f'  {label:<{width}}  {value}' for label, value in rows)


def run(args: argparse.Namespace) -> int:
    """Read the bags, print the summary table and write the plot."""
    from cdpr_dq.bags.reader import BagError
    from cdpr_dq.cli.errors import CliError
    target = Path(args.plot)
    if target.suffix.lower() != '.png':
        raise CliError(f'--plot {target}: must be a .png file')
    if not target.parent.is_dir():
        raise CliError(f'--plot {target}: directory {target.parent} does not exist')
    try:
        estimated = read_poses(args.bag, POSE)
        truth = None
        if args.truth:
            truth = read_poses(args.truth, TRUE_POSE)
        else:
            try:
                truth = read_poses(args.bag, TRUE_POSE)
            except BagError:
                truth = None
        stats = read_stats(args.bag)
    except BagError as error:
        raise CliError(str(error)) from None
    errors = errors_against(estimated, truth) if truth is not None else None
    if errors is not None and errors.matched == 0:
        raise CliError(f'no pose of {args.bag} has the stamp of a true pose of '
                       f'{args.truth or args.bag}')
    plot(target, estimated, truth, errors, stats, f'cdpr_dq report: {Path(args.bag).name}')
    print(f'report: wrote {target}')
    print(format_table(summary_rows(estimated, errors, stats)))
    return 0
