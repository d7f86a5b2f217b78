"""
Dual-quaternion formulas on single values: the one implementation behind cdpr_dq.algebra.dualquat.

A dual quaternion ``η = A + εB`` is an array of 8 numbers (w, x, y, z, εw, εx, εy, εz), a
quaternion 4 (w, x, y, z), a pure dual quaternion 6 (i, j, k, εi, εj, εk). Each function
writes its result into ``out`` (so that the callers choose where results live and nothing is
allocated in the solver's loops) and reads its inputs before writing, so ``out`` may alias an
input. Equation numbers refer to Montgomery-Smith and Shy, "Using dual quaternions in
robotics".
"""

import math

from .jit import jit, jit_noalloc


@jit
def multiply(a, b, out):
    """
    Write the product ``a b = A1 A2 + ε(A1 B2 + B1 A2)`` (ε² = 0) of two dual quaternions.

    Quaternion products are Hamilton's (i² = j² = k² = ijk = −1); composition of poses,
    right to left.
    """
    a0, a1, a2, a3, a4, a5, a6, a7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    b0, b1, b2, b3, b4, b5, b6, b7 = b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]
    out[0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    out[1] = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    out[2] = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    out[3] = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    out[4] = a0 * b4 - a1 * b5 - a2 * b6 - a3 * b7 + a4 * b0 - a5 * b1 - a6 * b2 - a7 * b3
    out[5] = a0 * b5 + a1 * b4 + a2 * b7 - a3 * b6 + a4 * b1 + a5 * b0 + a6 * b3 - a7 * b2
    out[6] = a0 * b6 - a1 * b7 + a2 * b4 + a3 * b5 + a4 * b2 - a5 * b3 + a6 * b0 + a7 * b1
    out[7] = a0 * b7 + a1 * b6 - a2 * b5 + a3 * b4 + a4 * b3 + a5 * b2 - a6 * b1 + a7 * b0


@jit
def conjugate(eta, out):
    """Write ``η̄ = Ā + εB̄`` (eq. 8; for a unit η also its inverse, eq. 10)."""
    out[0] = eta[0]
    out[4] = eta[4]
    for k in (1, 2, 3, 5, 6, 7):
        out[k] = -eta[k]


@jit
def quaternion_multiply(p, q, out):
    """Write the Hamilton product ``p q`` of two quaternions."""
    p0, p1, p2, p3 = p[0], p[1], p[2], p[3]
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    out[0] = p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3
    out[1] = p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2
    out[2] = p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1
    out[3] = p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0


@jit
def normalize(eta, out):
    """
    Write the unit dual quaternion ``|η|⁻¹η = Q/|Q| + ε(B/|Q| − (B·Q)Q/|Q|³)``.

    The dual-number norm of eq. 13 inverted; the printed eq. 15 drops the 1/|Q| factors of
    the dual part (see the notes on the paper). NaN when Q = 0.
    """
    q0, q1, q2, q3, b0, b1, b2, b3 = (eta[0], eta[1], eta[2], eta[3], eta[4], eta[5], eta[6],
                                      eta[7])
    qq = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
    inv = 1.0 / math.sqrt(qq)
    bq = (b0 * q0 + b1 * q1 + b2 * q2 + b3 * q3) / qq
    out[0] = q0 * inv
    out[1] = q1 * inv
    out[2] = q2 * inv
    out[3] = q3 * inv
    out[4] = (b0 - bq * q0) * inv
    out[5] = (b1 - bq * q1) * inv
    out[6] = (b2 - bq * q2) * inv
    out[7] = (b3 - bq * q3) * inv


@jit
def size(eta, inv_l2):
    """
    Return ``‖A + εB‖ = (|A|² + l⁻²|B|²)^½`` (eq. 11); ``inv_l2`` = l⁻², l in metres.

    The solver's step size is this of η_{k+1} − η_k (§12).
    """
    a = 0.0
    b = 0.0
    for k in range(4):
        a += eta[k] * eta[k]
        b += eta[4 + k] * eta[4 + k]
    return math.sqrt(a + inv_l2 * b)


@jit
def cos_minus_sinc_over_square(x, cos_x, sin_x):
    """
    Return ``c(x) = (cos x − sin x / x) / x²`` for x ≥ 0, the factor of Theorems 2 and 3.

    ``cos_x`` and ``sin_x`` are cos x and sin x, which the callers have at hand. c cancels
    badly near 0, where its Taylor series is used (error below 1e-17).
    """
    x2 = x * x
    if x2 < 1e-2:
        return -1.0 / 3.0 + x2 * (1.0 / 30.0 - x2 * (1.0 / 840.0 - x2 * (1.0 / 45360.0)))
    # The compiler may evaluate both branches of a choice; divisors that are never 0 keep
    # 0/0, and the floating-point "invalid" flag that numpy reports as a warning, out of both.
    safe = max(x, 0.1)
    return (cos_x - sin_x / safe) / (safe * safe)


@jit
def exp(theta, out):
    """
    Write ``exp θ = Σ θᵏ/k!`` (eq. 24) of a pure dual quaternion, in closed form (Theorem 2).

    With θ = a + εb, α = |a|, sinc α = sin α/α and c(α) of
    :func:`cos_minus_sinc_over_square`: ``exp θ = cos α + a sinc α + ε(−(a·b) sinc α +
    b sinc α + (a·b) c(α) a)``, eq. 95 without the split into axes; α = 0 (eq. 96, a pure
    translation) needs no special case.
    """
    a0, a1, a2, b0, b1, b2 = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5]
    angle = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    ab = a0 * b0 + a1 * b1 + a2 * b2
    cos_angle, sin_angle = math.cos(angle), math.sin(angle)
    # Divisors that are never 0: see cos_minus_sinc_over_square.
    sinc = sin_angle / (angle if angle > 0.0 else 1.0) if angle > 0.0 else 1.0
    k = ab * cos_minus_sinc_over_square(angle, cos_angle, sin_angle)
    out[0] = cos_angle
    out[1] = a0 * sinc
    out[2] = a1 * sinc
    out[3] = a2 * sinc
    out[4] = -ab * sinc
    out[5] = b0 * sinc + a0 * k
    out[6] = b1 * sinc + a1 * k
    out[7] = b2 * sinc + a2 * k


@jit
def log(eta, out):
    """
    Write the principal logarithm (6 numbers) of a unit dual quaternion (Theorem 3).

    η is first taken with w ≥ 0 (−η is the same pose), so |a| ≤ π/2. With Q = w + u and
    α = atan2(|u|, w) this inverts :func:`exp`: ``a = (α/|u|) u``, ``a·b = −(α/|u|) B_w``,
    ``b = (α/|u|)(B_u − (a·b) c(α) a)``, equal to eq. 99 on unit dual quaternions. The
    identity, pure translations (u = 0) and half turns (w = 0) give no NaN; a half turn has
    two principal values ±π/2 s, and the sign of the input picks one.
    """
    q0, q1, q2, q3, b0, b1, b2, b3 = (eta[0], eta[1], eta[2], eta[3], eta[4], eta[5], eta[6],
                                      eta[7])
    s = math.sqrt(q1 * q1 + q2 * q2 + q3 * q3)
    angle = math.atan2(s, abs(q0))
    ratio = angle / (s if s > 0.0 else 1.0) if s > 0.0 else 1.0
    signed = -ratio if q0 < 0.0 else ratio
    # For a unit Q, cos α = |w| and sin α = |u|: c(α) needs no trigonometric call.
    k = -b0 * signed * cos_minus_sinc_over_square(angle, abs(q0), s) * ratio
    a1, a2, a3 = q1 * signed, q2 * signed, q3 * signed
    out[0] = a1
    out[1] = a2
    out[2] = a3
    out[3] = b1 * signed - a1 * k
    out[4] = b2 * signed - a2 * k
    out[5] = b3 * signed - a3 * k


@jit_noalloc
def velocities_from_twist(phi, w, v):
    """
    Write the velocities of the twist ``φ = ½w + ½εv`` (eq. 32): ``w = 2φ_r``, ``v = 2φ_d``.

    ``phi`` (6) in the basis (i, j, k, εi, εj, εk); ``w`` (3, rad/s) and ``v`` (3, m/s) in the
    frame of φ (the body frame for η⁻¹η̇).
    """
    for k in range(3):
        w[k] = 2.0 * phi[k]
        v[k] = 2.0 * phi[3 + k]


@jit_noalloc
def torque_force_from_wrench(tau, q, p):
    """
    Write the torque and force of the wrench ``τ = 2q + 2εp`` (eq. 33): ``q = ½τ_r``, ``p = ½τ_d``.

    ``tau`` (6) in the basis (i, j, k, εi, εj, εk); ``q`` (3, N m) and ``p`` (3, N) at the
    origin of the frame of τ.
    """
    for k in range(3):
        q[k] = 0.5 * tau[k]
        p[k] = 0.5 * tau[3 + k]


@jit_noalloc
def rotation_matrix(q, out):
    """
    Write the 3×3 matrix R with ``R v = Q v Q̄ / |Q|²`` (the rotation of ``Q/|Q|``).

    Row-major 3×3 ``out``; the sandwich product of §3 written out.
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    out[0, 0] = 1.0 - s * (y * y + z * z)
    out[0, 1] = s * (x * y - w * z)
    out[0, 2] = s * (x * z + w * y)
    out[1, 0] = s * (x * y + w * z)
    out[1, 1] = 1.0 - s * (x * x + z * z)
    out[1, 2] = s * (y * z - w * x)
    out[2, 0] = s * (x * z - w * y)
    out[2, 1] = s * (y * z + w * x)
    out[2, 2] = 1.0 - s * (x * x + y * y)


@jit
def quaternion_from_rotation_matrix(r, out):
    """
    Write the unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method).

    Computed from the largest of 4w², 4x², 4y², 4z², so no branch divides by a small number.
    """
    r00, r01, r02 = r[0, 0], r[0, 1], r[0, 2]
    r10, r11, r12 = r[1, 0], r[1, 1], r[1, 2]
    r20, r21, r22 = r[2, 0], r[2, 1], r[2, 2]
    d0 = 1.0 + r00 + r11 + r22
    d1 = 1.0 + r00 - r11 - r22
    d2 = 1.0 - r00 + r11 - r22
    d3 = 1.0 - r00 - r11 + r22
    if d0 >= d1 and d0 >= d2 and d0 >= d3:
        w, x, y, z = d0, r21 - r12, r02 - r20, r10 - r01
    elif d1 >= d2 and d1 >= d3:
        w, x, y, z = r21 - r12, d1, r01 + r10, r02 + r20
    elif d2 >= d3:
        w, x, y, z = r02 - r20, r01 + r10, d2, r12 + r21
    else:
        w, x, y, z = r10 - r01, r02 + r20, r12 + r21, d3
    scale = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        scale = -scale
    out[0] = w * scale
    out[1] = x * scale
    out[2] = y * scale
    out[3] = z * scale


@jit
def rotate(q, v, out):
    """Write ``Q v Q̄ = (w² − u·u) v + 2(u·v) u + 2w (u × v)`` for Q = w + u (unit)."""
    w, u0, u1, u2 = q[0], q[1], q[2], q[3]
    v0, v1, v2 = v[0], v[1], v[2]
    k = w * w - (u0 * u0 + u1 * u1 + u2 * u2)
    d = 2.0 * (u0 * v0 + u1 * v1 + u2 * v2)
    out[0] = k * v0 + d * u0 + 2.0 * w * (u1 * v2 - u2 * v1)
    out[1] = k * v1 + d * u1 + 2.0 * w * (u2 * v0 - u0 * v2)
    out[2] = k * v2 + d * u2 + 2.0 * w * (u0 * v1 - u1 * v0)


@jit_noalloc
def dual_part(q, t):
    """Return the dual part ``B = ½ t Q`` (4 numbers) of the pose (Q, t) (eq. 21)."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    t0, t1, t2 = t[0], t[1], t[2]
    return (-0.5 * (t0 * q1 + t1 * q2 + t2 * q3), 0.5 * (q0 * t0 + t1 * q3 - t2 * q2),
            0.5 * (q0 * t1 + t2 * q1 - t0 * q3), 0.5 * (q0 * t2 + t0 * q2 - t1 * q1))


@jit_noalloc
def from_quaternion_translation(q, t, out):
    """Write the pose ``η = Q + ½ ε t Q`` (eq. 21): rotation Q (unit), translation t (m)."""
    b0, b1, b2, b3 = dual_part(q, t)
    out[0], out[1], out[2], out[3] = q[0], q[1], q[2], q[3]
    out[4], out[5], out[6], out[7] = b0, b1, b2, b3


@jit_noalloc
def translation_of_parts(q, b):
    """Return the translation ``t = 2 B Q̄`` (eq. 21 solved for t), m, of a unit Q and its B."""
    q0, q1, q2, q3, b0, b1, b2, b3 = q[0], q[1], q[2], q[3], b[0], b[1], b[2], b[3]
    # The vector part of 2 B Q̄ = 2 (w B_v − b0 u − B_v × u).
    return (2.0 * (q0 * b1 - b0 * q1 - (b2 * q3 - b3 * q2)),
            2.0 * (q0 * b2 - b0 * q2 - (b3 * q1 - b1 * q3)),
            2.0 * (q0 * b3 - b0 * q3 - (b1 * q2 - b2 * q1)))


@jit_noalloc
def translation_of(eta):
    """Return the translation of a unit pose (8,) (:func:`translation_of_parts`), m."""
    return translation_of_parts(eta[:4], eta[4:])


@jit
def translation(eta, out):
    """Write the translation of a unit pose (see :func:`translation_of`), m."""
    out[0], out[1], out[2] = translation_of(eta)


@jit
def transform_point(eta, r, out):
    """Write the image ``s = (Q r + 2B) Q̄`` of a body-frame point r under the pose (eq. 23)."""
    t0, t1, t2 = translation_of(eta)
    rotate(eta[:4], r, out)
    out[0] += t0
    out[1] += t1
    out[2] += t2


@jit_noalloc
def retract(q, t, rot, theta, q_out, t_out):
    """
    Write (Q, t) of ``η normalize(1 + θ)``: the solver's retraction (eq. 79, step of eq. 82).

    For θ = α + εβ, normalize(1 + θ) has the quaternion (1, α)/√(1 + |α|²) and moves the
    origin by 2(β + α × β)/(1 + |α|²) in the platform frame (from :func:`normalize` and
    eq. 21). ``rot`` is R(Q); Q is renormalized against rounding drift.
    """
    a0, a1, a2, b0, b1, b2 = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5]
    s2 = 1.0 + a0 * a0 + a1 * a1 + a2 * a2
    s = 1.0 / math.sqrt(s2)
    k = 2.0 / s2
    d0 = k * (b0 + a1 * b2 - a2 * b1)
    d1 = k * (b1 + a2 * b0 - a0 * b2)
    d2 = k * (b2 + a0 * b1 - a1 * b0)
    w, x, y, z = q[0], q[1], q[2], q[3]
    c0, c1, c2 = a0 * s, a1 * s, a2 * s
    nw = w * s - x * c0 - y * c1 - z * c2
    nx = w * c0 + x * s + y * c2 - z * c1
    ny = w * c1 - x * c2 + y * s + z * c0
    nz = w * c2 + x * c1 - y * c0 + z * s
    norm = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q_out[0] = nw * norm
    q_out[1] = nx * norm
    q_out[2] = ny * norm
    q_out[3] = nz * norm
    for i in range(3):
        t_out[i] = t[i] + rot[i, 0] * d0 + rot[i, 1] * d1 + rot[i, 2] * d2


@jit_noalloc
def step_size(q0, t0, q1, t1, inv_l2):
    """
    Return ‖η₁ − η₀‖ (eq. 11) of the poses (Q₀, t₀) and (Q₁, t₁): the Newton stop of §12.

    ``inv_l2`` = l⁻² of the size; the dual parts are B = ½ t Q (eq. 21).
    """
    a0, a1, a2, a3 = dual_part(q0, t0)
    b0, b1, b2, b3 = dual_part(q1, t1)
    f0, f1, f2, f3 = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2], q1[3] - q0[3]
    e0, e1, e2, e3 = b0 - a0, b1 - a1, b2 - a2, b3 - a3
    return math.sqrt(f0 * f0 + f1 * f1 + f2 * f2 + f3 * f3
                     + inv_l2 * (e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3))
