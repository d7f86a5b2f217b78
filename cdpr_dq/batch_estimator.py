"""
Vectorized replay of :class:`cdpr_dq.estimator.CableStateEstimator` on clean message streams.

The live estimator solves one message at a time, warm-started from the previous published
pose.  On a recorded stream that is *clean* (every message names exactly the robot's cables,
all lengths finite and positive, velocities and efforts either always absent or always
complete and finite, stamps non-zero and strictly increasing) its behaviour reduces to
array operations, done here in two batched solves:

1. every message is solved from the solver's cold start;
2. every message is solved again from the pass-1 pose of the previous *published* message
   (the live warm start; the first message starts where the live one does); a row whose
   warm solve fails without the solver falling back to a cold start by itself takes its
   pass-1 cold solve, as the live estimator retries cold.

Both converge to the tolerance from starting points that agree to rounding error, so the poses,
twists (eq. 67 from the length rates, or log(η̄_prev η)/Δt), covariances and wrenches equal
the live ones to ~1e-12.  Any stream that is not clean, or whose published set in pass 2
differs from pass 1's, returns None and the caller runs the per-message estimator instead.
numpy only.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Optional

import numpy as np

from cdpr_dq import dualquat as dq
from cdpr_dq import estimator as est

STRIDE = 16
"""Rows per group of :func:`solve_chain`: the number of batched waves."""


def clean_order(states, robot) -> Optional[np.ndarray]:
    """
    Return the column of each robot cable in a clean stream's arrays, or None if not clean.

    Parameters
    ----------
    states : cdpr_dq.bag.JointStates
        Decoded messages.
    robot : CableRobot
        The robot.

    """
    if len(states.names) != 1 or len(states) == 0:
        return None
    names = states.names[0]
    n = robot.n
    if len(names) != n or sorted(names) != sorted(robot.cable_names) or len(set(names)) != n:
        return None
    order = np.array([names.index(name) for name in robot.cable_names])
    if np.any(states.position_counts != n):
        return None
    lengths = states.positions[:, :n]
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        return None
    for counts, values in ((states.velocity_counts, states.velocities),
                           (states.effort_counts, states.efforts)):
        if np.any(counts != counts[0]) or counts[0] not in (0, n):
            return None
        if counts[0] and not np.all(np.isfinite(values[:, :n])):
            return None
    stamps = states.stamps
    if np.any(stamps <= 0) or np.any(np.diff(stamps) <= 0):
        return None
    return order


def _accepted(result, threshold: float) -> np.ndarray:
    """Return which rows the live estimator would publish (converged, finite, small residual)."""
    finite = np.all(np.isfinite(result.pose), axis=-1)
    converged = np.asarray(result.converged, dtype=bool) & finite
    return converged & (np.asarray(result.residual_rms) <= threshold)


@dataclass
class BatchState:
    """
    What carries over between consecutive blocks: the live estimator's memory.

    ``warm`` is the pose the next solve starts from (None: cold start); ``previous`` is the
    last published (pose, stamp ns, covariance), for the pose-difference twist.
    """

    warm: Optional[np.ndarray] = None
    previous: Optional[tuple] = None


FIELDS = ('pose', 'iterations', 'converged', 'residual_rms', 'cold_start', 'degraded',
          'condition', 'covariance')


def solve_chain(solver, lengths: np.ndarray, settings: est.EstimatorSettings,
                warm: Optional[np.ndarray], stride: int = STRIDE) -> tuple:
    """
    Solve rows as the live estimator does, each from the last published pose before it.

    The rows are cut into groups of ``stride`` consecutive rows, and solved in ``stride``
    waves: wave w solves row w of every group at once, warm-started from the last published
    pose of its group so far.  The first row of a group starts from a cold solve of the row
    before it (the live start up to the solver tolerance); the block's first row starts from
    ``warm`` (None: a cold solve, as live).

    Returns
    -------
    tuple (dict of arrays, ndarray of bool) or (None, None)
        The solver result fields per row and which rows the live estimator publishes.

    """
    count = len(lengths)
    sigma = settings.cable_length_stddev
    threshold = settings.residual_threshold
    groups = -(-count // stride)
    firsts = np.arange(groups) * stride
    starts = np.full((groups, 8), np.nan)
    if warm is not None:
        starts[0] = warm
    if groups > 1:
        before = solver.solve_batch(lengths[firsts[1:] - 1], None, stddev=sigma)
        ok = _accepted(before, threshold)
        starts[1:][ok] = dq.canonical(np.asarray(before.pose)[ok])
    final = {name: None for name in FIELDS}
    published = np.zeros(count, dtype=bool)
    for wave in range(stride):
        rows = firsts + wave
        live = rows < count
        rows, group_starts = rows[live], starts[live]
        if not len(rows):
            break
        has_start = np.all(np.isfinite(group_starts), axis=-1)
        result = {}
        if np.any(has_start):
            warm_result = solver.solve_batch(lengths[rows[has_start]], group_starts[has_start],
                                             stddev=sigma)
            retry = ~(np.asarray(warm_result.converged, dtype=bool)
                      & np.all(np.isfinite(warm_result.pose), axis=-1)) \
                & ~np.asarray(warm_result.cold_start, dtype=bool)
            result = _fields(warm_result, has_start)
            if np.any(retry):
                return None, None
        if not np.all(has_start):
            cold_result = solver.solve_batch(lengths[rows[~has_start]], None, stddev=sigma)
            result = _merge(result, _fields(cold_result, ~has_start), ~has_start)
        for name in FIELDS:
            if final[name] is None:
                final[name] = np.zeros((count,) + result[name].shape[1:],
                                       dtype=result[name].dtype)
            final[name][rows] = result[name]
        accepted = _accepted_fields(result, threshold)
        published[rows] = accepted
        # The live estimator keeps (and starts from) the pose with w >= 0.
        starts[np.flatnonzero(live)[accepted]] = dq.canonical(result['pose'][accepted])
    return final, published


def _fields(result, mask: np.ndarray) -> dict:
    """Return the result's fields laid out over ``len(mask)`` rows, filled where ``mask``."""
    out = {}
    for name in FIELDS:
        value = np.asarray(getattr(result, name))
        full = np.zeros((len(mask),) + value.shape[1:], dtype=value.dtype)
        full[mask] = value
        out[name] = full
    return out


def _merge(into: dict, other: dict, mask: np.ndarray) -> dict:
    if not into:
        return other
    for name in FIELDS:
        into[name][mask] = other[name][mask]
    return into


def _accepted_fields(fields: dict, threshold: float) -> np.ndarray:
    finite = np.all(np.isfinite(fields['pose']), axis=-1)
    return fields['converged'].astype(bool) & finite & (fields['residual_rms'] <= threshold)


def estimate_clean(robot, settings: est.EstimatorSettings, solver, lengths: np.ndarray,
                   rates: Optional[np.ndarray], tensions: Optional[np.ndarray],
                   stamps: np.ndarray, state: BatchState):
    """
    Estimate one block of a clean stream (see :func:`clean_order`) in two batched solves.

    Parameters
    ----------
    robot : CableRobot
        The robot.
    settings : EstimatorSettings
        The live estimator's settings.
    solver : ForwardKinematics
        Built with the settings' tolerance and iteration cap.
    lengths : ndarray (N, n)
        Cable lengths in the robot's cable order, m.
    rates, tensions : ndarray (N, n) or None
        Length rates (m/s) and tensions (N) in the robot's cable order, or None when absent.
    stamps : ndarray (N,) int
        Strictly increasing stamps, ns, later than the state's.
    state : BatchState
        The estimator memory before the block; updated in place.

    Returns
    -------
    tuple (dict of arrays, Counter) or None
        The fields of :class:`cdpr_dq.cli.replay.EstimateArrays` (rows local to the block)
        and the counts by DropReason and Event; None when the batch cannot reproduce the live
        estimator (the published set changed between the passes, or a non-finite output).

    """
    count = len(stamps)
    started = time.perf_counter()
    final, published = solve_chain(solver, lengths, settings, state.warm)
    elapsed = time.perf_counter() - started
    if final is None:
        return None
    converged = np.asarray(final['converged'], dtype=bool) & np.all(
        np.isfinite(final['pose']), axis=-1)
    counts = Counter()
    counts[est.Event.COLD_START] += int(np.count_nonzero(final['cold_start']))
    counts[est.DropReason.SOLVER_FAILED] += int(np.count_nonzero(~converged))
    counts[est.DropReason.RESIDUAL_TOO_HIGH] += int(np.count_nonzero(converged & ~published))
    kept = np.flatnonzero(published)
    pose = dq.canonical(np.asarray(final['pose'])[kept])
    quaternion, position = dq.to_quaternion_translation(pose)
    covariance = np.asarray(final['covariance'])[kept]
    kept_stamps = np.asarray(stamps)[kept]
    rotation = dq.rotation_matrix_from_quaternion(quaternion)
    twist, twist_covariance = _twists(robot, settings, rates, kept, pose, covariance,
                                      kept_stamps, state.previous)
    has_twist = np.all(np.isfinite(twist), axis=-1)
    angular, linear = dq.velocities_from_twist(np.where(has_twist[:, None], twist, 0.0))
    unknown = np.diag(np.full(6, est.UNKNOWN_VARIANCE))
    twist_ros = np.where(has_twist[:, None, None],
                         est.twist_covariance_to_ros(np.nan_to_num(twist_covariance)), unknown)
    pose_ros = est.pose_covariance_to_ros(covariance, rotation)
    if tensions is None:
        has_wrench = np.zeros(len(kept), dtype=bool)
        torque = force = np.zeros((len(kept), 3))
    else:
        has_wrench = np.ones(len(kept), dtype=bool)
        torque, force = dq.torque_force_from_wrench(robot.wrench(pose, tensions[kept]))
    values = [pose, twist[has_twist], pose_ros, twist_ros, torque, force,
              np.asarray(final['condition'])[kept]]
    if not all(np.all(np.isfinite(v)) for v in values):
        return None
    counts[est.Event.DEGRADED] += int(np.count_nonzero(np.asarray(final['degraded'])[kept]))
    if len(kept):
        state.warm = pose[-1]
        state.previous = (pose[-1], int(kept_stamps[-1]), covariance[-1])
    arrays = dict(
        rows=kept, stamps=kept_stamps, position=position, orientation=quaternion,
        pose_covariance=pose_ros, has_twist=has_twist, linear=linear, angular=angular,
        twist_covariance=twist_ros, has_wrench=has_wrench, force=force, torque=torque,
        residual_rms=np.asarray(final['residual_rms'], dtype=float)[kept],
        iterations=np.asarray(final['iterations'], dtype=np.int64)[kept],
        solve_time_s=np.full(len(kept), elapsed / max(count, 1)),
        condition=np.asarray(final['condition'], dtype=float)[kept])
    return arrays, counts


def _twists(robot, settings, rates, kept, pose, covariance, stamps, previous):
    """Return φ (M, 6) (NaN rows where unknown) and its covariance (M, 6, 6)."""
    count = len(kept)
    twist = np.full((count, 6), np.nan)
    twist_cov = np.full((count, 6, 6), np.nan)
    if settings.twist_source != 'poses' and rates is not None:
        length_sigma = settings.cable_length_stddev
        gram_inverse = covariance / (length_sigma * length_sigma)
        twist = est.twist_from_length_rates(robot.jacobian(pose), rates[kept], gram_inverse)
        sigma = settings.cable_velocity_stddev
        return twist, sigma * sigma * gram_inverse
    if settings.twist_source == 'velocity' or count == 0:
        return twist, twist_cov
    if previous is not None:
        before_pose = np.concatenate([previous[0][None], pose[:-1]])
        before_stamp = np.concatenate([[previous[1]], stamps[:-1]])
        before_cov = np.concatenate([previous[2][None], covariance[:-1]])
        rows = slice(0, count)
    else:
        before_pose, before_stamp, before_cov = pose[:-1], stamps[:-1], covariance[:-1]
        rows = slice(1, count)
    dt = (stamps[rows] - before_stamp) * 1e-9
    twist[rows] = est.twist_from_poses(before_pose, pose[rows], dt[:, None])
    twist_cov[rows] = (covariance[rows] + before_cov) / (dt * dt)[:, None, None]
    return twist, twist_cov
