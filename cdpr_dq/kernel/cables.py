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

import math
from typing import NamedTuple

import numpy as np

from .jit import jit, jit_inline, jit_inline_noalloc, jit_noalloc
from .linalg import mirror_upper


# Columns of CableModel.cables, one row per cable.
ANCHOR = 0       # a_i (3), m, world frame: a point anchor, or where the cable enters its pulley
ATTACH = 3       # b_i (3), m, platform frame
OFFSET = 6       # added to the geometric length, m
RADIUS = 7       # swivelling pulley radius r_i, m (0: a point anchor)
AXIS = 8         # unit swivel axis z_i (3), world frame: the direction the cable arrives in
SCALE = 11       # metres of cable per unit of the winch reading
STIFFNESS = 12   # E·A, N (0: rigid)
COLUMNS = 13

# Entries of CableModel.header (and of the packed array's header).
LOWER = 3        # workspace lower bounds (3), m, world frame
UPPER = 6        # workspace upper bounds (3)
GRAVITY = 10     # g (3), m/s², world frame
COM = 13         # centre of mass (3), m, platform frame
HEADER = 16


class CableModel(NamedTuple):
    """
    The robot as the kernel sees it (built by :meth:`cdpr_dq.model.robot.CableRobot.kernel_model`).

    Two arrays and a few numbers: the kernel's loops call functions with the model, and numba
    counts references of every array of a tuple it passes, so a model of eleven arrays cost
    150 ns per call (measured; the solver makes dozens per iteration).

    Attributes
    ----------
    cables : ndarray (n, COLUMNS)
        One row per cable, columns ANCHOR, ATTACH, OFFSET, RADIUS, AXIS, SCALE, STIFFNESS.
    header : ndarray (HEADER,)
        The packed header: the workspace bounds at LOWER and UPPER, g at GRAVITY, the centre
        of mass at COM.
    bounded : bool
        Whether the workspace bounds apply.
    inv_l2 : float
        l⁻² of the size (eq. 11), l the characteristic length in metres.
    mass : float
        Platform mass, kg (0: unknown).
    has_pulleys : bool
        Whether some cable runs over a pulley.
    max_tension : float
        The largest admissible cable tension, N (inf: none given).

    """

    cables: np.ndarray
    header: np.ndarray
    bounded: bool
    inv_l2: float
    mass: float
    has_pulleys: bool
    max_tension: float


def pack_model(frame_anchors, platform_anchors, length_offsets, workspace_min=None,
               workspace_max=None, characteristic_length=1.0, pulley_radii=None,
               pulley_axes=None, position_scales=None, cable_stiffness=None, mass=None,
               gravity=None, com=None, max_tension=None) -> np.ndarray:
    """
    Return the robot as one float array for the kernel's entry points (see :func:`model_from`).

    Layout: a header of HEADER (n, bounded, l⁻², the workspace lower and upper bounds (6),
    the mass, g (3), the centre of mass (3)), the (n, COLUMNS) cable rows, then the largest
    admissible tension (inf without one): last, so that the rows the solver reads keep
    their place. Absent values take the defaults of
    :class:`cdpr_dq.model.robot.CableRobot`. Entry points take flat arrays
    because numba types a NamedTuple argument at every call from Python (1.7 µs for one of 6
    fields, measured) and an array in 0.15 µs.
    """
    n = len(frame_anchors)
    bounded = workspace_min is not None
    workspace = np.concatenate([workspace_min, workspace_max]) if bounded else np.zeros(6)

    def given(value, default):
        return np.asarray(default if value is None else value, dtype=float)

    header = np.concatenate([
        [n, 1.0 if bounded else 0.0, characteristic_length ** -2.0], workspace,
        [0.0 if mass is None else mass], given(gravity, (0.0, 0.0, -9.81)),
        given(com, np.zeros(3))])
    rows = np.empty((n, COLUMNS))
    rows[:, ANCHOR:ANCHOR + 3] = frame_anchors
    rows[:, ATTACH:ATTACH + 3] = platform_anchors
    rows[:, OFFSET] = length_offsets
    rows[:, RADIUS] = given(pulley_radii, np.zeros(n))
    rows[:, AXIS:AXIS + 3] = given(pulley_axes, np.tile((0.0, 0.0, 1.0), (n, 1)))
    rows[:, SCALE] = given(position_scales, np.ones(n))
    rows[:, STIFFNESS] = given(cable_stiffness, np.zeros(n))
    return np.concatenate([header, rows.ravel(),
                           [math.inf if max_tension is None else max_tension]])


@jit
def model_from(packed):
    """Return the :class:`CableModel` of :func:`pack_model`'s array (views, no copies)."""
    n = int(packed[0])
    cables = packed[HEADER:HEADER + COLUMNS * n].reshape(n, COLUMNS)
    has_pulleys = False
    for i in range(n):
        has_pulleys = has_pulleys or cables[i, RADIUS] > 0.0
    return CableModel(cables, packed[:HEADER], packed[1] != 0.0, packed[2], packed[9],
                      has_pulleys, packed[HEADER + COLUMNS * n])


@jit
def stretched_length(model, i, reading, tension, has_tension):
    """
    Return the length cable i spans for a winch ``reading``: s_i · reading (1 + T_i/EA_i).

    s_i is the position scale (metres per unit of the reading), and an elastic cable paid
    out to ℓ₀ = s_i · reading spans ℓ₀ (1 + T/EA) under the tension T (when known).
    """
    length = model.cables[i, SCALE] * reading
    stiffness = model.cables[i, STIFFNESS]
    if has_tension and stiffness > 0.0:
        length *= 1.0 + tension / stiffness
    return length


@jit
def winch_reading(model, i, length, tension):
    """Return the reading that spans ``length`` under ``tension``: the inverse of the above."""
    stiffness = model.cables[i, STIFFNESS]
    unstretched = length / (1.0 + tension / stiffness) if stiffness > 0.0 else length
    return unstretched / model.cables[i, SCALE]


@jit
def attachment_point(model, i, rot, t):
    """Return p_i = t + R b_i, the platform anchor in the world frame (eq. 23), m."""
    c = model.cables
    b0, b1, b2 = c[i, ATTACH], c[i, ATTACH + 1], c[i, ATTACH + 2]
    return (t[0] + rot[0, 0] * b0 + rot[0, 1] * b1 + rot[0, 2] * b2,
            t[1] + rot[1, 0] * b0 + rot[1, 1] * b1 + rot[1, 2] * b2,
            t[2] + rot[2, 0] * b0 + rot[2, 1] * b1 + rot[2, 2] * b2)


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


@jit_inline
def point_direction(model, i, rot, t, u):
    """
    Write ũ_i of a point anchor (platform frame, towards the platform); return L_i = |d_i|.

    The chord d_i = t + R b_i − a_i, ũ_i = Rᵀ d_i / |d_i| (inverse kinematics, §10), with
    Rᵀ d_i = b_i + Rᵀ(t − a_i).
    """
    c = model.cables
    r0, r1, r2 = t[0] - c[i, ANCHOR], t[1] - c[i, ANCHOR + 1], t[2] - c[i, ANCHOR + 2]
    d0 = rot[0, 0] * r0 + rot[1, 0] * r1 + rot[2, 0] * r2 + c[i, ATTACH]
    d1 = rot[0, 1] * r0 + rot[1, 1] * r1 + rot[2, 1] * r2 + c[i, ATTACH + 1]
    d2 = rot[0, 2] * r0 + rot[1, 2] * r1 + rot[2, 2] * r2 + c[i, ATTACH + 2]
    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    inv = 1.0 / length
    u[0] = d0 * inv
    u[1] = d1 * inv
    u[2] = d2 * inv
    return length


@jit_inline_noalloc
def cable_directions(model, cables, rot, t, u, lengths):
    """
    Write ũ (m, 3) and the geometric lengths L (m,) of ``cables`` at the pose (R, t).

    ũ_i is the platform-frame unit vector of the cable's straight segment (towards the
    platform): the chord's for a point anchor (:func:`point_direction`), the free segment's
    over a pulley (:func:`swivel_pulley`). Either way ∂L_i/∂p_i is that unit vector, so Λ
    keeps its form (eq. 66). The pulleys are a second pass: a branch for them in the loop
    made the point anchors' loop five times slower (measured), even with no pulley.
    """
    for k in range(cables.size):
        lengths[k] = point_direction(model, cables[k], rot, t, u[k])
    if model.has_pulleys:
        c = model.cables
        for k in range(cables.size):
            i = cables[k]
            r = c[i, RADIUS]
            if r > 0.0:
                lengths[k] = pulley_direction(c[i, ANCHOR:ANCHOR + 3], c[i, AXIS:AXIS + 3], r,
                                              attachment_point(model, i, rot, t), rot, u[k])


@jit
def pulley_direction(a, z, r, p, rot, u):
    """
    Write ũ = Rᵀ e of a cable over a pulley (:func:`swivel_pulley`); return its length.

    Apart from :func:`point_direction` so that the point anchors' path stays small enough for
    the compiler to inline into every loop (passing the model to a call costs more than the
    point-anchor arithmetic itself).
    """
    geometry = swivel_pulley(a, z, r, p)
    e0, e1, e2 = geometry[9], geometry[10], geometry[11]
    u[0] = rot[0, 0] * e0 + rot[1, 0] * e1 + rot[2, 0] * e2
    u[1] = rot[0, 1] * e0 + rot[1, 1] * e1 + rot[2, 1] * e2
    u[2] = rot[0, 2] * e0 + rot[1, 2] * e1 + rot[2, 2] * e2
    return geometry[0]


@jit_noalloc
def pulley_curvature(a, z, r, p, rot, k):
    """Write Rᵀ K R (platform frame) of a cable over a pulley (:func:`cable_curvature`)."""
    swivel_pulley_curvature(z, r, swivel_pulley(a, z, r, p), k)
    # In place, K R a row at a time, then Rᵀ (K R) a column at a time.
    for i in range(3):
        k0, k1, k2 = k[i, 0], k[i, 1], k[i, 2]
        for j in range(3):
            k[i, j] = k0 * rot[0, j] + k1 * rot[1, j] + k2 * rot[2, j]
    for j in range(3):
        k0, k1, k2 = k[0, j], k[1, j], k[2, j]
        for i in range(3):
            k[i, j] = rot[0, i] * k0 + rot[1, i] * k1 + rot[2, i] * k2


@jit_inline
def cable_curvature(model, i, rot, t, u, length, k):
    """
    Write K_i, the Hessian of L_i in the attachment point, platform frame (3×3).

    For a point anchor (I − ũũᵀ)/L_i; over a pulley Rᵀ K R with K of
    :func:`swivel_pulley_curvature`.
    """
    c = model.cables
    r = c[i, RADIUS]
    if r > 0.0:
        pulley_curvature(c[i, ANCHOR:ANCHOR + 3], c[i, AXIS:AXIS + 3], r,
                         attachment_point(model, i, rot, t), rot, k)
        return
    inv = 1.0 / length
    for r in range(3):
        for c in range(3):
            k[r, c] = ((1.0 if r == c else 0.0) - u[r] * u[c]) * inv


@jit
def exit_point(model, i, rot, t):
    """Return where cable i's straight segment leaves the frame, world frame: a_i or T_i."""
    a = model.cables[i, ANCHOR:ANCHOR + 3]
    r = model.cables[i, RADIUS]
    if not r > 0.0:
        return a[0], a[1], a[2]
    z = model.cables[i, AXIS:AXIS + 3]
    geometry = swivel_pulley(a, z, r, attachment_point(model, i, rot, t))
    phi, u0, u1, u2 = geometry[2], geometry[6], geometry[7], geometry[8]
    # T = c + r (cos φ u + sin φ z), c = a + r u.
    s, c = r * np.sin(phi), r * (1.0 + np.cos(phi))
    return (a[0] + c * u0 + s * z[0], a[1] + c * u1 + s * z[1], a[2] + c * u2 + s * z[2])


@jit_inline_noalloc
def evaluate(model, cables, target, weights, rot, t, u, lengths, residual):
    """
    Return the loss b = ½ Σ w_i r_i² (eq. 77) over ``cables``; write ũ, L and r = L(η) − ℓ.

    ``target`` holds the measured lengths minus the offsets, so r_i = L_i − target_i. The
    weights w_i are 1 for the paper's loss; stiffnesses EA_i/ℓ₀_i make it the cables'
    elastic energy (:func:`cdpr_dq.kernel.solver.solve_elastic`).
    """
    cable_directions(model, cables, rot, t, u, lengths)
    loss = 0.0
    for k in range(cables.size):
        r = lengths[k] - target[k]
        residual[k] = r
        loss += weights[k] * r * r
    return 0.5 * loss


@jit_inline
def jacobian_row(b, u):
    """Return Λ_i = 2 (b_i × ũ_i, ũ_i) (eq. 66): ℓ̇_i = Λ_i φ (eq. 67), m per unit of θ."""
    return (2.0 * (b[1] * u[2] - b[2] * u[1]), 2.0 * (b[2] * u[0] - b[0] * u[2]),
            2.0 * (b[0] * u[1] - b[1] * u[0]), 2.0 * u[0], 2.0 * u[1], 2.0 * u[2])


@jit_inline_noalloc
def jacobian(model, cables, u, lam):
    """Write the rows of Λ (eq. 66) of ``cables`` from their directions ũ (m, 3)."""
    c = model.cables
    for k in range(cables.size):
        row = lam[k]
        row[0], row[1], row[2], row[3], row[4], row[5] = jacobian_row(
            c[cables[k], ATTACH:ATTACH + 3], u[k])


@jit_inline
def rotation_curvature(v, b, scale, out):
    """
    Add ``scale`` times 4 S(v, b) to the upper triangle of ``out`` (6×6, symmetric).

    Along η exp(sθ) a body point b moves by R(s c + ½ s² a × c), c = a × b + b' for
    (a, b') = 2θ, so v·(a × c) is the second-order change of v·(Rᵀ(point)); as a form in θ it
    is 4 S with the a·a block ½(v bᵀ + b vᵀ) − (v·b) I and the a·b blocks ∓½[v]×. It is
    part of every length Hessian (eq. 75, v = ũ_i) and of the Hessian of the gravity
    potential (v = g, b = the centre of mass): the rotation's second order in v·p. Written
    out, and the upper triangle only (the caller mirrors it, :func:`mirror_upper`): this
    runs for every cable of every Newton step, where the stores were its bottleneck.
    """
    v0, v1, v2 = v[0], v[1], v[2]
    b0, b1, b2 = b[0], b[1], b[2]
    s = 4.0 * scale
    vb = v0 * b0 + v1 * b1 + v2 * b2
    out[0, 0] += s * (v0 * b0 - vb)
    out[1, 1] += s * (v1 * b1 - vb)
    out[2, 2] += s * (v2 * b2 - vb)
    e01 = s * 0.5 * (v0 * b1 + b0 * v1)
    e02 = s * 0.5 * (v0 * b2 + b0 * v2)
    e12 = s * 0.5 * (v1 * b2 + b1 * v2)
    out[0, 1] += e01
    out[0, 2] += e02
    out[1, 2] += e12
    # −½[v]× at (a, b'): entries (r, 3 + c).
    h = 0.5 * s
    out[0, 4] += h * v2
    out[0, 5] -= h * v1
    out[1, 3] -= h * v2
    out[1, 5] += h * v0
    out[2, 3] += h * v1
    out[2, 4] -= h * v0


@jit_inline
def length_hessian(b, u, k, scale, out):
    """
    Add ``scale`` times ½(L_j L_k + L_k L_j) L_i (eq. 75) of one cable to ``out``'s upper triangle.

    4 (J_iᵀ K_i J_i + S_i(ũ_i)) with J_i = [N, I], N = −[b_i]× (see the module docstring):
    with P = K N and N skew, the blocks of Jᵀ K J are −N P (rotation), Pᵀ and P (mixed) and
    K (translation); S_i is :func:`rotation_curvature`'s. Written out for speed (every cable
    of every Newton step), one formula all the same; ``out`` is symmetric, and only its upper
    triangle (rows ≤ columns) is added to, for the caller to mirror (:func:`mirror_upper`):
    adding to both halves, the stores were the bottleneck of the Hessian.
    """
    b0, b1, b2 = b[0], b[1], b[2]
    k00, k01, k02 = k[0, 0], k[0, 1], k[0, 2]
    k11, k12, k22 = k[1, 1], k[1, 2], k[2, 2]
    # P = K N with N = [[0, b2, −b1], [−b2, 0, b0], [b1, −b0, 0]].
    p00 = -k01 * b2 + k02 * b1
    p01 = k00 * b2 - k02 * b0
    p02 = -k00 * b1 + k01 * b0
    p10 = -k11 * b2 + k12 * b1
    p11 = k01 * b2 - k12 * b0
    p12 = -k01 * b1 + k11 * b0
    p20 = -k12 * b2 + k22 * b1
    p21 = k02 * b2 - k22 * b0
    p22 = -k02 * b1 + k12 * b0
    # −N P (symmetric): row r of −N is (0, −b2, b1), (b2, 0, −b0), (−b1, b0, 0).
    t00 = -b2 * p10 + b1 * p20
    t01 = -b2 * p11 + b1 * p21
    t02 = -b2 * p12 + b1 * p22
    t11 = b2 * p01 - b0 * p21
    t12 = b2 * p02 - b0 * p22
    t22 = -b1 * p02 + b0 * p12
    s = 4.0 * scale
    out[0, 0] += s * t00
    out[1, 1] += s * t11
    out[2, 2] += s * t22
    out[0, 1] += s * t01
    out[0, 2] += s * t02
    out[1, 2] += s * t12
    out[3, 3] += s * k00
    out[4, 4] += s * k11
    out[5, 5] += s * k22
    out[3, 4] += s * k01
    out[3, 5] += s * k02
    out[4, 5] += s * k12
    # The mixed block: entry (r, 3 + c) is Pᵀ[r, c] = P[c, r] (written out: a loop over a
    # tuple of rows cost 10 % of the Hessian, measured).
    out[0, 3] += s * p00
    out[0, 4] += s * p10
    out[0, 5] += s * p20
    out[1, 3] += s * p01
    out[1, 4] += s * p11
    out[1, 5] += s * p21
    out[2, 3] += s * p02
    out[2, 4] += s * p12
    out[2, 5] += s * p22
    rotation_curvature(u, b, scale, out)


@jit_inline_noalloc
def loss_gradient(model, cables, weights, u, residual, lam, grad):
    """Write Λ (eq. 66) of ``cables`` and the Lie gradient δ = Λᵀ W r of the loss (eq. 80)."""
    jacobian(model, cables, u, lam)
    for j in range(6):
        grad[j] = 0.0
    for k in range(cables.size):
        r = weights[k] * residual[k]
        for j in range(6):
            grad[j] += r * lam[k, j]


@jit_inline_noalloc
def loss_hessian(model, cables, weights, rot, t, u, lengths, residual, lam, full, hess,
                 curvature):
    """
    Write the Lie Hessian H = Σ w_i (Λ_iᵀΛ_i + r_i ½(LL + LLᵀ)ℓ_i) of the loss (eq. 81).

    With ``full`` false, the Gauss-Newton part ΛᵀWΛ alone. ``lam`` holds Λ of ``cables``,
    ``u`` and ``lengths`` their directions and lengths at the pose (R, t); ``curvature``
    (3×3) is scratch.
    """
    for r in range(6):
        for c in range(r, 6):
            hess[r, c] = 0.0
    for k in range(cables.size):
        row = lam[k]
        w = weights[k]
        for r in range(6):
            for c in range(r, 6):
                hess[r, c] += w * row[r] * row[c]
    if full:
        c = model.cables
        for k in range(cables.size):
            i = cables[k]
            cable_curvature(model, i, rot, t, u[k], lengths[k], curvature)
            length_hessian(c[i, ATTACH:ATTACH + 3], u[k], curvature, weights[k] * residual[k],
                           hess)
    mirror_upper(hess)


@jit_noalloc
def gravity_body(model, rot):
    """Return g in the platform frame, Rᵀ g (m/s²)."""
    g = model.header[GRAVITY:GRAVITY + 3]
    return (rot[0, 0] * g[0] + rot[1, 0] * g[1] + rot[2, 0] * g[2],
            rot[0, 1] * g[0] + rot[1, 1] * g[1] + rot[2, 1] * g[2],
            rot[0, 2] * g[0] + rot[1, 2] * g[1] + rot[2, 2] * g[2])


@jit_noalloc
def gravity_potential(model, rot, t):
    """Return the platform weight's potential U = −m g·(t + R r₀) (eq. 135), J."""
    c = model.header[COM:COM + 3]
    g = model.header[GRAVITY:GRAVITY + 3]
    height = 0.0
    for r in range(3):
        height += g[r] * (t[r] + rot[r, 0] * c[0] + rot[r, 1] * c[1] + rot[r, 2] * c[2])
    return -model.mass * height


@jit_noalloc
def add_gravity_gradient(model, rot, grad):
    """
    Add the Lie gradient of U to ``grad``: −m (2 r₀ × Rᵀg, 2 Rᵀg) = −τ_g.

    τ_g = 2q + 2εp (eq. 33) is the weight's wrench at the platform origin, p = m Rᵀg its
    force and q = r₀ × p its torque, platform frame; Λ_i's formula (eq. 66) with b = r₀ and
    ũ = Rᵀg gives it.
    """
    row = jacobian_row(model.header[COM:COM + 3], gravity_body(model, rot))
    for j in range(6):
        grad[j] -= model.mass * row[j]


@jit_noalloc
def add_gravity_hessian(model, rot, hess):
    """Add the Lie Hessian of U, −4m S(Rᵀg, r₀) (:func:`rotation_curvature`), to ``hess``."""
    rotation_curvature(gravity_body(model, rot), model.header[COM:COM + 3], -model.mass, hess)
    mirror_upper(hess)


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
def masked_gram(lam, rows, out):
    """Write ΛᵀΛ (6×6) over the rows of Λ that ``rows`` flags (Λ of every robot cable)."""
    for r in range(6):
        for c in range(r, 6):
            v = 0.0
            for k in range(rows.size):
                if rows[k]:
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
