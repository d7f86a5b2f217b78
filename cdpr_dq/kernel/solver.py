"""
Forward kinematics: the safeguarded Newton-Raphson of §12 on unit dual quaternions.

Given measured cable lengths ℓ, minimize b(η) = ½|L(η) − ℓ|² (eq. 77) over unit poses with the
retraction θ ↦ η normalize(1 + θ) (eq. 79): δ = Λᵀr (eq. 80), H of eq. 81, and the step
θ = −H⁻¹δ, η ← η normalize(1 + θ) (eq. 82), in the basis (i, j, k, εi, εj, εk). The pose is
carried as (Q, t); the loop stops when ‖η_{k+1} − η_k‖ (eq. 11) is below the tolerance.

Safeguards (see :class:`cdpr_dq.estimation.fk.ForwardKinematics` for the reasons):

* far from a solution (RMS residual above ``far_residual`` and the last accepted step larger
  than ``NEAR_STEP``) H is its Gauss-Newton part ΛᵀΛ;
* where H is not positive definite or a step does not lower the loss, the step is damped,
  θ = −(H + μD)⁻¹δ with D = diag(1, 1, 1, l⁻², l⁻², l⁻²), μ growing ×8 until the loss falls
  and shrinking ×8 after each success;
* a step's size is at most ``max_step``; the position stays inside the workspace bounds,
  a step that would leave them holding each coordinate it leaves at the bound to first order
  (a projected Newton / Levenberg-Marquardt step); a solve that stops held on a bound is not
  converged, and a warm start that ends so is retried once from ``INWARD`` inside;
* after an undamped full Newton step, the next step is first tried with the previous
  Hessian's factor and the new gradient: below the tolerance, it is the last step;
* a cold start estimates the position from the intersection of the boxes
  |x − a_i| <= ℓ_i + |b_i| and tries several orientations, keeping the converged solution
  with the smallest residual.
"""

import math
from typing import NamedTuple

import numpy as np
from numba import prange

from . import cables as cable_model
from .cables import ANCHOR, ATTACH, LOWER, OFFSET, UPPER, model_from
from .dq import (from_quaternion_translation, retract, rotation_matrix, step_size,
                 translation_of_parts)
from .jit import jit, jit_inline, jit_inline_noalloc, jit_noalloc, jit_parallel
from .linalg import assign, ldl, ldl_solve, runtime

MU_UP = 8.0
MU_DOWN = 1.0 / 8.0
MU_START = 1e-4
"""First damping, relative to the largest scaled diagonal entry of H."""
NEAR_STEP = 0.01
"""Gauss-Newton far from a solution ends once an accepted step is smaller than this (size,
eq. 11): at a minimum with a large residual (stretched cables) it would converge slowly."""
CHECK_RATIO = 100.0
"""The last-step check follows steps s with s² below this many tolerances (quadratic
convergence makes the next step ~ s²)."""
NOT_WORSE = 1.0 + 1e-9
"""A step "lowers the loss" unless it raises it by more than rounding: next to a noisy minimum
the loss cannot resolve the changes of steps near the tolerance."""
INWARD = 0.05
"""A warm start that stalls on a workspace bound is retried this fraction of the workspace
extent inside every bound."""
ON_BOUND = 1e-6
"""Distance (m) from a bound within which a position counts as held on it."""


class SolverSettings(NamedTuple):
    """
    Settings of one solver (see :class:`cdpr_dq.estimation.fk.ForwardKinematics`).

    ``start_quaternions`` (k, 4) are the orientations a cold start tries, in order.
    """

    tolerance: float
    max_iterations: int
    max_step: float
    far_residual: float
    residual_limit: float
    fallback: bool
    start_quaternions: np.ndarray


def pack_settings(tolerance, max_iterations, max_step, far_residual, residual_limit, fallback,
                  start_quaternions) -> np.ndarray:
    """Return solver settings as one float array (layout: the fields in order, then (k, 4))."""
    quaternions = np.asarray(start_quaternions, dtype=float).reshape(-1, 4)
    return np.concatenate([[tolerance, max_iterations, max_step, far_residual, residual_limit,
                            1.0 if fallback else 0.0, len(quaternions)],
                           quaternions.ravel()])


@jit
def settings_from(packed):
    """Return the :class:`SolverSettings` of :func:`pack_settings`'s array."""
    k = int(packed[6])
    return SolverSettings(packed[0], int(packed[1]), packed[2], packed[3], packed[4],
                          packed[5] != 0.0, packed[7:7 + 4 * k].reshape(k, 4))


class Workspace(NamedTuple):
    """Scratch arrays of one solve over at most n cables, allocated once per solve."""

    q: np.ndarray
    t: np.ndarray
    rot: np.ndarray
    u: np.ndarray
    lengths: np.ndarray
    residual: np.ndarray
    q_c: np.ndarray
    t_c: np.ndarray
    rot_c: np.ndarray
    u_c: np.ndarray
    lengths_c: np.ndarray
    residual_c: np.ndarray
    lam: np.ndarray
    grad: np.ndarray
    hess: np.ndarray
    factor: np.ndarray
    step: np.ndarray
    shift: np.ndarray
    metric: np.ndarray
    best_q: np.ndarray
    best_t: np.ndarray
    start_q: np.ndarray
    start_t: np.ndarray
    weights: np.ndarray
    scaled: np.ndarray
    curvature: np.ndarray
    bound_axis: np.ndarray
    bound_aim: np.ndarray
    bound_gap: np.ndarray
    bound_zero: np.ndarray
    bound_step: np.ndarray
    bound_rows: np.ndarray
    bound_solved: np.ndarray
    bound_system: np.ndarray
    bound_factor: np.ndarray


@jit
def workspace_size(n):
    """Return the floats a :class:`Workspace` for n cables takes (see :func:`workspace`)."""
    return 229 + 17 * n


@jit_inline
def carve(buffer, start, size):
    """Return the view ``buffer[start:start + size]`` and the index after it."""
    return buffer[start:start + size], start + size


@jit
def workspace(buffer, n, inv_l2):
    """
    Return a :class:`Workspace` for up to n cables, as views of ``buffer``.

    ``buffer`` holds :func:`workspace_size` floats; the metric diag(1, 1, 1, l⁻² ×3) is set.
    """
    at = 0
    q, at = carve(buffer, at, 4)
    t, at = carve(buffer, at, 3)
    rot, at = carve(buffer, at, 9)
    u, at = carve(buffer, at, 3 * n)
    lengths, at = carve(buffer, at, n)
    residual, at = carve(buffer, at, n)
    q_c, at = carve(buffer, at, 4)
    t_c, at = carve(buffer, at, 3)
    rot_c, at = carve(buffer, at, 9)
    u_c, at = carve(buffer, at, 3 * n)
    lengths_c, at = carve(buffer, at, n)
    residual_c, at = carve(buffer, at, n)
    lam, at = carve(buffer, at, 6 * n)
    grad, at = carve(buffer, at, 6)
    hess, at = carve(buffer, at, 36)
    factor, at = carve(buffer, at, 36)
    step, at = carve(buffer, at, 6)
    shift, at = carve(buffer, at, 6)
    metric, at = carve(buffer, at, 6)
    best_q, at = carve(buffer, at, 4)
    best_t, at = carve(buffer, at, 3)
    start_q, at = carve(buffer, at, 4)
    start_t, at = carve(buffer, at, 3)
    weights, at = carve(buffer, at, n)
    scaled, at = carve(buffer, at, 6)
    curvature, at = carve(buffer, at, 9)
    bound_axis, at = carve(buffer, at, 3)
    bound_aim, at = carve(buffer, at, 3)
    bound_gap, at = carve(buffer, at, 3)
    bound_zero, at = carve(buffer, at, 3)
    bound_step, at = carve(buffer, at, 6)
    bound_rows, at = carve(buffer, at, 18)
    bound_solved, at = carve(buffer, at, 18)
    bound_system, at = carve(buffer, at, 9)
    bound_factor, at = carve(buffer, at, 9)
    weights[:] = 1.0
    bound_zero[:] = 0.0
    metric[:3] = 1.0
    metric[3:] = inv_l2
    return Workspace(q, t, rot.reshape(3, 3), u.reshape(n, 3), lengths, residual, q_c, t_c,
                     rot_c.reshape(3, 3), u_c.reshape(n, 3), lengths_c, residual_c,
                     lam.reshape(n, 6), grad, hess.reshape(6, 6), factor.reshape(6, 6), step,
                     shift, metric, best_q, best_t, start_q, start_t, weights, scaled,
                     curvature.reshape(3, 3), bound_axis, bound_aim, bound_gap, bound_zero,
                     bound_step, bound_rows.reshape(3, 6), bound_solved.reshape(3, 6),
                     bound_system.reshape(3, 3), bound_factor.reshape(3, 3))


@jit_noalloc
def outside(model, t):
    """Return whether the position t leaves the workspace bounds."""
    if not model.bounded:
        return False
    w = model.header
    for j in range(3):
        if t[j] < w[LOWER + j] or t[j] > w[UPPER + j]:
            return True
    return False


@jit_noalloc
def clip(model, t, margin):
    """Clip t in place to the bounds shrunk by ``margin`` × their extent on every side."""
    if not model.bounded:
        return
    w = model.header
    for j in range(3):
        inset = margin * (w[UPPER + j] - w[LOWER + j])
        t[j] = min(max(t[j], w[LOWER + j] + inset), w[UPPER + j] - inset)


@jit_noalloc
def on_bound(model, t):
    """Return whether t is within ``ON_BOUND`` of a workspace bound."""
    if not model.bounded:
        return False
    w = model.header
    for j in range(3):
        if t[j] - w[LOWER + j] < ON_BOUND or w[UPPER + j] - t[j] < ON_BOUND:
            return True
    return False


@jit_noalloc
def first_damping(hess, metric):
    """Return the first damping μ: ``MU_START`` times the largest |H_jj| / D_jj."""
    largest = 1e-300
    for j in range(6):
        largest = max(largest, abs(hess[j, j]) / metric[j])
    return MU_START * largest


@jit_noalloc
def bounded_step(model, factor, theta, q, t, rot, max_step2, inv_l2, q_out, t_out, ws):
    """
    Write (Q, t) after the step of the quadratic model with the bounds that θ leaves.

    ``theta`` = −(H + μD)⁻¹δ is the unconstrained step and ``factor`` the L D Lᵀ factor of
    H + μD (:func:`~cdpr_dq.kernel.linalg.ldl`). For each coordinate j it leaves the bounds
    at, the world-frame translation change Δt_j ≈ 2 R_j·β (first order in θ = α + εβ) is
    held to s_j = bound_j − t_j: the minimizer of ½θᵀ(H + μD)θ + δᵀθ under Cᵀθ = s is
    θ − W(CᵀW)⁻¹(Cᵀθ − s), W = (H + μD)⁻¹C. Clipping the unconstrained step instead stalls
    on the bound while the loss still falls along it. The scratch arrays are the ``bound_*``
    ones of the :class:`Workspace` ``ws``.
    """
    w = model.header
    held = 0  # bit j set: coordinate j is held
    # Row col of c and wc is column col of C and of W, axis[col] the coordinate it holds.
    axis, aim, gap = ws.bound_axis, ws.bound_aim, ws.bound_gap
    c, wc = ws.bound_rows, ws.bound_solved
    count = 0
    step = ws.bound_step
    assign(step, theta)
    for _ in range(4):  # at most one pass per coordinate, then the last retraction
        retract(q, t, rot, step, q_out, t_out)
        added = False
        for j in range(3):
            if held & (1 << j):
                continue
            if t_out[j] > w[UPPER + j]:
                aim[count] = w[UPPER + j] - t[j]
            elif t_out[j] < w[LOWER + j]:
                aim[count] = w[LOWER + j] - t[j]
            else:
                continue
            held |= 1 << j
            axis[count] = j
            count += 1
            added = True
        if not added:
            break
        for col in range(count):
            j = int(axis[col])
            for r in range(3):
                c[col, r] = 0.0
                c[col, 3 + r] = 2.0 * rot[j, r]
            ldl_solve(factor, c[col], wc[col])
        system = ws.bound_system[:count, :count]
        for r in range(count):
            v = -aim[r]
            for s in range(6):
                v += c[r, s] * theta[s]
            gap[r] = v
            for col in range(count):
                e = 0.0
                for s in range(6):
                    e += c[r, s] * wc[col, s]
                system[r, col] = e
        system_factor = ws.bound_factor[:count, :count]
        ldl(system, ws.bound_zero[:count], system_factor)
        ldl_solve(system_factor, gap[:count], gap[:count])
        size2 = 0.0
        for s in range(6):
            v = theta[s]
            for col in range(count):
                v -= wc[col, s] * gap[col]
            step[s] = v
            size2 += v * v * (1.0 if s < 3 else inv_l2)
        if size2 > max_step2:
            scale = math.sqrt(max_step2 / size2)
            for s in range(6):
                step[s] *= scale
    for j in range(3):
        t_out[j] = min(max(t_out[j], w[LOWER + j]), w[UPPER + j])


@jit_noalloc
def lowered(loss_c, loss):
    """Return whether ``loss_c`` is below ``loss`` beyond rounding (see NOT_WORSE)."""
    return loss_c < (loss * NOT_WORSE if loss >= 0.0 else loss / NOT_WORSE)


@jit_inline_noalloc
def energy(model, cables, target, weights, elastic, rot, t, u, lengths, residual):
    """
    Return the loss of :func:`local`: b (eq. 77), or with ``elastic`` the potential energy.

    The energy is ½ Σ w_i r_i² with w_i = EA_i/ℓ₀_i (the cables as linear springs) plus
    the platform's weight's potential (:func:`cdpr_dq.kernel.cables.gravity_potential`).
    """
    loss = cable_model.evaluate(model, cables, target, weights, rot, t, u, lengths, residual)
    if elastic:
        loss += cable_model.gravity_potential(model, rot, t)
    return loss


@jit_noalloc
def local(model, settings, cables, target, weights, elastic, q_start, t_start, ws):
    """
    Run the safeguarded Newton iteration from (Q, t); return (converged, loss, iterations).

    The final pose is left in ``ws.q`` and ``ws.t``; ``target`` is the measured lengths
    minus the offsets of ``cables``, ``weights`` the w_i of the loss (ones for eq. 77). The
    loss is that of the last evaluated iterate. With ``elastic`` the loss is the potential
    energy of :func:`energy` and H is always full: minimizing it is the elasto-geometric
    forward kinematics, the gradient being the unbalanced wrench Λᵀ t − τ_g.
    """
    m = cables.size
    inv_l2 = model.inv_l2
    tol = settings.tolerance
    max_step2 = settings.max_step * settings.max_step
    far_loss = 0.5 * m * settings.far_residual * settings.far_residual
    settle = CHECK_RATIO * tol
    q, t, rot, u, lengths, residual = ws.q, ws.t, ws.rot, ws.u, ws.lengths, ws.residual
    q_c, t_c, rot_c = ws.q_c, ws.t_c, ws.rot_c
    scaled = ws.scaled
    u_c, lengths_c, residual_c = ws.u_c, ws.lengths_c, ws.residual_c
    lam, grad, hess, factor = ws.lam, ws.grad, ws.hess, ws.factor
    step, shift, metric = ws.step, ws.shift, ws.metric
    assign(q, q_start)
    assign(t, t_start)
    clip(model, t, 0.0)
    rotation_matrix(q, rot)
    loss = energy(model, cables, target, weights, elastic, rot, t, u, lengths, residual)
    mu = 0.0
    mu_start = 0.0
    fresh = True
    converged = False
    iterations = 0
    moved = math.inf
    full = False
    settled = False
    swapped = False
    while iterations < settings.max_iterations:
        iterations += 1
        if fresh:
            cable_model.loss_gradient(model, cables, weights, u, residual, lam, grad)
            if elastic:
                cable_model.add_gravity_gradient(model, rot, grad)
            if settled:
                # After an undamped full Newton step the Hessian has moved by O(step): the
                # step with its factor and the new gradient is the Newton step to relative
                # O(step). Below the tolerance, that is the last step: take it, done.
                ldl_solve(factor, grad, step)
                for j in range(6):
                    step[j] = -step[j]
                retract(q, t, rot, step, q_c, t_c)
                if not outside(model, t_c) and step_size(q, t, q_c, t_c, inv_l2) < tol:
                    assign(q, q_c)
                    assign(t, t_c)
                    converged = True
                    break
            full = elastic or not (loss > far_loss and moved > NEAR_STEP)
            cable_model.loss_hessian(model, cables, weights, rot, t, u, lengths, residual, lam,
                                     full, hess, ws.curvature)
            if elastic:
                cable_model.add_gravity_hessian(model, rot, hess)
            fresh = False
        for j in range(6):
            shift[j] = mu * metric[j]
        while not ldl(hess, shift, factor) and mu < math.inf:
            if mu_start == 0.0:
                mu_start = first_damping(hess, metric)
            mu = max(mu * MU_UP, mu_start)
            for j in range(6):
                shift[j] = mu * metric[j]
        if not mu < math.inf:
            # H holds NaN or infinities (a start 1e300 m away): no damping makes a step.
            break
        ldl_solve(factor, grad, step)
        size2 = 0.0
        for j in range(6):
            size2 += step[j] * step[j] * (1.0 if j < 3 else inv_l2)
        scale = -1.0 if size2 <= max_step2 else -math.sqrt(max_step2 / size2)
        for j in range(6):
            step[j] = -step[j]
        newton = full and mu == 0.0 and scale == -1.0
        pressed = False
        if scale == -1.0:
            retract(q, t, rot, step, q_c, t_c)
        else:
            for j in range(6):
                scaled[j] = -scale * step[j]
            retract(q, t, rot, scaled, q_c, t_c)
        if outside(model, t_c):
            pressed = True
            newton = False
            bounded_step(model, factor, step, q, t, rot, max_step2, inv_l2, q_c, t_c, ws)
        if step_size(q, t, q_c, t_c, inv_l2) < tol:
            # Held on a bound, the loss still falls outward: a minimum outside the
            # workspace (for CoGiRo, toward the mirror image), not a solution.
            assign(q, q_c)
            assign(t, t_c)
            converged = not pressed
            break
        rotation_matrix(q_c, rot_c)
        loss_c = energy(model, cables, target, weights, elastic, rot_c, t_c, u_c, lengths_c,
                        residual_c)
        if lowered(loss_c, loss):
            q, q_c = q_c, q
            t, t_c = t_c, t
            rot, rot_c = rot_c, rot
            u, u_c = u_c, u
            lengths, lengths_c = lengths_c, lengths
            residual, residual_c = residual_c, residual
            swapped = not swapped
            loss = loss_c
            fresh = True
            moved = abs(scale) * math.sqrt(size2)
            mu = 0.0 if mu <= mu_start else mu * MU_DOWN
            settled = newton and moved * moved < settle
        else:
            if mu_start == 0.0:
                mu_start = first_damping(hess, metric)
            mu = max(mu * MU_UP, mu_start)
            settled = False
    if swapped:
        assign(ws.q, q)
        assign(ws.t, t)
    # Lengths of 1e154 m and more square to an infinite loss whose steps still end below
    # the tolerance: no fit was measured, so nothing converged.
    return converged and math.isfinite(loss), loss, iterations


@jit_noalloc
def better(converged_a, loss_a, converged_b, loss_b):
    """
    Return whether outcome a beats b: converged first, then the smaller loss.

    Losses within rounding (``NOT_WORSE``) tie and keep b, the earlier: several cold-start
    orientations reach the same minimum (also as −η), and every caller must pick alike.
    """
    if converged_a != converged_b:
        return converged_a
    return loss_a * NOT_WORSE < loss_b


@jit_noalloc
def good(converged, loss, m, limit):
    """Return whether an outcome converged with an RMS residual of at most ``limit``."""
    return converged and 2.0 * loss <= m * limit * limit


@jit_noalloc
def box_center(model, cables, target, out):
    """
    Write the centre of the intersection of the boxes |x − a_i| <= ℓ_i − offset_i + |b_i|.

    Per axis, clipped to the workspace; where the boxes do not intersect, the midpoint of the
    tightest bounds all the same. ``target`` holds ℓ_i − offset_i.
    """
    c = model.cables
    for j in range(3):
        low = -math.inf
        high = math.inf
        for k in range(cables.size):
            i = cables[k]
            radius = target[k] + math.sqrt(c[i, ATTACH] ** 2 + c[i, ATTACH + 1] ** 2
                                           + c[i, ATTACH + 2] ** 2)
            low = max(low, c[i, ANCHOR + j] - radius)
            high = min(high, c[i, ANCHOR + j] + radius)
        out[j] = 0.5 * (low + high)
    clip(model, out, 0.0)


@jit_noalloc
def used_cables(mask, lengths, out):
    """Write the indices of the cables with ``mask`` set and a finite length; return m."""
    m = 0
    for i in range(lengths.size):
        if mask[i] and math.isfinite(lengths[i]):
            out[m] = i
            m += 1
    return m


@jit_noalloc
def targets(model, mask, lengths, cables, target):
    """Write the used cables (:func:`used_cables`) and their ℓ_i − o_i; return m."""
    m = used_cables(mask, lengths, cables)
    for k in range(m):
        target[k] = lengths[cables[k]] - model.cables[cables[k], OFFSET]
    return m


@jit_noalloc
def rotation_norm(eta):
    """
    Return |Q| of the rotation part of ``eta`` (its first four components), 0 for Q = 0.

    Scaled by the largest component first: components of 1e155 and more square to infinity
    (then Q/|Q| was zero).
    """
    largest = max(abs(eta[0]), abs(eta[1]), abs(eta[2]), abs(eta[3]))
    if largest == 0.0:
        return 0.0
    return largest * math.sqrt((eta[0] / largest) ** 2 + (eta[1] / largest) ** 2
                               + (eta[2] / largest) ** 2 + (eta[3] / largest) ** 2)


@jit_noalloc
def start_pose(initial, q, t):
    """Write Q/|Q| and t = 2 B Q̄ (with Q normalized) of a start pose (eq. 21)."""
    scale = 1.0 / rotation_norm(initial)
    for j in range(4):
        q[j] = initial[j] * scale
    t[0], t[1], t[2] = translation_of_parts(q, initial[4:])


@jit_inline_noalloc
def solve(model, settings, lengths, mask, has_initial, initial, limit, ws, cables, target):
    """
    Solve one measurement; return (converged, loss, iterations, cold, m), the pose in ws.q, ws.t.

    ``mask`` and finiteness choose the cables (their indices go to ``cables``, m of them;
    m < 6 solves nothing), ``target`` receives their lengths minus the offsets.

    From ``initial`` (when ``has_initial``) a warm start runs :func:`local`; if that ends held
    on a workspace bound (not converged), it started in the basin of a minimum outside the
    workspace, and one retry starts from the same orientation ``INWARD`` inside every bound.
    With ``settings.fallback``, a warm start that fails or converges above ``limit`` RMS is
    followed by a cold start, kept if better. The cold start tries each start orientation
    from the box centre (:func:`box_center`), keeps the best and stops at the first good one.
    ``cold`` says whether a cold start ran.
    """
    m = targets(model, mask, lengths, cables, target)
    if m < 6:
        return False, math.inf, 0, False, m
    used = cables[:m]
    goal = target[:m]
    best_q, best_t, start_q, start_t = ws.best_q, ws.best_t, ws.start_q, ws.start_t
    rigid = runtime(False)
    converged, loss, iterations = False, math.inf, 0
    if has_initial:
        start_pose(initial, start_q, start_t)
        converged, loss, iterations = local(model, settings, used, goal, ws.weights, rigid,
                                            start_q, start_t, ws)
        if not converged and model.bounded and on_bound(model, ws.t):
            assign(best_q, ws.q)
            assign(best_t, ws.t)
            clip(model, start_t, INWARD)
            retry = local(model, settings, used, goal, ws.weights, rigid, start_q, start_t, ws)
            if better(retry[0], retry[1], converged, loss):
                converged, loss, iterations = retry
            else:
                assign(ws.q, best_q)
                assign(ws.t, best_t)
        if not settings.fallback or good(converged, loss, m, limit):
            return converged, loss, iterations, False, m
    # The cold start; a warm outcome (in ws) is kept unless beaten.
    assign(best_q, ws.q)
    assign(best_t, ws.t)
    box_center(model, used, goal, start_t)
    starts = settings.start_quaternions
    for s in range(starts.shape[0]):
        outcome = local(model, settings, used, goal, ws.weights, rigid, starts[s], start_t, ws)
        if (s == 0 and not has_initial) or better(outcome[0], outcome[1], converged, loss):
            converged, loss, iterations = outcome
            assign(best_q, ws.q)
            assign(best_t, ws.t)
        if good(converged, loss, m, limit):
            break
    assign(ws.q, best_q)
    assign(ws.t, best_t)
    return converged, loss, iterations, True, m


@jit_noalloc
def solve_from(model, settings, lengths, mask, q, t, ws, cables, target):
    """
    Run :func:`local` on the masked cables from (q, t); return (converged, loss, iterations, m).

    One warm solve and nothing else (no retry inside the bounds, no cold start): the solves
    of fault isolation, which start from a pose that fits all but the faulty cables.
    """
    m = targets(model, mask, lengths, cables, target)
    assign(ws.start_q, q)
    assign(ws.start_t, t)
    converged, loss, iterations = local(model, settings, cables[:m], target[:m], ws.weights,
                                        runtime(False), ws.start_q, ws.start_t, ws)
    return converged, loss, iterations, m


START_OK = 0
START_NOT_FINITE = 1
START_ZERO_ROTATION = 2
MIN_ROTATION_NORM = 1e-6
"""A start pose whose rotation quaternion is shorter than this has no usable orientation."""


@jit_noalloc
def start_status(initial):
    """
    Return ``START_OK`` for a usable start pose (8,), else why not.

    ``START_NOT_FINITE`` for a non-finite component, ``START_ZERO_ROTATION`` when
    |Q| < ``MIN_ROTATION_NORM`` (:func:`rotation_norm`).
    """
    for j in range(8):
        if not math.isfinite(initial[j]):
            return START_NOT_FINITE
    return START_OK if rotation_norm(initial) >= MIN_ROTATION_NORM else START_ZERO_ROTATION


@jit_noalloc
def first_bad_start(initials):
    """Return (row, status) of the first unusable start pose of (N, 8), or (−1, START_OK)."""
    for row in range(initials.shape[0]):
        status = start_status(initials[row])
        if status != START_OK:
            return row, status
    return -1, START_OK


@jit
def solve_one(model_packed, solver_packed, lengths, mask, has_initial, initial, limit, pose,
              used_out):
    """
    Solve one measurement (entry point of ForwardKinematics.solve), see :func:`solve`.

    Writes the pose η = Q + ½εtQ (eq. 21) and the flags of the cables used (``mask`` and a
    finite length); returns (start status, converged, RMS residual (m), iterations, cold, m).
    An unusable start (:func:`start_status`) or m < 6 solves nothing.
    """
    if has_initial:
        status = start_status(initial)
        if status != START_OK:
            return status, False, math.nan, 0, False, 0
    model = model_from(model_packed)
    settings = settings_from(solver_packed)
    n = lengths.size
    ws = workspace(np.empty(workspace_size(n)), n, model.inv_l2)
    cables = np.empty(n, dtype=np.int64)
    target = np.empty(n)
    converged, loss, iterations, cold, m = solve(model, settings, lengths, mask, has_initial,
                                                 initial, limit, ws, cables, target)
    for i in range(n):
        used_out[i] = False
    for k in range(m):
        used_out[cables[k]] = True
    if m < 6:
        return START_OK, False, math.nan, 0, False, m
    from_quaternion_translation(ws.q, ws.t, pose)
    return START_OK, converged, math.sqrt(2.0 * loss / m), iterations, cold, m


@jit
def solve_block(model, settings, lengths, masks, has_initial, initials, limit, poses,
                iterations, converged, residual_rms, cold, used, first, last):
    """Solve rows ``first`` to ``last`` − 1 with :func:`solve`; results into the arrays."""
    n = lengths.shape[1]
    solve_range(model, settings, lengths, masks, has_initial, initials, limit, poses,
                iterations, converged, residual_rms, cold, used, first, last,
                workspace(np.empty(workspace_size(n)), n, model.inv_l2),
                np.empty(n, dtype=np.int64), np.empty(n))


@jit_noalloc
def solve_range(model, settings, lengths, masks, has_initial, initials, limit, poses,
                iterations, converged, residual_rms, cold, used, first, last, ws, cables,
                target):
    """
    :func:`solve_block`'s loop over its rows, with its scratch; :func:`solve` is inlined here.

    Apart from ``solve_block``, which allocates, so that the inlined solve runs without
    numba's reference counting: inlined into ``solve_block`` itself, every array view of
    the solve was counted, and a solve took 1.43 → 1.70 µs (measured).
    """
    for row in range(first, last):
        outcome = solve(model, settings, lengths[row], masks[row], has_initial, initials[row],
                        limit, ws, cables, target)
        converged[row], loss, iterations[row], cold[row], m = outcome
        used[row] = m
        if m < 6:
            poses[row] = np.nan
            residual_rms[row] = np.nan
            continue
        residual_rms[row] = math.sqrt(2.0 * loss / m)
        from_quaternion_translation(ws.q, ws.t, poses[row])


@jit
def solve_rows(model_packed, solver_packed, lengths, masks, has_initial, initials, limit,
               poses, iterations, converged, residual_rms, cold, used):
    """
    Solve every row of ``lengths`` (N, n) as :func:`solve`; results into the arrays (N, ...).

    ``poses`` (N, 8) receives η = Q + ½εtQ (eq. 21); rows with fewer than 6 cables get NaN
    poses and ``used`` < 6. The entry point of ForwardKinematics.solve_batch.
    """
    solve_block(model_from(model_packed), settings_from(solver_packed), lengths, masks,
                has_initial, initials, limit, poses, iterations, converged, residual_rms,
                cold, used, 0, lengths.shape[0])


@jit_parallel
def solve_rows_parallel(model_packed, solver_packed, lengths, masks, has_initial, initials,
                        limit, poses, iterations, converged, residual_rms, cold, used,
                        blocks):
    """:func:`solve_rows` with ``blocks`` blocks of rows on numba's threads."""
    model = model_from(model_packed)
    settings = settings_from(solver_packed)
    count = lengths.shape[0]
    for b in prange(blocks):
        solve_block(model, settings, lengths, masks, has_initial, initials, limit, poses,
                    iterations, converged, residual_rms, cold, used, b * count // blocks,
                    (b + 1) * count // blocks)
