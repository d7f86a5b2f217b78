"""
Cable-state estimation: one cable measurement in, one estimate or one drop reason out.

This is what ``fk_node`` does with each sensor_msgs/JointState and what ``cdpr-dq replay``
does with each recorded one: the same compiled function, so both give the same numbers bit
for bit. :func:`estimate_stream` runs it over a sequence of messages, carrying the estimator
state (warm start, last stamp, previous published pose) from one to the next as the node
does; :class:`cdpr_dq.estimation.estimator.CableStateEstimator` calls it with one message at a
time.

Per message (see :class:`cdpr_dq.estimation.estimator.CableStateEstimator` for the rules in words):
input checks, the stamp rules, the lengths matched to the robot's cables by the message's
layout (its names resolved to columns once per distinct name list), the solve warm-started
from the last published pose (a cold start when that fails), a cold multistart when the
residual is above what the length noise explains, the covariance σ²(ΛᵀΛ)⁻¹, the twist from
the length rates (eq. 67) or from consecutive poses (Theorem 3), and the wrench of the
measured tensions (eq. 68-69).

Outputs of a message are written into a float row and an integer row whose fields sit at the
offsets below (``F_*``, ``I_*``); drop reasons and event counts use the codes below (``DROP_*``,
``EVENT_*``), indices into the ``counts`` array.
"""

import math
from typing import NamedTuple

import numpy as np

from . import cables as cable_model
from .dq import (conjugate, from_quaternion_translation, log, multiply, rotation_matrix,
                 torque_force_from_wrench)
from .arena import new_arena, release, take, take_copy, take_matrix, take_zeros
from .jit import jit, jit_noalloc
from .messages import (J_ARRAYS, M_SENT, M_STAMP, M_VALUES, ODOMETRY_VALUES, POSE_VALUES,
                       TWIST_VALUES, WRENCH_VALUES, copy_payload, layout_matches,
                       odometry_values, pose_values, read_stamp, twist_values, wrench_values,
                       write_stamp)
from .linalg import assign, ldl, ldl_inverse, ldl_solve, runtime, symmetric_eigenvalues
from .cables import OFFSET, STIFFNESS, model_from
from .solver import (better, box_center, carve, local, solve, solve_from, start_pose, targets,
                     workspace, workspace_size)
from .solver import settings_from as solver_settings_from

MIN_CABLES = 6

# Status of a message: PUBLISHED or a drop reason.
PUBLISHED = 0
DROP_LENGTH_MISMATCH = 1
DROP_DUPLICATE_NAMES = 2
DROP_TOO_FEW_CABLES = 3
DROP_RESIDUAL_TOO_HIGH = 4
DROP_SOLVER_FAILED = 5
DROP_DUPLICATE_STAMP = 6
DROP_NON_FINITE_OUTPUT = 7
DROP_TOO_MANY_NAMES = 8
DROP_INFEASIBLE_TENSIONS = 9
# Counted events that do not drop the message.
EVENT_INVALID_LENGTH = 16
EVENT_MISSING_CABLE = 17
EVENT_ZERO_STAMP = 18
EVENT_STAMP_BACKWARDS = 19
EVENT_COLD_START = 20
EVENT_DEGRADED = 21
EVENT_VELOCITY_IGNORED = 22
EVENT_EFFORT_IGNORED = 23
EVENT_MULTISTART = 24
EVENT_INVALID_TENSION = 25
EVENT_FAULT_ISOLATED = 26
EVENT_FAULT_UNISOLATED = 27
COUNTS = 32

# Twist sources (settings and the I_TWIST_SOURCE output).
TWIST_AUTO = 0
TWIST_VELOCITY = 1
TWIST_POSES = 2

# Float outputs of one message.
F_POSE = 0            # (8) unit dual quaternion, w >= 0
F_POSITION = 8        # (3) m, world frame
F_ORIENTATION = 11    # (4) w, x, y, z
F_TWIST = 15          # (6) φ in the basis (i, j, k, εi, εj, εk)
F_POSE_COVARIANCE = 21   # (36) nav_msgs order, world-frame axes
F_TWIST_COVARIANCE = 57  # (36) nav_msgs order, platform-frame axes
F_TORQUE = 93         # (3) N m, platform frame
F_FORCE = 96          # (3) N, platform frame
F_RESIDUAL_RMS = 99   # m
F_CONDITION = 100
F_DETAIL = 101        # a number for a drop's message (usable cables, residual RMS)
F_RESIDUALS = 102     # (n) L_i(η) + o_i − ℓ_i per robot cable, 0 where unused
#                       then (n) the tensions, N, measured or estimated (0 when unknown)
F_WIDTH = 102         # plus 2n

# Integer outputs of one message.
I_STATUS = 0
I_ITERATIONS = 1
I_HAS_TWIST = 2
I_TWIST_SOURCE = 3
I_HAS_WRENCH = 4
I_DEGRADED = 5
I_COLD_START = 6
I_STAMP = 7
I_ELASTIC = 8         # 1: the elasto-geometric solve gave the pose and the tensions
I_FAULT_HELD = 9      # 1: the same cables have been excluded for fault_hold_s or longer
I_EXCLUDED = 10       # how many cables fault isolation left out (CABLE_EXCLUDED entries)
I_SUSPECTED = 11      # how many CABLE_SUSPECTED entries
I_CABLES_USED = 12    # (n) per robot cable: CABLE_UNUSED, CABLE_USED, CABLE_EXCLUDED or
#                       CABLE_SUSPECTED
I_WIDTH = 12          # plus n

CABLE_UNUSED = 0
"""A robot cable the message did not give a usable length for."""
CABLE_USED = 1
CABLE_EXCLUDED = 2
"""A cable with a usable length that fault isolation left out (:func:`isolate`)."""
CABLE_SUSPECTED = 3
"""A used cable that, with one other, best explains a failed fault test that the geometry
cannot pin on either (:func:`isolate`)."""

MAX_LENGTH = 1.0e6
"""Longest usable cable length, m, and fastest usable length rate, m/s: beyond it a reading is
as unusable as infinity (squared in the loss, or through Λ, it would overflow)."""

MAX_TENSION = 1.0e9
"""Largest sane tension, N: a measured one beyond it is a sensor fault, and the robot file's
tension bounds stop there (:mod:`cdpr_dq.model.inputs`)."""

RIGID_STIFFNESS = 1e12
"""E·A (N) standing in for a rigid cable in the elasto-geometric solve."""

UNKNOWN_VARIANCE = 1.0e6
"""Variance put on the diagonal of a covariance whose quantity is unknown (no twist yet)."""

MULTISTART_Z = 4.753424308822899
"""Standard normal quantile of 1 − 1e-6: a residual above the χ² bound at this level starts
the cold multistart (:func:`chi2_bound`)."""

ISOLATION_MARGIN = 25.0
"""How much larger (in χ², (Σr²)/σ²) the second-best candidate's residual must be than the
best's for fault isolation to exclude the best: a 5σ likelihood gap."""

AGREE_Z = 3.090232306167813
"""Standard normal quantile of 1 − 1e-3: an excluded cable whose residual, rejoined to the
others, is within this χ² quantile agrees with them again (:func:`held_exclusion`)."""

MIN_REDUNDANCY_TO_ISOLATE = 2
"""Redundant lengths (m − 6) a fault needs to be isolated, not only detected: with one, every
cable's fault moves the residual along the same single direction, so removing any cable
leaves a consistent set."""


class EstimationSettings(NamedTuple):
    """
    The estimator's settings as the kernel reads them (see EstimatorSettings).

    ``limit`` is the solver fallback's RMS residual limit, max(residual_limit, 5σ).
    ``fault_z`` is the standard normal quantile of fault isolation's χ² test (0: no fault
    isolation), ``fault_bounds`` that test's exact χ² quantiles of 1 .. FAULT_TABLE degrees
    of freedom, ``fault_hold`` the time after which an exclusion is persistent, ns.
    """

    residual_threshold: float
    cable_length_stddev: float
    cable_velocity_stddev: float
    twist_source: int
    has_initial_pose: bool
    initial_pose: np.ndarray
    limit: float
    fault_z: float
    fault_hold: float
    fault_bounds: np.ndarray


FAULT_TABLE = 64
"""Degrees of freedom up to which the fault test's χ² quantiles are exact (a table)."""


def pack_settings(residual_threshold, cable_length_stddev, cable_velocity_stddev,
                  twist_source, initial_pose, limit, fault_z, fault_hold_s,
                  fault_bounds) -> np.ndarray:
    """
    Return estimation settings as one float array (see :func:`settings_from`).

    Layout: threshold, σ, σ_v, twist source code, has initial pose, the initial pose (8),
    the fallback limit, the fault test's quantile, the fault hold time (ns), the fault
    test's exact χ² quantiles of 1 .. FAULT_TABLE degrees of freedom (``fault_bounds``).
    """
    has_initial = initial_pose is not None
    pose = np.asarray(initial_pose, dtype=float) if has_initial else np.zeros(8)
    bounds = np.asarray(fault_bounds, dtype=float)
    if bounds.shape != (FAULT_TABLE,):
        raise ValueError(f'fault_bounds: need {FAULT_TABLE} quantiles, got {bounds.shape}')
    return np.concatenate([[residual_threshold, cable_length_stddev, cable_velocity_stddev,
                            twist_source, 1.0 if has_initial else 0.0], pose,
                           [limit, fault_z, fault_hold_s * 1e9], bounds])


@jit
def settings_from(packed):
    """Return the :class:`EstimationSettings` of :func:`pack_settings`'s array."""
    return EstimationSettings(packed[0], packed[1], packed[2], int(packed[3]),
                              packed[4] != 0.0, packed[5:13], packed[13], packed[14],
                              packed[15], packed[16:16 + FAULT_TABLE])


class EstimatorState(NamedTuple):
    """
    What the estimator carries from one message to the next.

    ``floats``: the warm start pose (8), the previous published pose (8) and its covariance
    (36), then per cable the fault evidence of :func:`isolate` (n). ``ints``: has warm start,
    has last stamp, last stamp (ns), has previous, previous stamp (ns), the cables excluded by
    fault isolation (two indices, −1 for none), the stamp since which they have been (ns),
    and whether there is evidence.
    """

    floats: np.ndarray
    ints: np.ndarray


S_HAS_WARM = 0
S_HAS_LAST = 1
S_LAST_STAMP = 2
S_HAS_PREVIOUS = 3
S_PREVIOUS_STAMP = 4
S_FAULT_A = 5
S_FAULT_B = 6
S_FAULT_SINCE = 7
S_EVIDENCE = 8
STATE_INTS = 9
STATE_FLOATS = 52
"""Floats of the state before the fault evidence (n more)."""


@jit_noalloc
def reset(settings, state):
    """Forget the warm start (back to the initial pose, if any), last stamp, previous, fault."""
    floats, ints = state.floats, state.ints
    ints[S_HAS_WARM] = 1 if settings.has_initial_pose else 0
    if settings.has_initial_pose:
        assign(floats[:8], settings.initial_pose)
    ints[S_HAS_LAST] = 0
    ints[S_HAS_PREVIOUS] = 0
    ints[S_FAULT_A] = -1
    ints[S_FAULT_B] = -1
    forget_evidence(state)


@jit_noalloc
def forget_evidence(state):
    """Zero the fault evidence (the lengths agree, or the stream starts over)."""
    for i in range(STATE_FLOATS, state.floats.size):
        state.floats[i] = 0.0
    state.ints[S_EVIDENCE] = 0


@jit_noalloc
def chi2_quantile(dof, z):
    """
    Return the χ² quantile of ``dof`` ≥ 1 degrees of freedom at Φ(z) (Wilson–Hilferty).

    k (1 − 2/(9k) + z √(2/(9k)))³ with z the normal quantile; within a few per cent of the
    exact quantile for k ≥ 3 and above it for k = 1, 2 (fewer false alarms).
    """
    k = float(dof)
    a = 2.0 / (9.0 * k)
    return k * (1.0 - a + z * math.sqrt(a)) ** 3


@jit_noalloc
def chi2_bound(dof):
    """Return the χ² quantile of ``dof`` degrees of freedom at 1 − 1e-6 (the multistart's)."""
    return chi2_quantile(dof, MULTISTART_Z)


@jit_noalloc
def fault_bound(settings, dof):
    """Return the fault test's χ² quantile of ``dof`` ≥ 1: the exact table, else approximate."""
    if dof <= settings.fault_bounds.size:
        return settings.fault_bounds[dof - 1]
    return chi2_quantile(dof, settings.fault_z)


@jit_noalloc
def consistent(loss, m, settings):
    """
    Return whether m lengths pass the fault test: Σr² = 2·loss ≤ σ² χ²_{m−6}(1 − P_FA).

    The residual of the least-squares fit of m lengths with σ noise is σ² χ² distributed
    with the m − 6 redundant lengths as degrees of freedom; six or fewer always fit.
    """
    if m <= MIN_CABLES:
        return True
    sigma = settings.cable_length_stddev
    return 2.0 * loss <= sigma * sigma * fault_bound(settings, m - MIN_CABLES)


@jit_noalloc
def pose_covariance_to_ros(covariance, rotation, out):
    """
    Write the nav_msgs pose covariance (x, y, z, rotX, rotY, rotZ; world axes) of C (6×6).

    C is that of the perturbation θ = ½a + ½εb of η exp(θ) (eq. 78) in the platform frame.
    To first order η exp(θ) rotates by R a about world axes and moves the origin by R b (eq.
    21, 23), so with J = [[0, R], [R, 0]] the result is J (4C) Jᵀ (m², m·rad, rad²).
    """
    for r in range(6):
        # Row r of J is R's row r % 3 at the columns of the translation (rows 0-2) or of the
        # rotation (rows 3-5).
        first_r = 3 if r < 3 else 0
        for c in range(6):
            first_c = 3 if c < 3 else 0
            v = 0.0
            for i in range(3):
                for j in range(3):
                    v += rotation[r % 3, i] * covariance[first_r + i, first_c + j] \
                        * rotation[c % 3, j]
            out[r, c] = 4.0 * v


@jit_noalloc
def twist_covariance_to_ros(covariance, out):
    """
    Write the nav_msgs twist covariance (vx, vy, vz, wx, wy, wz) of that of φ (6×6).

    (w, v) = 2φ (eq. 32), so it is 4 P C Pᵀ with P swapping the angular and linear blocks;
    both stay in the platform (child) frame: (m/s)², m/s·rad/s, (rad/s)².
    """
    for r in range(6):
        for c in range(6):
            out[r, c] = 4.0 * covariance[(r + 3) % 6, (c + 3) % 6]


@jit_noalloc
def twist_from_poses(previous, current, dt, out, work):
    """
    Write the constant body twist φ = log(η̄_prev η)/Δt that carries ``previous`` to ``current``.

    With a constant twist η̇ = ηφ (eq. 31) gives η(t + Δt) = η(t) exp(Δt φ) (eq. 24), so φ
    is the principal logarithm (Theorem 3) over Δt (s). ``work`` (16) is scratch.
    """
    inverse = work[:8]
    conjugate(previous, inverse)
    step = work[8:]
    multiply(inverse, current, step)
    log(step, out)
    for j in range(6):
        out[j] /= dt


@jit_noalloc
def twist_from_length_rates(lam, rates, rows, gram_inverse, out):
    """
    Write the body twist φ = (ΛᵀΛ)⁻¹Λᵀℓ̇ that best explains length rates (eq. 67).

    Least squares over the rows of Λ (eq. 66) and ℓ̇ (m/s) flagged in ``rows``;
    ``gram_inverse`` is (ΛᵀΛ)⁻¹ over those rows.
    """
    # Λᵀℓ̇ in six scalars: a jit_noalloc function has no array of its own.
    p0 = p1 = p2 = p3 = p4 = p5 = 0.0
    for k in range(rates.size):
        if rows[k]:
            rate = rates[k]
            p0 += lam[k, 0] * rate
            p1 += lam[k, 1] * rate
            p2 += lam[k, 2] * rate
            p3 += lam[k, 3] * rate
            p4 += lam[k, 4] * rate
            p5 += lam[k, 5] * rate
    projected = (p0, p1, p2, p3, p4, p5)
    for r in range(6):
        v = 0.0
        for c in range(6):
            v += gram_inverse[r, c] * projected[c]
        out[r] = v


@jit_noalloc
def gather(columns, values, out):
    """Write ``values`` (one per message name) per robot cable, 0 where a cable is absent."""
    for i in range(columns.size):
        out[i] = values[columns[i]] if columns[i] >= 0 else 0.0


@jit_noalloc
def finite(q, t):
    """Return whether the pose (Q, t) is finite."""
    return math.isfinite(q[0] + q[1] + q[2] + q[3] + t[0] + t[1] + t[2])


@jit_noalloc
def finite_values(values):
    """Return whether every entry of the 1-D ``values`` is finite (a sum could overflow)."""
    for k in range(values.size):
        if not math.isfinite(values[k]):
            return False
    return True


@jit_noalloc
def all_sane(values, rows, bound):
    """Return whether ``values`` is finite and below ``bound`` in size wherever ``rows`` is set."""
    for k in range(values.size):
        if rows[k] and not abs(values[k]) < bound:
            return False
    return True


@jit_noalloc
def estimate(model, solver_settings, settings, columns, name_count, duplicate, positions,
             position_count, velocities, velocity_count, efforts, effort_count, stamp,
             fallback_stamp, state, scratch, out_f, out_i, counts):
    """
    Estimate from one measurement; return its status (PUBLISHED or a DROP_ code).

    ``columns`` (n,) gives the column of each robot cable in the message (−1: absent),
    ``name_count`` the message's number of names and ``duplicate`` whether a name repeats;
    the value arrays hold at least their ``*_count`` entries. ``scratch`` is
    :func:`scratch_arrays` of the robot. Outputs go to ``out_f`` and ``out_i`` (offsets
    ``F_*``, ``I_*``), counts of drops and events to ``counts``.
    """
    n = columns.size
    out_i[I_STAMP] = stamp
    status, stamp = admit(settings, n, name_count, position_count, duplicate, stamp,
                          fallback_stamp, state, counts)
    out_i[I_STAMP] = stamp
    if status != PUBLISHED:
        if status == DROP_LENGTH_MISMATCH:
            out_f[F_DETAIL] = position_count
        return status
    ws, cables, target, lengths, valid, _, tensions, u, lam, modelled, subset, faulty, \
        suspects, everything, arena = scratch
    release(arena, 0)
    for i in range(n):
        faulty[i] = False
    suspects[0], suspects[1] = -1, -1
    has_tensions = measured_tensions(model, columns, name_count, efforts, effort_count,
                                     tensions, counts)
    usable = measured_lengths(model, columns, positions, has_tensions, tensions, lengths,
                              valid, counts)
    if usable < MIN_CABLES:
        counts[DROP_TOO_FEW_CABLES] += 1
        out_f[F_DETAIL] = usable
        return DROP_TOO_FEW_CABLES
    # Elastic cables whose tensions are not measured: the elasto-geometric solve needs every
    # cable and the platform's weight.
    elastic = not has_tensions and usable == n and model.mass > 0.0 and any_elastic(model)
    excluded = 0
    if elastic:
        outcome = elastic_outcome(model, solver_settings, settings, lengths, valid, state, ws,
                                  cables, target, tensions, arena)
    elif settings.fault_z > 0.0 and state.ints[S_FAULT_A] >= 0:
        outcome, excluded = held_exclusion(model, solver_settings, settings, lengths, valid,
                                           usable, state, ws, cables, target, subset, faulty,
                                           u, lam, modelled, everything, arena)
    if excluded > 0:
        counts[EVENT_FAULT_ISOLATED] += 1
    elif not elastic:
        outcome = solve_rigid(model, solver_settings, settings, lengths, valid, state, ws,
                              cables, target)
        outcome, excluded = checked(model, solver_settings, settings, lengths, valid, outcome,
                                    state, ws, cables, target, subset, faulty, suspects,
                                    counts, arena)
    converged, loss, iterations, cold, m = outcome
    if cold:
        counts[EVENT_COLD_START] += 1
    pose = out_f[F_POSE:F_POSE + 8]
    from_quaternion_translation(ws.q, ws.t, pose)
    if not (converged and finite(ws.q, ws.t)):
        counts[DROP_SOLVER_FAILED] += 1
        return DROP_SOLVER_FAILED
    rms = elastic_misfit(lengths, tensions, model, ws, cables, arena) if elastic \
        else math.sqrt(2.0 * loss / m)
    out_f[F_RESIDUAL_RMS] = rms
    out_f[F_DETAIL] = rms
    out_i[I_ITERATIONS] = iterations
    out_i[I_COLD_START] = cold
    if not rms <= settings.residual_threshold:
        counts[DROP_RESIDUAL_TOO_HIGH] += 1
        return DROP_RESIDUAL_TOO_HIGH
    if elastic:
        for i in range(n):
            if tensions[i] < 0.0:
                counts[DROP_INFEASIBLE_TENSIONS] += 1
                out_f[F_DETAIL] = tensions[i]
                return DROP_INFEASIBLE_TENSIONS
    return accept(model, settings, valid, usable - excluded, lengths, velocities, velocity_count,
                  name_count, columns, stamp, pose, has_tensions or elastic, elastic, state,
                  scratch, out_f, out_i, counts)


@jit_noalloc
def admit(settings, n, name_count, position_count, duplicate, stamp, fallback_stamp, state,
          counts):
    """
    Apply the input checks and the stamp rules; return (status, the stamp to use).

    Checked before any work: too many names, names and positions of different lengths,
    repeated names. Stamp zero takes the fallback; a repeated stamp is dropped; an earlier
    one (a looping bag) resets the state.
    """
    ints = state.ints
    if name_count > 16 * n:
        counts[DROP_TOO_MANY_NAMES] += 1
        return DROP_TOO_MANY_NAMES, stamp
    if name_count != position_count:
        counts[DROP_LENGTH_MISMATCH] += 1
        return DROP_LENGTH_MISMATCH, stamp
    if duplicate:
        counts[DROP_DUPLICATE_NAMES] += 1
        return DROP_DUPLICATE_NAMES, stamp
    if stamp == 0:
        counts[EVENT_ZERO_STAMP] += 1
        stamp = fallback_stamp
    if ints[S_HAS_LAST]:
        if stamp == ints[S_LAST_STAMP]:
            counts[DROP_DUPLICATE_STAMP] += 1
            return DROP_DUPLICATE_STAMP, stamp
        if stamp < ints[S_LAST_STAMP]:
            counts[EVENT_STAMP_BACKWARDS] += 1
            reset(settings, state)
    ints[S_HAS_LAST] = 1
    ints[S_LAST_STAMP] = stamp
    return PUBLISHED, stamp


@jit_noalloc
def any_elastic(model):
    """Return whether some cable has a stiffness (is elastic)."""
    for i in range(model.cables.shape[0]):
        if model.cables[i, STIFFNESS] > 0.0:
            return True
    return False


@jit_noalloc
def measured_tensions(model, columns, name_count, efforts, effort_count, tensions, counts):
    """
    Write the measured tension of every robot cable; return whether they are usable.

    Usable: one effort per name, every robot cable named, and every tension finite and below
    MAX_TENSION; present but unusable efforts are counted as ignored.
    """
    if effort_count == 0:
        return False
    usable = effort_count == name_count
    for i in range(columns.size):
        usable = usable and columns[i] >= 0
    if usable:
        gather(columns, efforts, tensions)
        for i in range(columns.size):
            usable = usable and abs(tensions[i]) < MAX_TENSION
    if not usable:
        counts[EVENT_EFFORT_IGNORED] += 1
    return usable


@jit_noalloc
def measured_lengths(model, columns, positions, has_tensions, tensions, lengths, valid,
                     counts):
    """
    Write the cables' lengths from their readings and flag the usable ones; return how many.

    ℓ_i = s_i · position_i (the position scales, metres per unit of the reading), stretched
    to ℓ_i (1 + T_i/EA_i) when the cable is elastic and its tension T_i measured: the
    geometric length the pose must explain. A reading that is missing, not finite or not a
    positive length below MAX_LENGTH, or an elastic cable's negative tension, leaves the cable
    out (counted).
    """
    gather(columns, positions, lengths)
    n = columns.size
    present = 0
    usable = 0
    for i in range(n):
        elastic = has_tensions and model.cables[i, STIFFNESS] > 0.0
        lengths[i] = cable_model.stretched_length(model, i, lengths[i], tensions[i], elastic)
        # Comparisons with NaN are false: a NaN length is not valid.
        valid[i] = columns[i] >= 0 and lengths[i] > 0.0 and lengths[i] < MAX_LENGTH
        present += columns[i] >= 0
        if valid[i] and elastic and tensions[i] < 0.0:
            valid[i] = False
            counts[EVENT_INVALID_TENSION] += 1
        usable += valid[i]
    if present < n:
        counts[EVENT_MISSING_CABLE] += n - present
    if usable < n:
        counts[EVENT_INVALID_LENGTH] += present - usable
        for i in range(n):
            if not valid[i]:
                lengths[i] = 0.0
    return usable


@jit_noalloc
def solve_rigid(model, solver_settings, settings, lengths, valid, state, ws, cables, target):
    """
    Solve the lengths as rigid cables: warm start, else cold.

    Returns :func:`cdpr_dq.kernel.solver.solve`'s (converged, loss, iterations, cold, m).
    A warm start that fails is retried cold.
    """
    warm = state.floats[:8]
    outcome = solve(model, solver_settings, lengths, valid, state.ints[S_HAS_WARM] == 1, warm,
                    settings.limit, ws, cables, target)
    if not (outcome[0] and finite(ws.q, ws.t)) and not outcome[3]:
        return solve(model, solver_settings, lengths, valid, runtime(False), warm,
                     settings.limit, ws, cables, target)
    return outcome


@jit_noalloc
def multistart(model, solver_settings, settings, lengths, valid, outcome, state, ws, cables,
               target, counts, arena):
    """
    Return the cold multistart's outcome where it fits better than the warm ``outcome``.

    For a converged warm solve whose residual exceeds what the length noise explains
    (:func:`chi2_bound` of the m − 6 redundant lengths at σ): a wrong minimum after a jump.
    """
    counts[EVENT_MULTISTART] += 1
    kept_q, kept_t = take_copy(arena, ws.q), take_copy(arena, ws.t)
    again = solve(model, solver_settings, lengths, valid, runtime(False), state.floats[:8],
                  settings.limit, ws, cables, target)
    if better(again[0], again[1], outcome[0], outcome[1]):
        return again
    assign(ws.q, kept_q)
    assign(ws.t, kept_t)
    return outcome


@jit_noalloc
def checked(model, solver_settings, settings, lengths, valid, outcome, state, ws, cables,
            target, subset, faulty, suspects, counts, arena):
    """
    Return (outcome, cables excluded) after the residual checks of a rigid solve.

    When the residual of a converged solve is larger than the length noise explains: the
    multistart (at the 1 − 1e-6 bound), then, when the fit still fails fault isolation's
    test (:func:`consistent` at ``fault_z``), the search of :func:`isolate`. Excluded cables
    are cleared in ``valid`` and set in ``faulty``; the returned outcome's pose is in ``ws``.
    """
    converged, loss, _, cold, m = outcome
    if not converged or m <= MIN_CABLES:
        return outcome, 0
    sigma, z = settings.cable_length_stddev, settings.fault_z
    testing = z > 0.0
    isolating = testing and m - MIN_CABLES >= MIN_REDUNDANCY_TO_ISOLATE
    if not cold and 2.0 * loss > sigma * sigma * chi2_bound(m - MIN_CABLES):
        outcome = multistart(model, solver_settings, settings, lengths, valid, outcome, state,
                             ws, cables, target, counts, arena)
    if testing and outcome[0]:
        if not consistent(outcome[1], m, settings):
            if isolating:
                isolated, excluded = isolate(model, solver_settings, settings, lengths, valid,
                                             outcome, state, ws, cables, target, subset,
                                             faulty, suspects, arena)
                if excluded > 0:
                    counts[EVENT_FAULT_ISOLATED] += 1
                    return isolated, excluded
            counts[EVENT_FAULT_UNISOLATED] += 1
        elif state.ints[S_EVIDENCE]:
            forget_evidence(state)
    return outcome, 0


@jit_noalloc
def leave_out(valid, a, b, subset):
    """Write ``valid`` without cables a and b (−1: none) to ``subset``."""
    for i in range(valid.size):
        subset[i] = valid[i] and i != a and i != b


@jit_noalloc
def exclude(model, lengths, valid, a, b, faulty, cables, target):
    """Move cables a and b (−1: none) from ``valid`` to ``faulty``; the targets follow."""
    for i in (a, b):
        if i >= 0:
            valid[i] = False
            faulty[i] = True
    targets(model, valid, lengths, cables, target)


@jit_noalloc
def held_exclusion(model, solver_settings, settings, lengths, valid, m, state, ws, cables,
                   target, subset, faulty, u, lam, modelled, everything, arena):
    """
    Return (outcome, cables excluded) of leaving out the cables excluded last time, again.

    A persistent fault costs one warm solve of the rest from the last pose instead of the
    full search. Kept when the rest fits the fault test (their uniqueness was settled when
    :func:`isolate` found them) and the excluded cables do not yet agree with them: their
    rejoining χ² (:func:`rejoined_chi2`) is above its 1 − 1e-3 quantile (``AGREE_Z``, far
    below the test that excluded them, so that a fault the geometry hides for a moment stays
    excluded). Else nothing is excluded (0) and the message takes the full path.
    """
    nothing = (False, math.inf, 0, False, 0)
    a, b = state.ints[S_FAULT_A], state.ints[S_FAULT_B]
    size = (a >= 0) + (b >= 0)
    if state.ints[S_HAS_WARM] == 0 or a < 0 or not valid[a] or (b >= 0 and not valid[b]) \
            or m - size - MIN_CABLES < 1:
        return nothing, 0
    q, t = take(arena, 4), take(arena, 3)
    start_pose(state.floats[:8], q, t)
    leave_out(valid, a, b, subset)
    converged, loss, iterations, left = solve_from(model, solver_settings, lengths, subset, q,
                                                   t, ws, cables, target)
    sigma = settings.cable_length_stddev
    if not (converged and finite(ws.q, ws.t) and consistent(loss, left, settings)):
        return nothing, 0
    rotation = take_matrix(arena, 3, 3)
    rotation_matrix(ws.q, rotation)
    rejoining = rejoined_chi2(model, lengths, subset, a, b, rotation, ws.t, u, lam, modelled,
                              sigma, everything, arena)
    if rejoining <= chi2_quantile(size, AGREE_Z):
        return nothing, 0
    exclude(model, lengths, valid, a, b, faulty, cables, target)
    return (converged, loss, iterations, False, left), size


@jit_noalloc
def rejoined_chi2(model, lengths, subset, a, b, rotation, position, u, lam, modelled, sigma,
                  everything, arena):
    """
    Return how much the χ² of a fit grows when cables a and b (−1: none) rejoin ``subset``.

    To first order, for the fit of ``subset`` at the pose (R, t): r_Eᵀ (I + Λ_E G⁻¹ Λ_Eᵀ)⁻¹
    r_E / σ² with r_E the rejoining cables' residuals L_i + o_i − ℓ_i there, Λ_E their rows
    of Λ (eq. 66) and G = ΛᵀΛ over ``subset`` (the update of a least-squares fit by new
    rows). Needs no second solve. ``everything`` is 0, ..., n − 1.
    """
    cable_model.cable_directions(model, everything, rotation, position, u, modelled)
    cable_model.jacobian(model, everything, u, lam)
    gram = take_matrix(arena, 6, 6)
    cable_model.masked_gram(lam, subset, gram)
    factor = take_matrix(arena, 6, 6)
    if not ldl(gram, take_zeros(arena, 6), factor):
        return math.inf
    rejoining = (a, b)
    size = 1 if b < 0 else 2
    solved = take_matrix(arena, 2, 6)
    coupling = take_matrix(arena, 2, 2)
    coupling[0, 0], coupling[0, 1], coupling[1, 0], coupling[1, 1] = 1.0, 0.0, 0.0, 1.0
    residual = take_zeros(arena, 2)
    for e in range(size):
        i = rejoining[e]
        ldl_solve(factor, lam[i], solved[e])
        residual[e] = modelled[i] + model.cables[i, OFFSET] - lengths[i]
    for e in range(size):
        for f in range(size):
            for c in range(6):
                coupling[e, f] += lam[rejoining[e], c] * solved[f, c]
    if size == 1:
        return residual[0] * residual[0] / (coupling[0, 0] * sigma * sigma)
    det = coupling[0, 0] * coupling[1, 1] - coupling[0, 1] * coupling[1, 0]
    quadratic = (coupling[1, 1] * residual[0] ** 2 - 2.0 * coupling[0, 1] * residual[0]
                 * residual[1] + coupling[0, 0] * residual[1] ** 2) / det
    return quadratic / (sigma * sigma)


@jit_noalloc
def isolate(model, solver_settings, settings, lengths, valid, outcome, state, ws, cables,
            target, subset, faulty, suspects, arena):
    """
    Return (outcome, cables excluded): the one cable, else pair, that explains the misfit.

    Each candidate is left out in turn and the rest solved warm from the pose fitted to all
    (:func:`cdpr_dq.kernel.solver.solve_from`). The candidate whose removal leaves the
    smallest residual is the maximum-likelihood fault (for one outlier, its loss drop is the
    squared normalized residual of Baarda's w-test). It is excluded when the rest fits the
    fault test (:func:`consistent`, with a redundant length left to show it) and the
    runner-up's χ² is at least ``ISOLATION_MARGIN`` larger.

    A close runner-up means the geometry cannot tell the two apart at this pose. A fault
    that persists while the platform moves is told apart over time: each failed test adds
    to every cable's evidence the χ² its removal leaves above the best candidate's (the log
    likelihood ratio against it, summed over messages, as in a sequential test), and the
    cable whose evidence leads all others' by ``ISOLATION_MARGIN`` is excluded when the rest
    fits. Otherwise nothing is excluded and the two candidates go to ``suspects`` (leaving
    both out was tried: six cables without redundancy were worse, up to 15 mm off on the lab
    robot). A message that passes the test forgets the evidence. Pairs (which need m ≥ 9)
    are tried only when no single cable's removal fits.
    """
    m = outcome[4]
    n = valid.size
    sigma = settings.cable_length_stddev
    margin = 0.5 * sigma * sigma * ISOLATION_MARGIN
    full_q, full_t = take_copy(arena, ws.q), take_copy(arena, ws.t)
    best_q, best_t = take_copy(arena, ws.q), take_copy(arena, ws.t)
    losses = take(arena, n)
    for i in range(n):
        losses[i] = math.inf
    for size in range(1, 3):
        if m - size - MIN_CABLES < 1:
            break
        best, second = math.inf, math.inf
        best_a, best_b, second_a, best_iterations, best_m = -1, -1, -1, 0, 0
        for a in range(n):
            for b in range(a, n):
                if not (valid[a] and valid[b]) or (b == a) != (size == 1):
                    continue
                other = b if size == 2 else -1
                leave_out(valid, a, other, subset)
                converged, loss, iterations, left = solve_from(
                    model, solver_settings, lengths, subset, full_q, full_t, ws, cables,
                    target)
                if not (converged and finite(ws.q, ws.t)):
                    continue
                if size == 1:
                    losses[a] = loss
                if loss < best:
                    second, second_a = best, best_a
                    best, best_a, best_b = loss, a, other
                    best_iterations, best_m = iterations, left
                    assign(best_q, ws.q)
                    assign(best_t, ws.t)
                elif loss < second:
                    second, second_a = loss, a
        if size == 1 and best_a >= 0:
            add_evidence(state, losses, best, sigma)
        if best_a < 0 or not consistent(best, best_m, settings):
            continue
        if second - best >= margin:
            assign(ws.q, best_q)
            assign(ws.t, best_t)
            exclude(model, lengths, valid, best_a, best_b, faulty, cables, target)
            return (True, best, best_iterations, outcome[3], best_m), size
        if size == 1:
            chosen = evident(state, valid)
            if chosen >= 0 and consistent(losses[chosen], best_m, settings):
                leave_out(valid, chosen, -1, subset)
                converged, loss, iterations, left = solve_from(
                    model, solver_settings, lengths, subset, full_q, full_t, ws, cables,
                    target)
                if converged and finite(ws.q, ws.t):
                    exclude(model, lengths, valid, chosen, -1, faulty, cables, target)
                    return (True, loss, iterations, outcome[3], left), 1
            suspects[0], suspects[1] = best_a, second_a
        break
    assign(ws.q, full_q)
    assign(ws.t, full_t)
    targets(model, valid, lengths, cables, target)
    return outcome, 0


@jit_noalloc
def add_evidence(state, losses, best, sigma):
    """Add each cable's χ² gap 2(loss_i − best)/σ² to its fault evidence (solved ones only)."""
    evidence = state.floats[STATE_FLOATS:]
    for i in range(losses.size):
        if losses[i] < math.inf:
            evidence[i] += 2.0 * (losses[i] - best) / (sigma * sigma)
    state.ints[S_EVIDENCE] = 1


@jit_noalloc
def evident(state, valid):
    """Return the cable whose evidence leads every other's by ISOLATION_MARGIN, else −1."""
    evidence = state.floats[STATE_FLOATS:]
    first, second, chosen = math.inf, math.inf, -1
    for i in range(valid.size):
        if not valid[i]:
            continue
        if evidence[i] < first:
            first, second, chosen = evidence[i], first, i
        elif evidence[i] < second:
            second = evidence[i]
    return chosen if second - first >= ISOLATION_MARGIN else -1


@jit_noalloc
def note_fault(settings, state, faulty, stamp):
    """
    Record the cables excluded in this published message; return whether they are held.

    Held: the same cables have been excluded in every published message for ``fault_hold``
    or longer. A message that uses every cable (they agree again) ends the episode.
    """
    ints = state.ints
    a, b = -1, -1
    for i in range(faulty.size):
        if faulty[i]:
            if a < 0:
                a = i
            else:
                b = i
    if a != ints[S_FAULT_A] or b != ints[S_FAULT_B]:
        ints[S_FAULT_A] = a
        ints[S_FAULT_B] = b
        ints[S_FAULT_SINCE] = stamp
    return a >= 0 and stamp - ints[S_FAULT_SINCE] >= settings.fault_hold


@jit_noalloc
def elastic_outcome(model, solver_settings, settings, lengths, valid, state, ws, cables,
                    target, tensions, arena):
    """
    Return (converged, energy, iterations, cold, m) of the elasto-geometric FK, pose in ws.

    From the last pose when there is one (tracking: it is nearer than the rigid fit of the
    unstretched lengths, which lies 1-10 cm above the stretched pose on CoGiRo, and it keeps
    the solve in the equilibrium it follows); else, or when that fails, from the rigid fit,
    kept even when held on a workspace bound (near the anchors' plane it lies beyond it, the
    elastic minimum inside). A solve from the rigid fit that fails or ends with a tension
    outside [0, max_tension] goes on to :func:`elastic_multistart`.
    """
    if state.ints[S_HAS_WARM] == 1:
        m = targets(model, valid, lengths, cables, target)
        start_pose(state.floats[:8], ws.q, ws.t)
        converged, loss, iterations = solve_elastic(model, solver_settings, lengths, cables,
                                                    target, ws, tensions, arena)
        if converged and finite(ws.q, ws.t):
            return converged, loss, iterations, False, m
    outcome = solve_rigid(model, solver_settings, settings, lengths, valid, state, ws, cables,
                          target)
    converged, _, _, cold, m = outcome
    if converged or (m == valid.size and finite(ws.q, ws.t)):
        converged, loss, iterations = solve_elastic(model, solver_settings, lengths, cables,
                                                    target, ws, tensions, arena)
        outcome = converged, loss, iterations, cold, m
        if converged and finite(ws.q, ws.t) and admissible(model, cables[:m], tensions):
            return outcome
    return elastic_multistart(model, solver_settings, lengths, ws, cables[:m], target[:m],
                              tensions, outcome, arena)


@jit_noalloc
def admissible(model, cables, tensions):
    """Return whether every tension of ``cables`` lies in [0, the robot's max_tension], N."""
    limit = model.max_tension
    for k in range(cables.size):
        value = tensions[cables[k]]
        if not (0.0 <= value <= limit):
            return False
    return True


@jit_noalloc
def elastic_multistart(model, solver_settings, lengths, ws, cables, target, tensions, outcome,
                       arena):
    """
    Return the first admissible elastic solve from the cold-start orientations, else ``outcome``.

    For a cold elastic start whose equilibrium needs a negative tension or one above
    ``max_tension``, or that failed. Its residual is identically zero (the tensions absorb
    any misfit: see :func:`solve_elastic`), so only the tensions tell a wrong equilibrium:
    one at the top of CoGiRo's workspace, reached from the rigid fit, hung 0.49 m off with
    9006 N where the truth needs at most 2866 N. Each start orientation is tried from the box
    centre (:func:`cdpr_dq.kernel.solver.box_center`), as the rigid cold start does; the first
    converged, finite and admissible one is kept. Without one, ``outcome``, its pose and its
    tensions are left as they were.
    """
    kept_q, kept_t = take_copy(arena, ws.q), take_copy(arena, ws.t)
    kept_tensions = take_copy(arena, tensions)
    centre = take(arena, 3)
    box_center(model, cables, target, centre)
    starts = solver_settings.start_quaternions
    for s in range(starts.shape[0]):
        at = arena.top[0]
        assign(ws.q, starts[s])
        assign(ws.t, centre)
        converged, loss, iterations = solve_elastic(model, solver_settings, lengths, cables,
                                                    target, ws, tensions, arena)
        release(arena, at)
        if converged and finite(ws.q, ws.t) and admissible(model, cables, tensions):
            return converged, loss, iterations, True, cables.size
    assign(ws.q, kept_q)
    assign(ws.t, kept_t)
    assign(tensions, kept_tensions)
    return outcome


@jit_noalloc
def solve_elastic(model, solver_settings, lengths, cables, target, ws, tensions, arena):
    """
    Run the elasto-geometric forward kinematics from the rigid solution in ``ws``.

    The pose and the tensions together: the cables are springs of stiffness
    k_i = EA_i/ℓ₀_i about their measured unstretched lengths ℓ₀_i (L = ℓ₀ (1 + T/EA)), and
    the platform hangs in static equilibrium under them and its weight, the minimum of the
    potential energy ½ Σ k_i r_i² + U (r_i = L_i + o_i − ℓ₀_i, U of the weight). n length
    equations and 6 of equilibrium for n tensions and 6 pose coordinates: the tensions
    T_i = k_i r_i are the ones the stretched lengths imply. Returns (converged, energy,
    iterations); the tensions go to ``tensions`` (robot order).
    """
    m = cables.size
    weights = ws.weights
    for k in range(m):
        i = cables[k]
        stiffness = model.cables[i, STIFFNESS]
        # A rigid cable among elastic ones: a spring stiffer than any of theirs.
        weights[k] = (stiffness if stiffness > 0.0 else RIGID_STIFFNESS) / lengths[i]
    start_q, start_t = take_copy(arena, ws.q), take_copy(arena, ws.t)
    converged, loss, iterations = local(model, solver_settings, cables, target, weights,
                                        runtime(True), start_q, start_t, ws)
    rotation = take_matrix(arena, 3, 3)
    rotation_matrix(ws.q, rotation)
    cable_model.cable_directions(model, cables, rotation, ws.t, ws.u, ws.lengths)
    for k in range(m):
        tensions[cables[k]] = weights[k] * (ws.lengths[k] - target[k])
        weights[k] = 1.0
    return converged, loss, iterations


@jit_noalloc
def elastic_misfit(lengths, tensions, model, ws, cables, arena):
    """Return the RMS of L_i + o_i − ℓ₀_i (1 + T_i/EA_i) at the elastic solution, m."""
    rotation = take_matrix(arena, 3, 3)
    rotation_matrix(ws.q, rotation)
    cable_model.cable_directions(model, cables, rotation, ws.t, ws.u, ws.lengths)
    total = 0.0
    for k in range(cables.size):
        i = cables[k]
        stiffness = model.cables[i, STIFFNESS]
        stretch = tensions[i] / stiffness if stiffness > 0.0 else 0.0
        r = ws.lengths[k] + model.cables[i, OFFSET] - lengths[i] * (1.0 + stretch)
        total += r * r
    return math.sqrt(total / cables.size)


@jit_noalloc
def covariance_rigid(lam, valid, sigma, gram, out, arena):
    """Write σ²(ΛᵀΛ)⁻¹ over the valid rows (the Cramér-Rao bound of eq. 77's estimate)."""
    factor = take_matrix(arena, 6, 6)
    if not ldl(gram, take_zeros(arena, 6), factor):
        return False
    ldl_inverse(factor, out)
    for r in range(6):
        for c in range(6):
            out[r, c] *= sigma * sigma
    return True


@jit_noalloc
def covariance_elastic(model, cables, lengths, target, rotation, position, u, lam, tensions,
                       sigma, out, arena):
    """
    Write the covariance of the elasto-geometric pose from σ on the unstretched lengths.

    At the minimum the energy's gradient vanishes, so dθ = H⁻¹ Λᵀ K' dℓ₀ with H its Lie
    Hessian and K' = diag(k_i (1 + r_i/ℓ₀_i)), ∂(k_i r_i)/∂ℓ₀_i = −K'_i: the covariance is
    σ² H⁻¹ Λᵀ K'² Λ H⁻¹.
    """
    m = cables.size
    weights = take(arena, m)
    residual = take(arena, m)
    modelled = take(arena, m)
    cable_model.cable_directions(model, cables, rotation, position, u, modelled)
    for k in range(m):
        i = cables[k]
        weights[k] = (model.cables[i, STIFFNESS] if model.cables[i, STIFFNESS] > 0.0
                      else RIGID_STIFFNESS) / lengths[i]
        residual[k] = modelled[k] - target[k]
    cable_model.jacobian(model, cables, u, lam)
    hess = take_matrix(arena, 6, 6)
    cable_model.loss_hessian(model, cables, weights, rotation, position, u, modelled,
                             residual, lam, runtime(True), hess, take_matrix(arena, 3, 3))
    cable_model.add_gravity_hessian(model, rotation, hess)
    factor = take_matrix(arena, 6, 6)
    if not ldl(hess, take_zeros(arena, 6), factor):
        return False
    inverse = take_matrix(arena, 6, 6)
    ldl_inverse(factor, inverse)
    # G = H⁻¹ Λᵀ K', then σ² G Gᵀ.
    g = take_matrix(arena, 6, m)
    for k in range(m):
        scale = weights[k] * (1.0 + residual[k] / lengths[cables[k]])
        for r in range(6):
            v = 0.0
            for c in range(6):
                v += inverse[r, c] * lam[k, c]
            g[r, k] = v * scale
    for r in range(6):
        for c in range(6):
            v = 0.0
            for k in range(m):
                v += g[r, k] * g[c, k]
            out[r, c] = sigma * sigma * v
    return True


@jit_noalloc
def accept(model, settings, valid, usable, lengths, velocities, velocity_count, name_count,
           columns, stamp, pose, has_tensions, elastic, state, scratch, out_f, out_i, counts):
    """Finish an accepted solve: covariance, twist, wrench, residuals; advance the state."""
    n = columns.size
    floats, ints = state.floats, state.ints
    ws, cables, target, _, _, rates, tensions, u, lam, modelled, _, faulty, suspects, \
        everything, arena = scratch
    if pose[0] < 0.0:
        for j in range(8):
            pose[j] = -pose[j]
    quaternion = out_f[F_ORIENTATION:F_ORIENTATION + 4]
    position = out_f[F_POSITION:F_POSITION + 3]
    assign(quaternion, pose[:4])
    rotation = take_matrix(arena, 3, 3)
    rotation_matrix(quaternion, rotation)
    for j in range(3):
        # the solver's t, unchanged by the sign of η
        position[j] = ws.t[j]
    cable_model.cable_directions(model, everything, rotation, position, u, modelled)
    cable_model.jacobian(model, everything, u, lam)
    residuals = out_f[F_RESIDUALS:F_RESIDUALS + n]
    out_tensions = out_f[F_RESIDUALS + n:F_RESIDUALS + 2 * n]
    excluded = 0
    suspected = 0
    for i in range(n):
        stretch = tensions[i] / model.cables[i, STIFFNESS] \
            if elastic and model.cables[i, STIFFNESS] > 0.0 else 0.0
        residuals[i] = modelled[i] + model.cables[i, OFFSET] - lengths[i] * (1.0 + stretch) \
            if valid[i] or faulty[i] else 0.0
        out_tensions[i] = tensions[i] if has_tensions else 0.0
        out_i[I_CABLES_USED + i] = CABLE_EXCLUDED if faulty[i] else CABLE_UNUSED
        if valid[i]:
            out_i[I_CABLES_USED + i] = CABLE_SUSPECTED if i == suspects[0] or i == suspects[1] \
                else CABLE_USED
        excluded += out_i[I_CABLES_USED + i] == CABLE_EXCLUDED
        suspected += out_i[I_CABLES_USED + i] == CABLE_SUSPECTED
    out_i[I_EXCLUDED] = excluded
    out_i[I_SUSPECTED] = suspected
    # cond Λ over the cables used, from ΛᵀΛ's eigenvalues.
    gram = take_matrix(arena, 6, 6)
    cable_model.masked_gram(lam, valid, gram)
    eigenvalues = take(arena, 6)
    symmetric_eigenvalues(gram, eigenvalues, take_matrix(arena, 7, 6))
    sigma = settings.cable_length_stddev
    flat_covariance = take(arena, 36)
    covariance = flat_covariance.reshape(6, 6)
    if elastic:
        ok = covariance_elastic(model, cables[:n], lengths, target, rotation, position, u,
                                take_matrix(arena, n, 6), tensions, sigma, covariance, arena)
    else:
        ok = covariance_rigid(lam, valid, sigma, gram, covariance, arena)
    if not (eigenvalues[0] > 0.0 and ok):
        # Singular: the covariance would be infinite.
        out_f[F_CONDITION] = math.inf
        counts[DROP_NON_FINITE_OUTPUT] += 1
        return DROP_NON_FINITE_OUTPUT
    condition = math.sqrt(eigenvalues[5] / eigenvalues[0])
    out_f[F_CONDITION] = condition
    gram_inverse = take_matrix(arena, 6, 6)
    for r in range(6):
        for c in range(6):
            gram_inverse[r, c] = covariance[r, c] / (sigma * sigma)

    # Length rates (scaled like the readings, stretched like the lengths), when usable.
    has_rates = False
    if settings.twist_source != TWIST_POSES and velocity_count > 0:
        if velocity_count == name_count:
            gather(columns, velocities, rates)
            for i in range(n):
                # The rate of the stretched length, the tension's own rate left out.
                rates[i] = cable_model.stretched_length(model, i, rates[i], tensions[i],
                                                        has_tensions)
            has_rates = all_sane(rates, valid, MAX_LENGTH)
        if not has_rates:
            counts[EVENT_VELOCITY_IGNORED] += 1

    twist = out_f[F_TWIST:F_TWIST + 6]
    flat_twist_covariance = take(arena, 36)
    twist_covariance = flat_twist_covariance.reshape(6, 6)
    source = 0
    if has_rates:
        twist_from_length_rates(lam, rates, valid, gram_inverse, twist)
        speed = settings.cable_velocity_stddev
        for r in range(6):
            for c in range(6):
                twist_covariance[r, c] = gram_inverse[r, c] * (speed * speed)
        source = TWIST_VELOCITY
    elif settings.twist_source != TWIST_VELOCITY and ints[S_HAS_PREVIOUS]:
        dt = (stamp - ints[S_PREVIOUS_STAMP]) * 1e-9
        twist_from_poses(floats[8:16], pose, dt, twist, take(arena, 16))
        previous_covariance = floats[16:52].reshape(6, 6)
        # Errors of the two poses are independent, so their covariances add.
        for r in range(6):
            for c in range(6):
                twist_covariance[r, c] = (covariance[r, c] + previous_covariance[r, c]) / (dt * dt)
        source = TWIST_POSES
    else:
        for j in range(6):
            twist[j] = 0.0
    if source != 0 and not (finite_values(twist) and finite_values(flat_twist_covariance)):
        # Rates near the float maximum overflow the fit: the pose stands, its twist unknown.
        counts[EVENT_VELOCITY_IGNORED] += 1
        source = 0
        for j in range(6):
            twist[j] = 0.0
    out_i[I_HAS_TWIST] = source != 0
    out_i[I_TWIST_SOURCE] = source

    pose_ros = out_f[F_POSE_COVARIANCE:F_POSE_COVARIANCE + 36].reshape(6, 6)
    pose_covariance_to_ros(covariance, rotation, pose_ros)
    twist_ros = out_f[F_TWIST_COVARIANCE:F_TWIST_COVARIANCE + 36].reshape(6, 6)
    if source != 0:
        twist_covariance_to_ros(twist_covariance, twist_ros)
    else:
        for r in range(6):
            for c in range(6):
                twist_ros[r, c] = UNKNOWN_VARIANCE if r == c else 0.0
    wrench = take_zeros(arena, 6)
    with_wrench = has_tensions
    if has_tensions:
        cable_model.cable_wrench(lam, tensions, wrench)
        if not finite_values(wrench):
            # Efforts near the float maximum overflow the wrench: the pose stands without it.
            counts[EVENT_EFFORT_IGNORED] += 1
            with_wrench = False
            for j in range(6):
                wrench[j] = 0.0
            for i in range(n):
                out_tensions[i] = 0.0
    torque_force_from_wrench(wrench, out_f[F_TORQUE:F_TORQUE + 3], out_f[F_FORCE:F_FORCE + 3])
    out_i[I_HAS_WRENCH] = with_wrench
    out_i[I_ELASTIC] = elastic

    if not (math.isfinite(condition) and finite_values(out_f[:F_RESIDUALS + 2 * n])):
        counts[DROP_NON_FINITE_OUTPUT] += 1
        return DROP_NON_FINITE_OUTPUT
    degraded = usable < n
    out_i[I_DEGRADED] = degraded
    out_i[I_FAULT_HELD] = note_fault(settings, state, faulty, stamp)
    if degraded:
        counts[EVENT_DEGRADED] += 1
    ints[S_HAS_WARM] = 1
    assign(floats[:8], pose)
    ints[S_HAS_PREVIOUS] = 1
    ints[S_PREVIOUS_STAMP] = stamp
    assign(floats[8:16], pose)
    assign(floats[16:52], flat_covariance)
    return PUBLISHED


ARENA_FLOATS = 1024
ARENA_PER_CABLE = 32
"""The scratch arena of one message holds ARENA_FLOATS + ARENA_PER_CABLE·n floats: its most
expensive path (an elastic estimate, its covariance and the twist) takes about 400 + 16n."""


@jit
def scratch_arrays(n, inv_l2):
    """Return the work arrays of :func:`estimate` for n cables, its arena last."""
    floats = np.empty(workspace_size(n) + 14 * n)
    at = workspace_size(n)
    ws = workspace(floats[:at], n, inv_l2)
    target, at = carve(floats, at, n)
    lengths, at = carve(floats, at, n)
    rates, at = carve(floats, at, n)
    tensions, at = carve(floats, at, n)
    u, at = carve(floats, at, 3 * n)
    lam, at = carve(floats, at, 6 * n)
    modelled, at = carve(floats, at, n)
    flags = np.empty(3 * n, dtype=np.bool_)
    return (ws, np.empty(n, dtype=np.int64), target, lengths, flags[:n], rates, tensions,
            u.reshape(n, 3), lam.reshape(n, 6), modelled, flags[n:2 * n], flags[2 * n:],
            np.empty(2, dtype=np.int64), np.arange(n),
            new_arena(ARENA_FLOATS + ARENA_PER_CABLE * n))


CDR_LAYOUT_CHANGED = -1
""":func:`estimate_message`'s status for a serialized JointState whose layout is not the one
given: nothing was estimated nor counted."""


@jit_noalloc
def write_messages(out_f, out_i, message_bytes, message_floats, table):
    """
    Write fk_node's outputs of a published estimate into their serialized messages.

    ``table`` rows (``M_*`` columns of :mod:`.messages`) are a PoseStamped, a TwistStamped, an
    Odometry and a WrenchStamped laid out in ``message_bytes`` (uint8), whose float64 values
    ``message_floats`` (a view of the same buffer) reaches. Every stamp is the estimate's;
    without a twist the Odometry's is zero (the TwistStamped is then not sent), without a
    wrench the WrenchStamped holds zeros (and is not sent). The table's ``M_SENT`` column
    tells which to send.
    """
    for row in range(4):
        write_stamp(message_bytes, table[row, M_STAMP], out_i[I_STAMP])
    at = table[:, M_VALUES]
    pose = message_floats[at[0]:at[0] + POSE_VALUES]
    twist = message_floats[at[1]:at[1] + TWIST_VALUES]
    odometry = message_floats[at[2]:at[2] + ODOMETRY_VALUES]
    wrench = message_floats[at[3]:at[3] + WRENCH_VALUES]
    table[0, M_SENT] = 1
    table[1, M_SENT] = out_i[I_HAS_TWIST]
    table[2, M_SENT] = 1
    table[3, M_SENT] = out_i[I_HAS_WRENCH]
    pose_values(out_f[F_POSITION:F_POSITION + 3], out_f[F_ORIENTATION:F_ORIENTATION + 4], pose)
    if out_i[I_HAS_TWIST]:
        twist_values(out_f[F_TWIST:F_TWIST + 6], twist)
    else:
        for k in range(TWIST_VALUES):
            twist[k] = 0.0
    odometry_values(pose, out_f[F_POSE_COVARIANCE:F_POSE_COVARIANCE + 36], twist,
                    out_f[F_TWIST_COVARIANCE:F_TWIST_COVARIANCE + 36], odometry)
    wrench_values(out_f[F_FORCE:F_FORCE + 3], out_f[F_TORQUE:F_TORQUE + 3], wrench)


@jit
def estimate_message(model_packed, solver_packed, settings_packed, state_floats, state_ints,
                     columns, name_count, duplicate, positions, velocities, efforts, stamp,
                     fallback_stamp, out_f, out_i, counts, raw, raw_layout, message_bytes,
                     message_floats, message_table):
    """
    Run :func:`estimate` on one message, from packed arrays (the per-message entry point).

    The packed arrays are those of :func:`cdpr_dq.kernel.cables.pack_model`,
    :func:`cdpr_dq.kernel.solver.pack_settings` and :func:`pack_settings`; each value array
    holds exactly its values.

    With a ``raw_layout`` (``J_*`` of :mod:`.messages`; empty for none), the serialized
    JointState ``raw`` (uint8, little-endian CDR) replaces ``positions``, ``velocities``,
    ``efforts`` and ``stamp`` when it has that layout; else the status is
    :data:`CDR_LAYOUT_CHANGED`. A published
    estimate is also written into the serialized outputs of ``message_table`` (no rows for
    none), by :func:`write_messages`.
    """
    if raw_layout.size:
        if not layout_matches(raw, raw_layout):
            return CDR_LAYOUT_CHANGED
        payload = np.empty((raw.size - 4) // 8)
        copy_payload(raw, payload.view(np.uint8))
        at = J_ARRAYS
        positions = payload[raw_layout[at]:raw_layout[at] + raw_layout[at + 1]]
        velocities = payload[raw_layout[at + 2]:raw_layout[at + 2] + raw_layout[at + 3]]
        efforts = payload[raw_layout[at + 4]:raw_layout[at + 4] + raw_layout[at + 5]]
        stamp = read_stamp(raw)
    model = model_from(model_packed)
    scratch = scratch_arrays(columns.size, model.inv_l2)
    status = estimate(
        model, solver_settings_from(solver_packed), settings_from(settings_packed), columns,
        name_count, duplicate, positions, positions.size, velocities, velocities.size, efforts,
        efforts.size, stamp, fallback_stamp, EstimatorState(state_floats, state_ints), scratch,
        out_f, out_i, counts)
    if status == PUBLISHED and message_table.shape[0]:
        write_messages(out_f, out_i, message_bytes, message_floats, message_table)
    return status


@jit
def estimate_stream(model_packed, solver_packed, settings_packed, state_floats, state_ints,
                    layouts, name_counts, duplicates, layout_of, positions, position_counts,
                    velocities, velocity_counts, efforts, effort_counts, stamps,
                    fallback_stamps, out_f, out_i, status, counts):
    """
    Run :func:`estimate` over N messages in order, carrying the state from one to the next.

    Message k has the layout ``layout_of[k]``: a row of ``layouts`` (L, n) (the column of
    each robot cable, −1 absent), with its ``name_counts`` and ``duplicates`` flags. Value
    arrays are (N, K) with the per-message counts (N,); outputs (N, F_WIDTH + n) and
    (N, I_WIDTH + n), statuses (N,). The state arrays are updated in place.
    """
    model = model_from(model_packed)
    solver_settings = solver_settings_from(solver_packed)
    settings = settings_from(settings_packed)
    state = EstimatorState(state_floats, state_ints)
    scratch = scratch_arrays(layouts.shape[1], model.inv_l2)
    for k in range(stamps.size):
        layout = layout_of[k]
        status[k] = estimate(
            model, solver_settings, settings, layouts[layout], name_counts[layout],
            duplicates[layout], positions[k], position_counts[k], velocities[k],
            velocity_counts[k], efforts[k], effort_counts[k], stamps[k], fallback_stamps[k],
            state, scratch, out_f[k], out_i[k], counts)


@jit
def reset_state(settings_packed, state_floats, state_ints):
    """Reset the estimator state (see :func:`reset`) from packed settings."""
    reset(settings_from(settings_packed), EstimatorState(state_floats, state_ints))
