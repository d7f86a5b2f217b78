"""
The cable model at one pose: inverse kinematics, Λ, length Hessians, loss, wrench (§10-12).

Cable i leaves the frame at a_i (world frame) and is attached to the platform at b_i
(platform frame). At the pose with rotation R and translation t its modelled length is
ℓ_i = L_i(R, t) + offset_i, with the geometric length L_i = |t + R b_i − a_i| for a point
anchor. Everything the solver needs is evaluated in the platform frame, where the chord is
Rᵀ(t + R b_i − a_i) = b_i + Rᵀ(t − a_i) and the attachment point is fixed.

Derivatives are Lie derivatives (eq. 51) in the basis (i, j, k, εi, εj, εk) of the
perturbation θ = ½a + ½εb of η exp(θ) (a small rotation and translation, platform frame).
The attachment point then moves by c = a × b_i + b = J_i (a, b), J_i = [−[b_i]×, I], so with
ũ_i the platform-frame unit vector of the cable's straight segment (towards the platform) and
K_i the platform-frame Hessian of L_i in the attachment point:

* Λ_i = 2 J_iᵀ ũ_i = 2 (b_i × ũ_i, ũ_i)  (eq. 66, the factor 2 of θ = ½(a, b));
* ½(L_j L_k + L_k L_j) L_i = 4 (J_iᵀ K_i J_i + S_i(ũ_i))  (eq. 75), S_i holding the a·a block
  ½(ũ b_iᵀ + b_i ũᵀ) − (ũ·b_i) I and the a·b blocks ∓½[ũ]× of the rotation's second order.

Arrays: ``cables`` (m,) indexes the robot cables in use; per-cable work arrays are (m, 3)
or (m,) in that order.
"""

from typing import NamedTuple

import numpy as np

from .jit import jit


class CableModel(NamedTuple):
    """
    The robot as the kernel sees it (built by :meth:`cdpr_dq.robot.CableRobot.kernel_model`).

    Attributes
    ----------
    frame_anchors : ndarray (n, 3)
        a_i, m, world frame.
    platform_anchors : ndarray (n, 3)
        b_i, m, platform frame.
    length_offsets : ndarray (n,)
        Added to each geometric length, m.
    workspace : ndarray (2, 3)
        Lower and upper bounds of the platform position, m, world frame (used if bounded).
    bounded : bool
        Whether ``workspace`` applies.
    inv_l2 : float
        l⁻² of the size (eq. 11), l the characteristic length in metres.

    """

    frame_anchors: np.ndarray
    platform_anchors: np.ndarray
    length_offsets: np.ndarray
    workspace: np.ndarray
    bounded: bool
    inv_l2: float


def pack_model(frame_anchors, platform_anchors, length_offsets, workspace_min, workspace_max,
               characteristic_length) -> np.ndarray:
    """
    Return the robot as one float array for the kernel's entry points (see :func:`model_from`).

    Layout: n, bounded (0 or 1), l⁻², the workspace (lower, upper: 6), then a_i (3n), b_i
    (3n) and the offsets (n). Entry points take flat arrays because numba types a NamedTuple
    argument at every call (1.7 µs for this one, measured) and an array in 0.15 µs.
    """
    n = len(frame_anchors)
    bounded = workspace_min is not None
    workspace = np.concatenate([workspace_min, workspace_max]) if bounded else np.zeros(6)
    return np.concatenate([[n, 1.0 if bounded else 0.0, characteristic_length ** -2.0],
                           workspace, np.ravel(frame_anchors), np.ravel(platform_anchors),
                           np.ravel(length_offsets)]).astype(float)


@jit
def model_from(packed):
    """Return the :class:`CableModel` of :func:`pack_model`'s array (views, no copies)."""
    n = int(packed[0])
    base = 9
    return CableModel(packed[base:base + 3 * n].reshape(n, 3),
                      packed[base + 3 * n:base + 6 * n].reshape(n, 3),
                      packed[base + 6 * n:base + 7 * n], packed[3:9].reshape(2, 3),
                      packed[1] != 0.0, packed[2])


@jit
def cable_direction(model, i, rot, t, u):
    """
    Write ũ_i (platform frame, along the straight segment towards the platform); return L_i.

    For a point anchor the segment is the chord d_i = t + R b_i − a_i, L_i = |d_i| and
    ũ_i = Rᵀ d_i / |d_i| (inverse kinematics, §10).
    """
    a = model.frame_anchors
    b = model.platform_anchors
    r0, r1, r2 = t[0] - a[i, 0], t[1] - a[i, 1], t[2] - a[i, 2]
    d0 = rot[0, 0] * r0 + rot[1, 0] * r1 + rot[2, 0] * r2 + b[i, 0]
    d1 = rot[0, 1] * r0 + rot[1, 1] * r1 + rot[2, 1] * r2 + b[i, 1]
    d2 = rot[0, 2] * r0 + rot[1, 2] * r1 + rot[2, 2] * r2 + b[i, 2]
    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    inv = 1.0 / length
    u[0] = d0 * inv
    u[1] = d1 * inv
    u[2] = d2 * inv
    return length


@jit
def cable_curvature(model, i, u, length, k):
    """
    Write K_i, the Hessian of L_i in the attachment point, platform frame (3×3).

    For a point anchor (I − ũũᵀ)/L_i.
    """
    inv = 1.0 / length
    for r in range(3):
        for c in range(3):
            k[r, c] = ((1.0 if r == c else 0.0) - u[r] * u[c]) * inv


@jit
def evaluate(model, cables, target, rot, t, u, lengths, residual):
    """
    Return the loss b = ½|L(η) − ℓ|² (eq. 77) over ``cables``; write ũ, L and r = L(η) − ℓ.

    ``target`` holds the measured lengths minus the offsets, so r_i = L_i − target_i.
    """
    loss = 0.0
    for k in range(cables.size):
        length = cable_direction(model, cables[k], rot, t, u[k])
        lengths[k] = length
        r = length - target[k]
        residual[k] = r
        loss += r * r
    return 0.5 * loss


@jit
def jacobian_row(b, u, out):
    """Write Λ_i = 2 (b_i × ũ_i, ũ_i) (eq. 66): ℓ̇_i = Λ_i φ (eq. 67), m per unit of θ."""
    out[0] = 2.0 * (b[1] * u[2] - b[2] * u[1])
    out[1] = 2.0 * (b[2] * u[0] - b[0] * u[2])
    out[2] = 2.0 * (b[0] * u[1] - b[1] * u[0])
    out[3] = 2.0 * u[0]
    out[4] = 2.0 * u[1]
    out[5] = 2.0 * u[2]


@jit
def jacobian(model, cables, u, lam):
    """Write the rows of Λ (eq. 66) of ``cables`` from their directions ũ (m, 3)."""
    b = model.platform_anchors
    for k in range(cables.size):
        jacobian_row(b[cables[k]], u[k], lam[k])


@jit
def length_hessian(b, u, k, scale, out):
    """
    Add ``scale`` times ½(L_j L_k + L_k L_j) L_i (eq. 75) of one cable to ``out`` (6×6).

    4 (J_iᵀ K_i J_i + S_i(ũ_i)) with J_i = [−[b_i]×, I] (see the module docstring): with
    P = K (−[b]×), the blocks of Jᵀ K J are (−[b]×)ᵀ P, Pᵀ, P and K.
    """
    b0, b1, b2 = b[0], b[1], b[2]
    # −[b]×, the derivative of the attachment point in the rotation a (c = a × b + b').
    n00, n01, n02 = 0.0, b2, -b1
    n10, n11, n12 = -b2, 0.0, b0
    n20, n21, n22 = b1, -b0, 0.0
    p = np.empty((3, 3))
    for r in range(3):
        k0, k1, k2 = k[r, 0], k[r, 1], k[r, 2]
        p[r, 0] = k0 * n00 + k1 * n10 + k2 * n20
        p[r, 1] = k0 * n01 + k1 * n11 + k2 * n21
        p[r, 2] = k0 * n02 + k1 * n12 + k2 * n22
    ub = u[0] * b0 + u[1] * b1 + u[2] * b2
    s = 4.0 * scale
    columns = ((n00, n10, n20), (n01, n11, n21), (n02, n12, n22))
    for r in range(3):
        nr0, nr1, nr2 = columns[r]
        for c in range(3):
            top = nr0 * p[0, c] + nr1 * p[1, c] + nr2 * p[2, c]
            top += 0.5 * (u[r] * b[c] + b[r] * u[c]) - (ub if r == c else 0.0)
            out[r, c] += s * top
            out[3 + r, 3 + c] += s * k[r, c]
    # The a·b blocks: Pᵀ and P, plus ∓½[ũ]×.
    u0, u1, u2 = u[0], u[1], u[2]
    half = ((0.0, -0.5 * u2, 0.5 * u1), (0.5 * u2, 0.0, -0.5 * u0), (-0.5 * u1, 0.5 * u0, 0.0))
    for r in range(3):
        for c in range(3):
            value = s * (p[c, r] - half[r][c])
            out[r, 3 + c] += value
            out[3 + c, r] += value


@jit
def loss_gradient(model, cables, u, residual, lam, grad):
    """Write Λ (eq. 66) of ``cables`` and the Lie gradient δ = Λᵀ r of the loss (eq. 80)."""
    jacobian(model, cables, u, lam)
    for j in range(6):
        grad[j] = 0.0
    for k in range(cables.size):
        r = residual[k]
        for j in range(6):
            grad[j] += r * lam[k, j]


@jit
def loss_hessian(model, cables, u, lengths, residual, lam, full, hess):
    """
    Write the Lie Hessian H = Σ Λ_iᵀΛ_i + r_i ½(LL + LLᵀ)ℓ_i of the loss (eq. 81).

    With ``full`` false, the Gauss-Newton part ΛᵀΛ alone. ``lam`` holds Λ of ``cables``.
    """
    for r in range(6):
        for c in range(6):
            hess[r, c] = 0.0
    for k in range(cables.size):
        row = lam[k]
        for r in range(6):
            for c in range(r, 6):
                hess[r, c] += row[r] * row[c]
    for r in range(6):
        for c in range(r):
            hess[r, c] = hess[c, r]
    if not full:
        return
    curvature = np.empty((3, 3))
    b = model.platform_anchors
    for k in range(cables.size):
        i = cables[k]
        cable_curvature(model, i, u[k], lengths[k], curvature)
        length_hessian(b[i], u[k], curvature, residual[k], hess)


@jit
def gram(lam, used, out):
    """Write ΛᵀΛ (6×6) over the first ``used`` rows of Λ."""
    for r in range(6):
        for c in range(r, 6):
            v = 0.0
            for k in range(used):
                v += lam[k, r] * lam[k, c]
            out[r, c] = v
            out[c, r] = v


@jit
def cable_wrench(lam, tensions, out):
    """
    Write the wrench τ = Λᵀ f (eq. 68-69) of cable tensions, f = −tensions (6 numbers).

    A taut cable pulls its attachment point towards the frame and resists lengthening, so its
    actuator force of eq. 64-65 (power f·ℓ̇) is −tension: τ = 2q + 2εp (eq. 33) with the force
    p = Σ t_i (−ũ_i) and the torque q about the platform origin, platform frame.
    """
    for j in range(6):
        v = 0.0
        for k in range(tensions.size):
            v -= lam[k, j] * tensions[k]
        out[j] = v
