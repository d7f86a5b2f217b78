"""
Kernel loops over rows of poses, behind the broadcasting API of CableRobot and FK results.

Every function takes the packed robot of :func:`cdpr_dq.kernel.cables.pack_model` and N
poses (N, 8) (unit dual quaternions, eq. 21) and writes N rows of results, computed by the
same cable functions the solver uses.
"""

import math

import numpy as np

from . import cables as cable_model
from .cables import ATTACH
from .dq import rotation_matrix, translation
from .jit import jit, jit_noalloc
from .linalg import ldl, ldl_inverse, mirror_upper, runtime, symmetric_eigenvalues


@jit_noalloc
def pose_rotation_translation(pose, rot, t):
    """Write R and t of a unit pose η = Q + ½εtQ (eq. 21)."""
    rotation_matrix(pose[:4], rot)
    translation(pose, t)


# The per-row work of the entry points below runs in jit_noalloc helpers, because what it
# calls is inlined (jit_inline_noalloc: see there why not into an entry point).
@jit_noalloc
def directions(model, cables, pose, rot, t, u, lengths):
    """Write R, t, the platform-frame directions ũ_i and the geometric lengths L_i of a pose."""
    pose_rotation_translation(pose, rot, t)
    cable_model.cable_directions(model, cables, rot, t, u, lengths)


@jit_noalloc
def jacobian_at(model, cables, pose, rot, t, u, lengths, lam):
    """Write :func:`directions` and Λ (eq. 66) of ``cables`` at a pose into ``lam``."""
    directions(model, cables, pose, rot, t, u, lengths)
    cable_model.jacobian(model, cables, u, lam)


@jit
def _scratch(n):
    return np.empty((3, 3)), np.empty(3), np.empty((n, 3)), np.empty(n), np.arange(n)


@jit
def lengths_rows(packed, poses, out):
    """Write the modelled cable lengths ℓ_i = L_i(η) + offset_i (N, n), m (§10)."""
    model = cable_model.model_from(packed)
    rot, t, u, lengths, everything = _scratch(out.shape[1])
    for row in range(poses.shape[0]):
        directions(model, everything, poses[row], rot, t, u, lengths)
        for i in range(out.shape[1]):
            out[row, i] = lengths[i] + model.cables[i, cable_model.OFFSET]


@jit
def winch_readings_rows(packed, poses, tensions, out):
    """Write the winch readings (N, n) that span each pose's lengths under ``tensions``."""
    model = cable_model.model_from(packed)
    rot, t, u, lengths, everything = _scratch(out.shape[1])
    for row in range(poses.shape[0]):
        directions(model, everything, poses[row], rot, t, u, lengths)
        for i in range(out.shape[1]):
            out[row, i] = cable_model.winch_reading(
                model, i, lengths[i] + model.cables[i, cable_model.OFFSET], tensions[row, i])


@jit
def stretched_lengths_rows(packed, readings, tensions, has_tensions, out):
    """
    Write the lengths (N, n) that winch readings (N, n) measure, m: s_i q_i (1 + T_i/EA_i).

    The estimator's (:func:`cdpr_dq.kernel.cables.stretched_length`), stretched by
    ``tensions`` (N, n) when ``has_tensions``.
    """
    model = cable_model.model_from(packed)
    for row in range(readings.shape[0]):
        for i in range(out.shape[1]):
            out[row, i] = cable_model.stretched_length(model, i, readings[row, i],
                                                       tensions[row, i], has_tensions)


@jit
def winch_rates_rows(packed, poses, rates, tensions, out):
    """Write the rates of the winch readings (N, n) of length rates under ``tensions``."""
    model = cable_model.model_from(packed)
    for row in range(poses.shape[0]):
        for i in range(out.shape[1]):
            out[row, i] = cable_model.winch_reading(model, i, rates[row, i], tensions[row, i])


@jit
def unit_vectors_rows(packed, poses, out):
    """
    Write the world-frame unit vectors −R ũ_i (N, n, 3) along which each cable pulls.

    From the attachment point towards where the straight segment leaves the frame.
    """
    model = cable_model.model_from(packed)
    rot, t, u, lengths, everything = _scratch(out.shape[1])
    for row in range(poses.shape[0]):
        directions(model, everything, poses[row], rot, t, u, lengths)
        for i in range(out.shape[1]):
            for r in range(3):
                out[row, i, r] = -(rot[r, 0] * u[i, 0] + rot[r, 1] * u[i, 1]
                                   + rot[r, 2] * u[i, 2])


@jit
def exit_points_rows(packed, poses, out):
    """Write where each cable's straight segment leaves the frame (N, n, 3), world frame, m."""
    model = cable_model.model_from(packed)
    rot, t, _, _, _ = _scratch(out.shape[1])
    for row in range(poses.shape[0]):
        pose_rotation_translation(poses[row], rot, t)
        for i in range(out.shape[1]):
            out[row, i, 0], out[row, i, 1], out[row, i, 2] = cable_model.exit_point(
                model, i, rot, t)


@jit
def jacobian_rows(packed, poses, out):
    """Write Λ (N, n, 6) of eq. 66: Λθ = L_θ ℓ, so ℓ̇ = Λφ (eq. 67)."""
    model = cable_model.model_from(packed)
    rot, t, u, lengths, everything = _scratch(out.shape[1])
    for row in range(poses.shape[0]):
        jacobian_at(model, everything, poses[row], rot, t, u, lengths, out[row])


@jit
def length_hessians_rows(packed, poses, out):
    """Write ½(L_j L_k ℓ_i + L_k L_j ℓ_i) (N, n, 6, 6), eq. 75 for each cable length."""
    model = cable_model.model_from(packed)
    n = out.shape[1]
    rot, t, u, lengths, everything = _scratch(n)
    curvature = np.empty((3, 3))
    for row in range(poses.shape[0]):
        length_hessians_at(model, everything, poses[row], rot, t, u, lengths, curvature,
                           out[row])


@jit_noalloc
def length_hessians_at(model, cables, pose, rot, t, u, lengths, curvature, out):
    """Write eq. 75 of ``cables`` at a pose into ``out`` (m, 6, 6); ``curvature`` is scratch."""
    directions(model, cables, pose, rot, t, u, lengths)
    for k in range(cables.size):
        i = cables[k]
        out[k] = 0.0
        cable_model.cable_curvature(model, i, rot, t, u[k], lengths[k], curvature)
        cable_model.length_hessian(model.cables[i, ATTACH:ATTACH + 3], u[k], curvature, 1.0,
                                   out[k])
        mirror_upper(out[k])


@jit
def loss_rows(packed, poses, measured, loss, gradient, hessian, want):
    """
    Write b = ½|L(η) − ℓ|² (eq. 77), δ = Λᵀr (eq. 80) and H of eq. 81 per row.

    ``want`` is 0 for the loss only, 1 with the gradient, 2 with the Hessian too.
    """
    model = cable_model.model_from(packed)
    n = measured.shape[1]
    rot, t, u, lengths, everything = _scratch(n)
    residual = np.empty(n)
    target = np.empty(n)
    weights = np.ones(n)
    lam = np.empty((n, 6))
    curvature = np.empty((3, 3))
    for row in range(poses.shape[0]):
        for i in range(n):
            target[i] = measured[row, i] - model.cables[i, cable_model.OFFSET]
        loss[row] = loss_at(model, everything, poses[row], target, weights, want, rot, t, u,
                            lengths, residual, lam, curvature, gradient[row], hessian[row])


@jit_noalloc
def loss_at(model, cables, pose, target, weights, want, rot, t, u, lengths, residual, lam,
            curvature, gradient, hessian):
    """Return b at a pose and write δ (``want`` > 0) and H (``want`` > 1), as loss_rows."""
    pose_rotation_translation(pose, rot, t)
    loss = cable_model.evaluate(model, cables, target, weights, rot, t, u, lengths, residual)
    if want > 0:
        cable_model.loss_gradient(model, cables, weights, u, residual, lam, gradient)
    if want > 1:
        cable_model.loss_hessian(model, cables, weights, rot, t, u, lengths, residual, lam,
                                 runtime(True), hessian, curvature)
    return loss


@jit
def wrench_rows(packed, poses, tensions, out):
    """Write the wrench τ = Λᵀf, f = −tensions (eq. 68-69), of cable tensions (N, 6)."""
    model = cable_model.model_from(packed)
    n = tensions.shape[1]
    rot, t, u, lengths, everything = _scratch(n)
    lam = np.empty((n, 6))
    for row in range(poses.shape[0]):
        jacobian_at(model, everything, poses[row], rot, t, u, lengths, lam)
        cable_model.cable_wrench(lam, tensions[row], out[row])


@jit
def gram_rows(packed, poses, masks, out):
    """Write ΛᵀΛ (N, 6, 6) over the cables of each row's mask, at each pose."""
    model = cable_model.model_from(packed)
    n = masks.shape[1]
    rot, t, u, lengths, _ = _scratch(n)
    lam = np.empty((n, 6))
    cables = np.empty(n, dtype=np.int64)
    for row in range(poses.shape[0]):
        m = 0
        for i in range(n):
            if masks[row, i]:
                cables[m] = i
                m += 1
        jacobian_at(model, cables[:m], poses[row], rot, t, u, lengths, lam)
        cable_model.gram(lam, m, out[row])


@jit
def inverse_rows(matrices, out):
    """Write the inverses of symmetric positive definite 6×6 rows; NaN where not definite."""
    factor = np.empty((6, 6))
    no_shift = np.zeros(6)
    for row in range(matrices.shape[0]):
        if ldl(matrices[row], no_shift, factor):
            ldl_inverse(factor, out[row])
        else:
            out[row] = np.nan


@jit
def condition_rows(grams, out):
    """Write cond Λ = (λ_max / λ_min)^½ of rows of ΛᵀΛ (6×6); inf where singular."""
    values = np.empty(6)
    work = np.empty((7, 6))
    for row in range(grams.shape[0]):
        symmetric_eigenvalues(grams[row], values, work)
        out[row] = math.sqrt(values[5] / values[0]) if values[0] > 0.0 else math.inf
