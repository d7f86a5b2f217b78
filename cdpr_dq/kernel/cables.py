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
        a_i, m, world frame: a point anchor, or where the cable enters its pulley.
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
    pulley_radii : ndarray (n,)
        Swivelling pulley radii r_i, m (0: a point anchor).
    pulley_axes : ndarray (n, 3)
        Unit swivel axes z_i, world frame, the direction the cable arrives in at a_i.
    position_scales : ndarray (n,)
        Metres of cable per unit of the winch reading.
    cable_stiffness : ndarray (n,)
        E·A, N (0: rigid).
    mass : float
        Platform mass, kg (0: unknown).
    gravity : ndarray (3,)
        g, world frame, m/s².
    com : ndarray (3,)
        Centre of mass, platform frame, m.

    """

    frame_anchors: np.ndarray
    platform_anchors: np.ndarray
    length_offsets: np.ndarray
    workspace: np.ndarray
    bounded: bool
    inv_l2: float
    pulley_radii: np.ndarray
    pulley_axes: np.ndarray
    position_scales: np.ndarray
    cable_stiffness: np.ndarray
    mass: float
    gravity: np.ndarray
    com: np.ndarray


_HEADER = 16


def pack_model(frame_anchors, platform_anchors, length_offsets, workspace_min=None,
               workspace_max=None, characteristic_length=1.0, pulley_radii=None,
               pulley_axes=None, position_scales=None, cable_stiffness=None, mass=None,
               gravity=None, com=None) -> np.ndarray:
    """
    Return the robot as one float array for the kernel's entry points (see :func:`model_from`).

    Layout: a header of 16 (n, bounded, l⁻², the workspace lower and upper bounds (6), the
    mass, g (3), the centre of mass (3)), then a_i (3n), b_i (3n), the offsets (n), the pulley
    radii (n) and axes (3n), the position scales (n) and the stiffnesses (n). Absent values
    take the defaults of :class:`cdpr_dq.robot.CableRobot`. Entry points take flat arrays
    because numba types a NamedTuple argument at every call (1.7 µs for one of 6 fields,
    measured) and an array in 0.15 µs.
    """
    n = len(frame_anchors)
    bounded = workspace_min is not None
    workspace = np.concatenate([workspace_min, workspace_max]) if bounded else np.zeros(6)

    def given(value, default):
        return np.ravel(default if value is None else value)

    header = np.concatenate([
        [n, 1.0 if bounded else 0.0, characteristic_length ** -2.0], workspace,
        [0.0 if mass is None else mass], given(gravity, (0.0, 0.0, -9.81)),
        given(com, np.zeros(3))])
    return np.concatenate([
        header, np.ravel(frame_anchors), np.ravel(platform_anchors), np.ravel(length_offsets),
        given(pulley_radii, np.zeros(n)), given(pulley_axes, np.tile((0.0, 0.0, 1.0), n)),
        given(position_scales, np.ones(n)), given(cable_stiffness, np.zeros(n))]).astype(float)


@jit
def model_from(packed):
    """Return the :class:`CableModel` of :func:`pack_model`'s array (views, no copies)."""
    n = int(packed[0])
    at = _HEADER
    anchors = packed[at:at + 3 * n].reshape(n, 3)
    attach = packed[at + 3 * n:at + 6 * n].reshape(n, 3)
    offsets = packed[at + 6 * n:at + 7 * n]
    radii = packed[at + 7 * n:at + 8 * n]
    axes = packed[at + 8 * n:at + 11 * n].reshape(n, 3)
    scales = packed[at + 11 * n:at + 12 * n]
    stiffness = packed[at + 12 * n:at + 13 * n]
    return CableModel(anchors, attach, offsets, packed[3:9].reshape(2, 3), packed[1] != 0.0,
                      packed[2], radii, axes, scales, stiffness, packed[9], packed[10:13],
                      packed[13:16])


@jit
def attachment_point(model, i, rot, t):
    """Return p_i = t + R b_i, the platform anchor in the world frame (eq. 23), m."""
    b = model.platform_anchors[i]
    return (t[0] + rot[0, 0] * b[0] + rot[0, 1] * b[1] + rot[0, 2] * b[2],
            t[1] + rot[1, 0] * b[0] + rot[1, 1] * b[1] + rot[1, 2] * b[2],
            t[2] + rot[2, 0] * b[0] + rot[2, 1] * b[1] + rot[2, 2] * b[2])


RHO_MIN = 1e-12
"""Distances from a swivel axis below this (m) count as on it."""
FREE_MIN = 1e-9
"""Free lengths below this (m) are taken as this in the curvature (an anchor on its pulley)."""


@jit
def swivel_pulley(a, z, r, p):
    """
    Return the geometry of a cable over a swivelling pulley to the point p (world frame).

    The cable arrives along the unit swivel axis z and enters the pulley of radius r at a;
    the pulley turns about z until its plane holds p. In that plane, with u the unit vector
    from the axis towards p and ρ, h the distances of p from the axis and along it, the
    pulley centre is c = a + r u and p − c = (d_u, d_z) = (ρ − r, h) in (u, z). The cable
    leaves the circle at the tangent point of angle φ = atan2(d_z, d_u) + atan2(f, r), f =
    (|p − c|² − r²)^½ the free length, after wrapping the angle β = π − φ, so that

        L = r β + f,   e = ∂L/∂p = sin φ u − cos φ z,

    e the unit direction of the free segment (tangent point to p). Returns (L, f, φ, ρ,
    d_u, d_z, u (3), e (3)) as scalars. Degenerate cases are limits, never NaN: on the axis
    (ρ < RHO_MIN) u is a fixed perpendicular of z (the length is the same for every u); with
    p inside the circle f = 0 (the cable lies on the pulley) and e is the tangent there.
    """
    w0, w1, w2 = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    h = w0 * z[0] + w1 * z[1] + w2 * z[2]
    v0, v1, v2 = w0 - h * z[0], w1 - h * z[1], w2 - h * z[2]
    rho = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if rho < RHO_MIN:
        # The axis the least aligned with z, crossed with z: a fixed perpendicular.
        if abs(z[0]) <= abs(z[1]) and abs(z[0]) <= abs(z[2]):
            v0, v1, v2 = 0.0, z[2], -z[1]
        elif abs(z[1]) <= abs(z[2]):
            v0, v1, v2 = -z[2], 0.0, z[0]
        else:
            v0, v1, v2 = z[1], -z[0], 0.0
        scale = 1.0 / np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    else:
        scale = 1.0 / rho
    u0, u1, u2 = v0 * scale, v1 * scale, v2 * scale
    du = rho - r
    dz = h
    square = du * du + dz * dz - r * r
    free = np.sqrt(square) if square > 0.0 else 0.0
    phi = np.arctan2(dz, du) + np.arctan2(free, r)
    length = r * (np.pi - phi) + free
    s, c = np.sin(phi), np.cos(phi)
    return (length, free, phi, rho, du, dz, u0, u1, u2,
            s * u0 - c * z[0], s * u1 - c * z[1], s * u2 - c * z[2])


@jit
def swivel_pulley_curvature(z, r, geometry, k):
    """
    Write K = ∂e/∂p (3×3, world frame), the Hessian of a pulley cable's length in p.

    With the in-plane gradient e(d) = (f d + r Jd)/D² (d = (d_u, d_z), D = |d|, Jd = (d_z,
    −d_u)), its Jacobian is the symmetric M = d dᵀ/(f D²) + (f/D²) I − 2f d dᵀ/D⁴ − r(Jd dᵀ +
    d Jdᵀ)/D⁴ in the basis (u, z); the swivel adds (e_u/ρ) n nᵀ, n = z × u: K = [u z] M [u
    z]ᵀ + (e_u/ρ) n nᵀ. r = 0 gives the point anchor's (I − e eᵀ)/|p − a|. ``geometry`` is
    :func:`swivel_pulley`'s; f and ρ are bounded below by FREE_MIN and RHO_MIN.
    """
    _, free, phi, rho, du, dz, u0, u1, u2, _, _, _ = geometry
    free = max(free, FREE_MIN)
    rho = max(rho, RHO_MIN)
    d2 = du * du + dz * dz
    d4 = d2 * d2
    jd0, jd1 = dz, -du
    m00 = du * du / (free * d2) + free / d2 - 2.0 * free * du * du / d4 - 2.0 * r * jd0 * du / d4
    m11 = dz * dz / (free * d2) + free / d2 - 2.0 * free * dz * dz / d4 - 2.0 * r * jd1 * dz / d4
    m01 = du * dz / (free * d2) - 2.0 * free * du * dz / d4 - r * (jd0 * dz + du * jd1) / d4
    n0 = z[1] * u2 - z[2] * u1
    n1 = z[2] * u0 - z[0] * u2
    n2 = z[0] * u1 - z[1] * u0
    swivel = np.sin(phi) / rho
    u = (u0, u1, u2)
    nn = (n0, n1, n2)
    for a in range(3):
        for b in range(3):
            k[a, b] = (m00 * u[a] * u[b] + m01 * (u[a] * z[b] + z[a] * u[b])
                       + m11 * z[a] * z[b] + swivel * nn[a] * nn[b])


@jit
def cable_direction(model, i, rot, t, u):
    """
    Write ũ_i (platform frame, along the straight segment towards the platform); return L_i.

    For a point anchor the segment is the chord d_i = t + R b_i − a_i, L_i = |d_i| and
    ũ_i = Rᵀ d_i / |d_i| (inverse kinematics, §10); over a pulley, L_i and the free
    segment's direction e_i of :func:`swivel_pulley`, ũ_i = Rᵀ e_i. Either way ∂L_i/∂p_i is
    the unit vector of the straight segment, so Λ keeps its form (eq. 66).
    """
    a = model.frame_anchors
    r = model.pulley_radii[i]
    if r > 0.0:
        geometry = swivel_pulley(a[i], model.pulley_axes[i], r,
                                 attachment_point(model, i, rot, t))
        e0, e1, e2 = geometry[9], geometry[10], geometry[11]
        u[0] = rot[0, 0] * e0 + rot[1, 0] * e1 + rot[2, 0] * e2
        u[1] = rot[0, 1] * e0 + rot[1, 1] * e1 + rot[2, 1] * e2
        u[2] = rot[0, 2] * e0 + rot[1, 2] * e1 + rot[2, 2] * e2
        return geometry[0]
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
def cable_curvature(model, i, rot, t, u, length, k):
    """
    Write K_i, the Hessian of L_i in the attachment point, platform frame (3×3).

    For a point anchor (I − ũũᵀ)/L_i; over a pulley Rᵀ K R with K of
    :func:`swivel_pulley_curvature`.
    """
    r = model.pulley_radii[i]
    if r > 0.0:
        z = model.pulley_axes[i]
        geometry = swivel_pulley(model.frame_anchors[i], z, r,
                                 attachment_point(model, i, rot, t))
        world = np.empty((3, 3))
        swivel_pulley_curvature(z, r, geometry, world)
        for a in range(3):
            for b in range(3):
                v = 0.0
                for c in range(3):
                    for d in range(3):
                        v += rot[c, a] * world[c, d] * rot[d, b]
                k[a, b] = v
        return
    inv = 1.0 / length
    for r in range(3):
        for c in range(3):
            k[r, c] = ((1.0 if r == c else 0.0) - u[r] * u[c]) * inv


@jit
def exit_point(model, i, rot, t):
    """Return where cable i's straight segment leaves the frame, world frame: a_i or T_i."""
    a = model.frame_anchors[i]
    r = model.pulley_radii[i]
    if not r > 0.0:
        return a[0], a[1], a[2]
    z = model.pulley_axes[i]
    geometry = swivel_pulley(a, z, r, attachment_point(model, i, rot, t))
    phi, u0, u1, u2 = geometry[2], geometry[6], geometry[7], geometry[8]
    # T = c + r (cos φ u + sin φ z), c = a + r u.
    s, c = r * np.sin(phi), r * (1.0 + np.cos(phi))
    return (a[0] + c * u0 + s * z[0], a[1] + c * u1 + s * z[1], a[2] + c * u2 + s * z[2])


@jit
def evaluate(model, cables, target, weights, rot, t, u, lengths, residual):
    """
    Return the loss b = ½ Σ w_i r_i² (eq. 77) over ``cables``; write ũ, L and r = L(η) − ℓ.

    ``target`` holds the measured lengths minus the offsets, so r_i = L_i − target_i. The
    weights w_i are 1 for the paper's loss; stiffnesses EA_i/ℓ₀_i make it the cables'
    elastic energy (:func:`cdpr_dq.kernel.solver.solve_elastic`).
    """
    loss = 0.0
    for k in range(cables.size):
        length = cable_direction(model, cables[k], rot, t, u[k])
        lengths[k] = length
        r = length - target[k]
        residual[k] = r
        loss += weights[k] * r * r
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
def rotation_curvature(v, b, scale, out):
    """
    Add ``scale`` times 4 S(v, b) to ``out`` (6×6): the rotation's second order in v·p.

    Along η exp(sθ) a body point b moves by R(s c + ½ s² a × c), c = a × b + b' for
    (a, b') = 2θ, so v·(a × c) is the second-order change of v·(Rᵀ(point)); as a form in θ it
    is 4 S with the a·a block ½(v bᵀ + b vᵀ) − (v·b) I and the a·b blocks ∓½[v]×. It is
    part of every length Hessian (eq. 75, v = ũ_i) and of the Hessian of the gravity
    potential (v = g, b = the centre of mass).
    """
    ub = v[0] * b[0] + v[1] * b[1] + v[2] * b[2]
    s = 4.0 * scale
    for r in range(3):
        for c in range(3):
            out[r, c] += s * (0.5 * (v[r] * b[c] + b[r] * v[c]) - (ub if r == c else 0.0))
    v0, v1, v2 = v[0], v[1], v[2]
    half = ((0.0, -0.5 * v2, 0.5 * v1), (0.5 * v2, 0.0, -0.5 * v0), (-0.5 * v1, 0.5 * v0, 0.0))
    for r in range(3):
        for c in range(3):
            out[r, 3 + c] -= s * half[r][c]
            out[3 + c, r] -= s * half[r][c]


@jit
def length_hessian(b, u, k, scale, out):
    """
    Add ``scale`` times ½(L_j L_k + L_k L_j) L_i (eq. 75) of one cable to ``out`` (6×6).

    4 (J_iᵀ K_i J_i + S_i(ũ_i)) with J_i = [−[b_i]×, I] (see the module docstring): with
    P = K (−[b]×), the blocks of Jᵀ K J are (−[b]×)ᵀ P, Pᵀ, P and K; S_i is
    :func:`rotation_curvature`'s.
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
    s = 4.0 * scale
    columns = ((n00, n10, n20), (n01, n11, n21), (n02, n12, n22))
    for r in range(3):
        nr0, nr1, nr2 = columns[r]
        for c in range(3):
            out[r, c] += s * (nr0 * p[0, c] + nr1 * p[1, c] + nr2 * p[2, c])
            out[3 + r, 3 + c] += s * k[r, c]
            # The a·b blocks: Pᵀ and P.
            out[r, 3 + c] += s * p[c, r]
            out[3 + c, r] += s * p[c, r]
    rotation_curvature(u, b, scale, out)


@jit
def loss_gradient(model, cables, weights, u, residual, lam, grad):
    """Write Λ (eq. 66) of ``cables`` and the Lie gradient δ = Λᵀ W r of the loss (eq. 80)."""
    jacobian(model, cables, u, lam)
    for j in range(6):
        grad[j] = 0.0
    for k in range(cables.size):
        r = weights[k] * residual[k]
        for j in range(6):
            grad[j] += r * lam[k, j]


@jit
def loss_hessian(model, cables, weights, rot, t, u, lengths, residual, lam, full, hess):
    """
    Write the Lie Hessian H = Σ w_i (Λ_iᵀΛ_i + r_i ½(LL + LLᵀ)ℓ_i) of the loss (eq. 81).

    With ``full`` false, the Gauss-Newton part ΛᵀWΛ alone. ``lam`` holds Λ of ``cables``,
    ``u`` and ``lengths`` their directions and lengths at the pose (R, t).
    """
    for r in range(6):
        for c in range(6):
            hess[r, c] = 0.0
    for k in range(cables.size):
        row = lam[k]
        w = weights[k]
        for r in range(6):
            for c in range(r, 6):
                hess[r, c] += w * row[r] * row[c]
    for r in range(6):
        for c in range(r):
            hess[r, c] = hess[c, r]
    if not full:
        return
    curvature = np.empty((3, 3))
    b = model.platform_anchors
    for k in range(cables.size):
        i = cables[k]
        cable_curvature(model, i, rot, t, u[k], lengths[k], curvature)
        length_hessian(b[i], u[k], curvature, weights[k] * residual[k], hess)


@jit
def gravity_body(model, rot):
    """Return g in the platform frame, Rᵀ g (m/s²)."""
    g = model.gravity
    return (rot[0, 0] * g[0] + rot[1, 0] * g[1] + rot[2, 0] * g[2],
            rot[0, 1] * g[0] + rot[1, 1] * g[1] + rot[2, 1] * g[2],
            rot[0, 2] * g[0] + rot[1, 2] * g[1] + rot[2, 2] * g[2])


@jit
def gravity_potential(model, rot, t):
    """Return the platform weight's potential U = −m g·(t + R r₀) (eq. 135), J."""
    c = model.com
    g = model.gravity
    height = 0.0
    for r in range(3):
        height += g[r] * (t[r] + rot[r, 0] * c[0] + rot[r, 1] * c[1] + rot[r, 2] * c[2])
    return -model.mass * height


@jit
def add_gravity_gradient(model, rot, grad):
    """
    Add the Lie gradient of U to ``grad``: −m (2 r₀ × Rᵀg, 2 Rᵀg) = −τ_g.

    τ_g = 2q + 2εp (eq. 33) is the weight's wrench at the platform origin, p = m Rᵀg its
    force and q = r₀ × p its torque, platform frame; Λ_i's formula (eq. 66) with b = r₀ and
    ũ = Rᵀg gives it.
    """
    g = np.empty(3)
    g[0], g[1], g[2] = gravity_body(model, rot)
    row = np.empty(6)
    jacobian_row(model.com, g, row)
    for j in range(6):
        grad[j] -= model.mass * row[j]


@jit
def add_gravity_hessian(model, rot, hess):
    """Add the Lie Hessian of U, −4m S(Rᵀg, r₀) (:func:`rotation_curvature`), to ``hess``."""
    g = np.empty(3)
    g[0], g[1], g[2] = gravity_body(model, rot)
    rotation_curvature(g, model.com, -model.mass, hess)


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
