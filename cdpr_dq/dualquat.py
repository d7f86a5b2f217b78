"""
Dual-quaternion algebra for poses, twists and wrenches (numpy only).

Conventions
-----------
* A dual quaternion ``η = A + εB`` is an array of shape ``(..., 8)`` ordered
  ``(w, x, y, z, εw, εx, εy, εz)``; quaternions are scalar-first ``(w, x, y, z)``.
* Pure dual quaternions (twists, wrenches, perturbations, Lie derivatives) are 6-vectors in
  the basis ``(i, j, k, εi, εj, εk)`` (paper eq. 46-47); :func:`from_pure` and :func:`to_pure`
  convert.
* The pose with rotation quaternion ``Q`` and translation ``t`` (metres, world frame) is
  ``η = Q + ½ ε t Q`` (eq. 21). Poses compose by :func:`multiply`, right to left.
* Twist ``φ = η⁻¹η̇ = ½w + ½εv`` (eq. 32) with ``w`` (rad/s) and ``v`` (m/s) in the body frame;
  wrench ``τ = 2q + 2εp`` (eq. 33), torque ``q`` (N m) and force ``p`` (N) at the body origin,
  body frame.

Every function broadcasts over the leading axes, so one call handles one pose or a million.
Equation numbers refer to Montgomery-Smith and Shy, "Using dual quaternions in robotics".

"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    'IDENTITY', 'multiply', 'conjugate', 'dual_conjugate', 'inverse', 'unit_inverse', 'norm',
    'size', 'normalize', 'dot', 'from_pure', 'to_pure', 'quaternion_multiply',
    'quaternion_conjugate', 'quaternion_inverse', 'quaternion_norm', 'quaternion_normalize',
    'rotate', 'from_quaternion_translation',
    'to_quaternion_translation', 'rotation', 'translation', 'from_translation', 'from_rotation',
    'rotation_matrix_from_quaternion', 'quaternion_from_rotation_matrix', 'to_matrix',
    'from_matrix', 'transform_points', 'twist_from_velocities', 'velocities_from_twist',
    'wrench_from_torque_force', 'torque_force_from_wrench', 'twist_about_com',
    'wrench_about_com', 'work_rate', 'exp', 'log', 'power', 'slerp', 'lie_difference', 'cross',
    'ltimes', 'rtimes', 'quaternion_from_euler_zyx', 'from_euler_zyx', 'euler_zyx_from_quaternion',
    'quaternion_from_rpy', 'rpy_from_quaternion', 'quaternion_from_rotation_vector',
    'rotation_vector_from_quaternion', 'canonical',
]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
IDENTITY.setflags(write=False)

# Rows of the batch processed at once: keeps the temporaries of the component formulas in
# cache, which is about twice as fast as whole-array temporaries for a million poses.
_BLOCK = 4096

_CONJ = np.array([1.0, -1.0, -1.0, -1.0, 1.0, -1.0, -1.0, -1.0])
_DUAL_CONJ = np.array([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0])
_QCONJ = np.array([1.0, -1.0, -1.0, -1.0])


def _array(x, width: int, name: str) -> np.ndarray:
    """Return ``x`` as a float array whose last axis has ``width`` entries, or raise."""
    arr = np.asarray(x, dtype=float)
    if arr.shape[-1:] != (width,):
        raise ValueError(f'{name} must have shape (..., {width}), got shape {arr.shape}')
    return arr


def _blockwise(kernel, width: int, *arrays: np.ndarray) -> np.ndarray:
    """
    Apply ``kernel(out, *arrays)`` over broadcast leading axes, in cache-sized blocks.

    The kernel sees every array component-first (``x[i]`` is component ``i``), so that each
    component formula runs on contiguous memory for large batches.
    """
    lead = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    count = math.prod(lead)
    out = np.empty(lead + (width,))
    if count <= _BLOCK:
        kernel(np.moveaxis(out, -1, 0), *(np.moveaxis(a, -1, 0) for a in arrays))
        return out
    flat = [np.broadcast_to(a, lead + a.shape[-1:]).reshape(count, a.shape[-1]) for a in arrays]
    flat_out = out.reshape(count, width)
    block_out = np.empty((width, _BLOCK))
    for start in range(0, count, _BLOCK):
        stop = min(start + _BLOCK, count)
        target = block_out[:, :stop - start]
        kernel(target, *(np.ascontiguousarray(a[start:stop].T) for a in flat))
        flat_out[start:stop] = target.T
    return out


# ---------------------------------------------------------------------------------------------
# Products and conjugations
# ---------------------------------------------------------------------------------------------

def _multiply_into(out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    a0, a1, a2, a3, a4, a5, a6, a7 = a
    b0, b1, b2, b3, b4, b5, b6, b7 = b
    out[0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    out[1] = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    out[2] = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    out[3] = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    out[4] = a0 * b4 - a1 * b5 - a2 * b6 - a3 * b7 + a4 * b0 - a5 * b1 - a6 * b2 - a7 * b3
    out[5] = a0 * b5 + a1 * b4 + a2 * b7 - a3 * b6 + a4 * b1 + a5 * b0 + a6 * b3 - a7 * b2
    out[6] = a0 * b6 - a1 * b7 + a2 * b4 + a3 * b5 + a4 * b2 - a5 * b3 + a6 * b0 + a7 * b1
    out[7] = a0 * b7 + a1 * b6 - a2 * b5 + a3 * b4 + a4 * b3 + a5 * b2 - a6 * b1 + a7 * b0


def _multiply_single(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Python floats: one pose costs a few microseconds instead of ~20 for 60 ufunc calls.
    a0, a1, a2, a3, a4, a5, a6, a7 = a.tolist()
    b0, b1, b2, b3, b4, b5, b6, b7 = b.tolist()
    return np.array((
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        a0 * b4 - a1 * b5 - a2 * b6 - a3 * b7 + a4 * b0 - a5 * b1 - a6 * b2 - a7 * b3,
        a0 * b5 + a1 * b4 + a2 * b7 - a3 * b6 + a4 * b1 + a5 * b0 + a6 * b3 - a7 * b2,
        a0 * b6 - a1 * b7 + a2 * b4 + a3 * b5 + a4 * b2 - a5 * b3 + a6 * b0 + a7 * b1,
        a0 * b7 + a1 * b6 - a2 * b5 + a3 * b4 + a4 * b3 + a5 * b2 - a6 * b1 + a7 * b0))


def multiply(a, b) -> np.ndarray:
    """
    Return the dual-quaternion product ``a b`` (composition of poses, right to left).

    With ``a = A1 + εB1`` and ``b = A2 + εB2``: ``a b = A1 A2 + ε(A1 B2 + B1 A2)`` (ε² = 0).

    Parameters
    ----------
    a, b : array_like, shape (..., 8)
        Dual quaternions; leading axes broadcast.

    Returns
    -------
    numpy.ndarray, shape (..., 8)

    """
    a = _array(a, 8, 'a')
    b = _array(b, 8, 'b')
    if a.ndim == 1 and b.ndim == 1:
        return _multiply_single(a, b)
    return _blockwise(_multiply_into, 8, a, b)


def conjugate(eta) -> np.ndarray:
    """Return the conjugate ``η̄ = Ā + εB̄`` (reverses products, eq. 8), shape (..., 8)."""
    return _array(eta, 8, 'eta') * _CONJ


def dual_conjugate(eta) -> np.ndarray:
    """Return the dual conjugate ``η* = A − εB`` (used in eq. 22), shape (..., 8)."""
    return _array(eta, 8, 'eta') * _DUAL_CONJ


def unit_inverse(eta) -> np.ndarray:
    """Return the inverse of a unit dual quaternion, ``η⁻¹ = η̄`` (eq. 10), shape (..., 8)."""
    return conjugate(eta)


def inverse(eta) -> np.ndarray:
    """
    Return the inverse of any dual quaternion with ``Q ≠ 0`` (eq. 9).

    ``η⁻¹ = Q⁻¹ − ε Q⁻¹ B Q⁻¹`` with ``Q⁻¹ = Q̄/|Q|²``.

    Raises
    ------
    ValueError
        If the real part ``Q`` of some entry is zero (no inverse exists).

    """
    eta = _array(eta, 8, 'eta')
    q = eta[..., :4]
    q2 = np.sum(q * q, axis=-1, keepdims=True)
    if np.any(q2 == 0.0):
        raise ValueError('eta has a zero real part Q and no inverse')
    qinv = q * _QCONJ / q2
    out = np.empty(eta.shape)
    out[..., :4] = qinv
    out[..., 4:] = -quaternion_multiply(quaternion_multiply(qinv, eta[..., 4:]), qinv)
    return out


def norm(eta) -> np.ndarray:
    """
    Return the dual-number norm ``|η| = |Q| + ε(B·Q)/|Q|`` (eq. 12-13).

    Returns
    -------
    numpy.ndarray, shape (..., 2)
        ``(real, dual)`` parts of the dual number; the dual part has units of length.

    """
    eta = _array(eta, 8, 'eta')
    q, b = eta[..., :4], eta[..., 4:]
    out = np.empty(eta.shape[:-1] + (2,))
    out[..., 0] = np.sqrt(np.sum(q * q, axis=-1))
    out[..., 1] = np.sum(b * q, axis=-1) / out[..., 0]
    return out


def size(eta, characteristic_length: float = 1.0) -> np.ndarray:
    """
    Return the size ``‖A + εB‖ = (|A|² + l⁻²|B|²)^½`` (eq. 11), shape (...).

    Parameters
    ----------
    eta : array_like, shape (..., 8)
        Dual quaternions; ``B`` in metres.
    characteristic_length : float
        The length scale ``l`` in metres that makes ``B`` (metres) comparable with ``A``.

    """
    eta = _array(eta, 8, 'eta')
    if not characteristic_length > 0.0:
        raise ValueError(f'characteristic_length must be > 0, got {characteristic_length}')
    a, b = eta[..., :4], eta[..., 4:]
    return np.sqrt(np.sum(a * a, axis=-1) + np.sum(b * b, axis=-1) / characteristic_length ** 2)


def _normalize_into(out: np.ndarray, eta: np.ndarray) -> None:
    q0, q1, q2, q3, b0, b1, b2, b3 = eta
    qq = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
    inv = 1.0 / np.sqrt(qq)
    bq = (b0 * q0 + b1 * q1 + b2 * q2 + b3 * q3) / qq
    out[0] = q0 * inv
    out[1] = q1 * inv
    out[2] = q2 * inv
    out[3] = q3 * inv
    out[4] = (b0 - bq * q0) * inv
    out[5] = (b1 - bq * q1) * inv
    out[6] = (b2 - bq * q2) * inv
    out[7] = (b3 - bq * q3) * inv


def _normalize_single(eta: np.ndarray) -> np.ndarray:
    q0, q1, q2, q3, b0, b1, b2, b3 = eta.tolist()
    qq = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
    if qq == 0.0:
        raise ValueError('eta has a zero real part Q and cannot be normalized')
    inv = 1.0 / math.sqrt(qq)
    bq = (b0 * q0 + b1 * q1 + b2 * q2 + b3 * q3) / qq
    return np.array((q0 * inv, q1 * inv, q2 * inv, q3 * inv, (b0 - bq * q0) * inv,
                     (b1 - bq * q1) * inv, (b2 - bq * q2) * inv, (b3 - bq * q3) * inv))


def normalize(eta) -> np.ndarray:
    """
    Return the unit dual quaternion ``|η|⁻¹η`` nearest in direction to ``η``.

    ``|η|⁻¹η = Q/|Q| + ε(B/|Q| − (B·Q)Q/|Q|³)`` with the dual-number norm of eq. 13. (The
    printed eq. 15 drops the ``1/|Q|`` factors on the dual part and is not scale-invariant;
    this form satisfies eq. 16, ``normalize(η1 η2) = normalize(η1) normalize(η2)``.)

    Raises
    ------
    ValueError
        If the real part ``Q`` of some entry is zero.

    """
    eta = _array(eta, 8, 'eta')
    if eta.ndim == 1:
        return _normalize_single(eta)
    if np.any(np.all(eta[..., :4] == 0.0, axis=-1)):
        raise ValueError('eta has a zero real part Q and cannot be normalized')
    return _blockwise(_normalize_into, 8, eta)


def dot(a, b) -> np.ndarray:
    """
    Return the dot product of the components, ``A·C + B·D`` (eq. 48), shape (...).

    Works for dual quaternions (..., 8) and for pure ones as 6-vectors (..., 6) alike.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape[-1:] != b.shape[-1:] or a.shape[-1:] not in ((8,), (6,)):
        raise ValueError(
            f'dot needs two (..., 8) or two (..., 6) arrays, got shapes {a.shape} and {b.shape}')
    return np.einsum('...i,...i->...', a, b)


def from_pure(theta) -> np.ndarray:
    """Return the dual quaternion (..., 8) of a pure one given as a 6-vector (eq. 47)."""
    theta = _array(theta, 6, 'theta')
    out = np.zeros(theta.shape[:-1] + (8,))
    out[..., 1:4] = theta[..., :3]
    out[..., 5:8] = theta[..., 3:]
    return out


def to_pure(eta) -> np.ndarray:
    """Return the imaginary parts ``(i, j, k, εi, εj, εk)`` of ``η`` as a 6-vector (..., 6)."""
    eta = _array(eta, 8, 'eta')
    out = np.empty(eta.shape[:-1] + (6,))
    out[..., :3] = eta[..., 1:4]
    out[..., 3:] = eta[..., 5:8]
    return out


# ---------------------------------------------------------------------------------------------
# Quaternions and 3-vectors
# ---------------------------------------------------------------------------------------------

def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    p0, p1, p2, p3 = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out[..., 0] = p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3
    out[..., 1] = p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2
    out[..., 2] = p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1
    out[..., 3] = p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0
    return out


def quaternion_multiply(p, q) -> np.ndarray:
    """Return the Hamilton product ``p q`` of quaternions (..., 4) (i² = j² = k² = ijk = −1)."""
    p = _array(p, 4, 'p')
    q = _array(q, 4, 'q')
    if p.ndim == 1 and q.ndim == 1:
        p0, p1, p2, p3 = p.tolist()
        q0, q1, q2, q3 = q.tolist()
        return np.array((p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
                         p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
                         p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
                         p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0))
    return _qmul(p, q)


def quaternion_conjugate(q) -> np.ndarray:
    """Return ``q̄ = w − xi − yj − zk``, shape (..., 4)."""
    return _array(q, 4, 'q') * _QCONJ


def quaternion_inverse(q) -> np.ndarray:
    """Return ``q⁻¹ = q̄/|q|²``, shape (..., 4); raises ValueError for ``q = 0``."""
    q = _array(q, 4, 'q')
    q2 = np.sum(q * q, axis=-1, keepdims=True)
    if np.any(q2 == 0.0):
        raise ValueError('quaternion q is zero and has no inverse')
    return q * _QCONJ / q2


def _scaled(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return max |q_i| (..., 1) and q divided by it: squares that neither overflow nor vanish."""
    scale = np.max(np.abs(q), axis=-1, keepdims=True)
    with np.errstate(invalid='ignore', divide='ignore'):
        return scale, q / scale


def quaternion_norm(q) -> np.ndarray:
    """
    Return ``|q| = (w² + x² + y² + z²)^½`` of quaternions (..., 4), shape (...).

    Computed as ``s |q/s|`` with ``s = max |q_i|``, so components from 1e154 (whose squares
    overflow) or below 1e-154 (whose squares vanish) keep their norm; inf only beyond 1.8e308.
    """
    scale, scaled = _scaled(_array(q, 4, 'q'))
    with np.errstate(over='ignore', invalid='ignore'):
        out = scale[..., 0] * np.sqrt(np.sum(scaled * scaled, axis=-1))
    return np.where(scale[..., 0] == 0.0, 0.0, out)


def quaternion_normalize(q) -> np.ndarray:
    """
    Return the unit quaternions ``q/|q|`` (..., 4); NaN where ``q`` is zero or not finite.

    Scaled by the largest component first (see :func:`quaternion_norm`), so that
    ``(1e155, 0, 0, 0)`` gives ``(1, 0, 0, 0)`` and not the ``0`` of ``q/inf``.
    """
    _, scaled = _scaled(_array(q, 4, 'q'))
    with np.errstate(invalid='ignore'):
        return scaled / np.sqrt(np.sum(scaled * scaled, axis=-1, keepdims=True))


def _sandwich_single(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Return the 3×3 matrix of ``v ↦ Q v Q̄`` (``|Q|²`` times a rotation matrix)."""
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return np.array(((ww + xx - yy - zz, 2.0 * (xy - wz), 2.0 * (xz + wy)),
                     (2.0 * (xy + wz), ww - xx + yy - zz, 2.0 * (yz - wx)),
                     (2.0 * (xz - wy), 2.0 * (yz + wx), ww - xx - yy + zz)))


def _translation_single(eta: np.ndarray) -> tuple[float, float, float]:
    q0, q1, q2, q3, b0, b1, b2, b3 = eta.tolist()
    # 2 (q0 B_v − b0 u − B_v × u)
    return (2.0 * (q0 * b1 - b0 * q1 - (b2 * q3 - b3 * q2)),
            2.0 * (q0 * b2 - b0 * q2 - (b3 * q1 - b1 * q3)),
            2.0 * (q0 * b3 - b0 * q3 - (b1 * q2 - b2 * q1)))


def rotate(q, v) -> np.ndarray:
    """
    Return ``Q v Q̄`` for 3-vectors ``v`` (..., 3): ``v`` rotated by the unit quaternion ``q``.

    Uses ``Q v Q̄ = (w² − u·u) v + 2(u·v) u + 2w (u × v)`` with ``Q = w + u``.
    """
    q = _array(q, 4, 'q')
    v = _array(v, 3, 'v')
    if q.ndim == 1:
        return v @ _sandwich_single(*q.tolist()).T
    w, u = q[..., 0:1], q[..., 1:]
    return ((w * w - np.sum(u * u, axis=-1, keepdims=True)) * v
            + 2.0 * np.sum(u * v, axis=-1, keepdims=True) * u + 2.0 * w * _cross3(u, v))


# ---------------------------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------------------------

def from_quaternion_translation(q, t) -> np.ndarray:
    """
    Return the pose ``η = Q + ½ ε t Q`` (eq. 21), shape (..., 8).

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Unit rotation quaternion (body to world).
    t : array_like, shape (..., 3)
        Translation in metres, world frame.

    """
    q = _array(q, 4, 'q')
    t = _array(t, 3, 't')
    if q.ndim == 1 and t.ndim == 1:
        q0, q1, q2, q3 = q.tolist()
        t0, t1, t2 = t.tolist()
        return np.array((q0, q1, q2, q3, -0.5 * (t0 * q1 + t1 * q2 + t2 * q3),
                         0.5 * (q0 * t0 + t1 * q3 - t2 * q2), 0.5 * (q0 * t1 + t2 * q1 - t0 * q3),
                         0.5 * (q0 * t2 + t0 * q2 - t1 * q1)))
    lead = np.broadcast_shapes(q.shape[:-1], t.shape[:-1])
    out = np.empty(lead + (8,))
    out[..., :4] = q
    q0, u = q[..., 0:1], q[..., 1:]
    out[..., 4] = -0.5 * _dot3(t, u)
    out[..., 5:] = 0.5 * (q0 * t + _cross3(t, u))
    return out


def from_translation(t) -> np.ndarray:
    """Return the pure translation ``1 + ½ ε t`` (eq. 21 with Q = 1), shape (..., 8)."""
    t = _array(t, 3, 't')
    out = np.zeros(t.shape[:-1] + (8,))
    out[..., 0] = 1.0
    out[..., 5:] = 0.5 * t
    return out


def from_rotation(q) -> np.ndarray:
    """Return the pure rotation ``Q + ε0`` of a unit quaternion (..., 4), shape (..., 8)."""
    q = _array(q, 4, 'q')
    out = np.zeros(q.shape[:-1] + (8,))
    out[..., :4] = q
    return out


def rotation(eta) -> np.ndarray:
    """Return the rotation quaternion ``Q`` (real part) of the pose, shape (..., 4)."""
    return _array(eta, 8, 'eta')[..., :4].copy()


def translation(eta) -> np.ndarray:
    """Return the translation ``t = 2 B Q̄`` (eq. 21 solved for t) in metres, shape (..., 3)."""
    eta = _array(eta, 8, 'eta')
    if eta.ndim == 1:
        return np.array(_translation_single(eta))
    q0, u = eta[..., 0:1], eta[..., 1:4]
    b0, bv = eta[..., 4:5], eta[..., 5:8]
    return 2.0 * (q0 * bv - b0 * u - _cross3(bv, u))


def to_quaternion_translation(eta) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(q, t)``: rotation quaternion (..., 4) and translation (..., 3) of a pose."""
    return rotation(eta), translation(eta)


def rotation_matrix_from_quaternion(q) -> np.ndarray:
    """
    Return the 3×3 rotation matrix ``R`` with ``R v = Q v Q̄``, shape (..., 3, 3).

    ``q`` need not be exactly unit: the result is that of ``q/|q|``.
    """
    q = _array(q, 4, 'q')
    if q.ndim == 1:
        return _sandwich_single(*q.tolist()) / float(q @ q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1.0 - s * (y * y + z * z)
    out[..., 0, 1] = s * (x * y - w * z)
    out[..., 0, 2] = s * (x * z + w * y)
    out[..., 1, 0] = s * (x * y + w * z)
    out[..., 1, 1] = 1.0 - s * (x * x + z * z)
    out[..., 1, 2] = s * (y * z - w * x)
    out[..., 2, 0] = s * (x * z - w * y)
    out[..., 2, 1] = s * (y * z + w * x)
    out[..., 2, 2] = 1.0 - s * (x * x + y * y)
    return out


def _quaternion_from_rotation_matrix_single(r: np.ndarray) -> np.ndarray:
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    cand = ((1.0 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01),
            (r21 - r12, 1.0 + r00 - r11 - r22, r01 + r10, r02 + r20),
            (r02 - r20, r01 + r10, 1.0 - r00 + r11 - r22, r12 + r21),
            (r10 - r01, r02 + r20, r12 + r21, 1.0 - r00 - r11 + r22))
    best = max(range(4), key=lambda k: cand[k][k])
    q = np.array(cand[best])
    q /= math.sqrt(float(q @ q))
    return -q if q[0] < 0.0 else q


def quaternion_from_rotation_matrix(r) -> np.ndarray:
    """
    Return the unit quaternion (..., 4), ``w ≥ 0``, of rotation matrices (..., 3, 3).

    Each entry is computed from the largest of ``4w², 4x², 4y², 4z²`` (Shepperd's method), so
    no branch divides by a small number.
    """
    r = np.asarray(r, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f'rotation matrix must have shape (..., 3, 3), got shape {r.shape}')
    if r.ndim == 2:
        return _quaternion_from_rotation_matrix_single(r)
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # cand[..., k, :] is 4·(largest component k) times the quaternion.
    cand = np.empty(r.shape[:-2] + (4, 4))
    cand[..., 0, :] = np.stack([1.0 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], -1)
    cand[..., 1, :] = np.stack([r21 - r12, 1.0 + r00 - r11 - r22, r01 + r10, r02 + r20], -1)
    cand[..., 2, :] = np.stack([r02 - r20, r01 + r10, 1.0 - r00 + r11 - r22, r12 + r21], -1)
    cand[..., 3, :] = np.stack([r10 - r01, r02 + r20, r12 + r21, 1.0 - r00 - r11 + r22], -1)
    diag = np.einsum('...kk->...k', cand)
    best = np.argmax(diag, axis=-1)[..., None, None]
    q = np.take_along_axis(cand, best, axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 0:1] < 0.0, -q, q)


def to_matrix(eta) -> np.ndarray:
    """Return the 4×4 homogeneous matrix ``[[R, t], [0, 1]]`` (eq. 4) of poses, (..., 4, 4)."""
    eta = _array(eta, 8, 'eta')
    out = np.zeros(eta.shape[:-1] + (4, 4))
    if eta.ndim == 1:
        out[:3, :3] = rotation_matrix_from_quaternion(eta[:4])
        out[:3, 3] = _translation_single(eta)
        out[3, 3] = 1.0
        return out
    out[..., :3, :3] = rotation_matrix_from_quaternion(eta[..., :4])
    out[..., :3, 3] = translation(eta)
    out[..., 3, 3] = 1.0
    return out


def from_matrix(t) -> np.ndarray:
    """
    Return the unit dual quaternion (..., 8) of 4×4 homogeneous matrices (..., 4, 4).

    The rotation block must be a rotation matrix (orthonormal, det +1); the quaternion is
    chosen with ``w ≥ 0``.
    """
    t = np.asarray(t, dtype=float)
    if t.shape[-2:] != (4, 4):
        raise ValueError(f'homogeneous matrix must have shape (..., 4, 4), got shape {t.shape}')
    return from_quaternion_translation(quaternion_from_rotation_matrix(t[..., :3, :3]),
                                       t[..., :3, 3])


def transform_points(eta, r) -> np.ndarray:
    """
    Return the images ``s = (Q r + 2B) Q̄`` of points ``r`` under the pose (eq. 23).

    Parameters
    ----------
    eta : array_like, shape (..., 8)
        Unit dual quaternion (body to world).
    r : array_like, shape (..., 3)
        Points in metres, body frame; leading axes broadcast with those of ``eta``.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        The points in the world frame.

    """
    eta = _array(eta, 8, 'eta')
    if eta.ndim == 1:
        # One pose, many points: one 3×3 matrix product (the cable-robot hot path).
        r = _array(r, 3, 'r')
        return r @ _sandwich_single(*eta[:4].tolist()).T + _translation_single(eta)
    return rotate(eta[..., :4], r) + translation(eta)


# ---------------------------------------------------------------------------------------------
# Twists and wrenches
# ---------------------------------------------------------------------------------------------

def _pair(a, b, scale: float, names: tuple[str, str]) -> np.ndarray:
    a = _array(a, 3, names[0])
    b = _array(b, 3, names[1])
    out = np.empty(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (6,))
    out[..., :3] = scale * a
    out[..., 3:] = scale * b
    return out


def twist_from_velocities(w, v) -> np.ndarray:
    """
    Return the twist ``φ = ½w + ½εv`` (eq. 32) as a 6-vector (..., 6).

    ``w`` (rad/s) and ``v`` (m/s, the body-frame components of ṫ) are the body-frame angular
    and linear velocities, each (..., 3).
    """
    return _pair(w, v, 0.5, ('w', 'v'))


def velocities_from_twist(phi) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(w, v)``, body-frame angular (rad/s) and linear (m/s) velocity, of a twist."""
    phi = _array(phi, 6, 'phi')
    return 2.0 * phi[..., :3], 2.0 * phi[..., 3:]


def wrench_from_torque_force(q, p) -> np.ndarray:
    """
    Return the wrench ``τ = 2q + 2εp`` (eq. 33) as a 6-vector (..., 6).

    ``q`` torque (N m) and ``p`` force (N) act at the body origin, body frame, each (..., 3).
    """
    return _pair(q, p, 2.0, ('q', 'p'))


def torque_force_from_wrench(tau) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(q, p)``, torque (N m) and force (N) at the body origin, of a wrench."""
    tau = _array(tau, 6, 'tau')
    return 0.5 * tau[..., :3], 0.5 * tau[..., 3:]


def twist_about_com(phi, r0) -> np.ndarray:
    """
    Return the twist about the centre of mass, ``φ0 = φ + ½ ε w × r0`` (eq. 34), (..., 6).

    ``r0`` (..., 3) is the centre of mass in metres, body frame.
    """
    phi = _array(phi, 6, 'phi')
    r0 = _array(r0, 3, 'r0')
    out = np.empty(np.broadcast_shapes(phi.shape[:-1], r0.shape[:-1]) + (6,))
    out[..., :3] = phi[..., :3]
    out[..., 3:] = phi[..., 3:] + _cross3(phi[..., :3], r0)
    return out


def wrench_about_com(tau, r0) -> np.ndarray:
    """
    Return the wrench about the centre of mass, ``τ0 = τ + 2 p × r0`` (eq. 35), (..., 6).

    ``r0`` (..., 3) is the centre of mass in metres, body frame; the force is unchanged and
    the torque becomes ``q + p × r0``.
    """
    tau = _array(tau, 6, 'tau')
    r0 = _array(r0, 3, 'r0')
    out = np.empty(np.broadcast_shapes(tau.shape[:-1], r0.shape[:-1]) + (6,))
    out[..., :3] = tau[..., :3] + _cross3(tau[..., 3:], r0)
    out[..., 3:] = tau[..., 3:]
    return out


def work_rate(tau, phi) -> np.ndarray:
    """Return the power ``τ·φ = q·w + p·v`` in watts (eq. 36), shape (...)."""
    tau = _array(tau, 6, 'tau')
    phi = _array(phi, 6, 'phi')
    return np.einsum('...i,...i->...', tau, phi)


# ---------------------------------------------------------------------------------------------
# Exponential, logarithm and interpolation
# ---------------------------------------------------------------------------------------------

def _sinc(x):
    # numpy's sinc is sin(πx)/(πx) and already handles x = 0 without NaN.
    return np.sinc(x / np.pi)


def _sinc_and_c(x: np.ndarray, cos_x: np.ndarray, sin_x: np.ndarray):
    """
    Return ``sin x / x`` and ``c(x) = (cos x − sin x / x) / x²`` for ``x ≥ 0``.

    ``c`` cancels badly near 0, where its Taylor series is used instead (error < 1e-17).
    """
    x2 = x * x
    small = x2 < 1e-2
    safe = np.where(small, 1.0, x)
    sinc = np.where(x == 0.0, 1.0, sin_x / np.where(x == 0.0, 1.0, x))
    series = -1.0 / 3.0 + x2 * (1.0 / 30.0 - x2 * (1.0 / 840.0 - x2 * (1.0 / 45360.0)))
    return sinc, np.where(small, series, (cos_x - sinc) / (safe * safe))


def _cos_minus_sinc_over_sq_scalar(x: float) -> float:
    x2 = x * x
    if x2 < 1e-2:
        return -1.0 / 3.0 + x2 * (1.0 / 30.0 - x2 * (1.0 / 840.0 - x2 * (1.0 / 45360.0)))
    return (math.cos(x) - math.sin(x) / x) / x2


def _exp_single(theta: np.ndarray) -> np.ndarray:
    # Python floats: ~10x faster than the ufunc path for a single pose.
    a0, a1, a2, b0, b1, b2 = theta.tolist()
    angle = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    ab = a0 * b0 + a1 * b1 + a2 * b2
    sc = math.sin(angle) / angle if angle > 0.0 else 1.0
    k = ab * _cos_minus_sinc_over_sq_scalar(angle)
    return np.array((math.cos(angle), a0 * sc, a1 * sc, a2 * sc, -ab * sc,
                     b0 * sc + a0 * k, b1 * sc + a1 * k, b2 * sc + a2 * k))


def _exp_into(out: np.ndarray, theta: np.ndarray) -> None:
    a0, a1, a2, b0, b1, b2 = theta
    angle = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    ab = a0 * b0 + a1 * b1 + a2 * b2
    cos_angle = np.cos(angle)
    sc, c = _sinc_and_c(angle, cos_angle, np.sin(angle))
    k = ab * c
    out[0] = cos_angle
    out[1] = a0 * sc
    out[2] = a1 * sc
    out[3] = a2 * sc
    out[4] = -ab * sc
    out[5] = b0 * sc + a0 * k
    out[6] = b1 * sc + a1 * k
    out[7] = b2 * sc + a2 * k


def exp(theta) -> np.ndarray:
    """
    Return the exponential ``Σ θᵏ/k!`` (eq. 24) of pure dual quaternions in closed form.

    This is Theorem 2 (eq. 95-96).
    With ``θ = a + εb`` (6-vector), ``α = |a|``, ``sinc α = sin α / α`` and
    ``c(α) = (cos α − sinc α)/α²``::

        exp(θ) = cos α + a sinc α + ε(−(a·b) sinc α + b sinc α + (a·b) c(α) a),

    which is eq. 95 written without the decomposition into ``a`` and ``b`` axes; it covers
    ``w = 0`` (eq. 96, pure translation) by the series of ``sinc`` and ``c`` at 0.

    Parameters
    ----------
    theta : array_like, shape (..., 6)
        Pure dual quaternion; for a constant twist φ, ``exp(t φ)`` is the pose after time t.

    Returns
    -------
    numpy.ndarray, shape (..., 8)
        Unit dual quaternion.

    """
    theta = _array(theta, 6, 'theta')
    if theta.ndim == 1:
        return _exp_single(theta)
    return _blockwise(_exp_into, 8, theta)


def canonical(eta) -> np.ndarray:
    """Return ``±η`` with non-negative real part ``w`` (both represent the same pose)."""
    eta = _array(eta, 8, 'eta')
    return np.where(eta[..., 0:1] < 0.0, -eta, eta)


def _log_single(eta: np.ndarray) -> np.ndarray:
    q0, q1, q2, q3, b0, b1, b2, b3 = eta.tolist()
    if q0 < 0.0:
        q0, q1, q2, q3, b0, b1, b2, b3 = -q0, -q1, -q2, -q3, -b0, -b1, -b2, -b3
    s = math.sqrt(q1 * q1 + q2 * q2 + q3 * q3)
    angle = math.atan2(s, q0)
    ratio = angle / s if s > 0.0 else 1.0
    a1, a2, a3 = q1 * ratio, q2 * ratio, q3 * ratio
    k = -b0 * ratio * _cos_minus_sinc_over_sq_scalar(angle)
    return np.array((a1, a2, a3, (b1 - a1 * k) * ratio, (b2 - a2 * k) * ratio,
                     (b3 - a3 * k) * ratio))


def _log_into(out: np.ndarray, eta: np.ndarray) -> None:
    q0, q1, q2, q3, b0, b1, b2, b3 = eta
    s = np.sqrt(q1 * q1 + q2 * q2 + q3 * q3)
    # The canonical sign (w ≥ 0) is folded into the factor applied to every component.
    angle = np.arctan2(s, np.abs(q0))
    zero = s == 0.0
    # α / sin α; with w ≥ 0 the angle is at most π/2, so this never exceeds π/2.
    ratio = np.where(zero, 1.0, angle / np.where(zero, 1.0, s))
    signed = np.where(q0 < 0.0, -ratio, ratio)
    # For a unit Q: cos α = |w| and sin α = |u|, so no trigonometric call is needed.
    k = -b0 * signed * _sinc_and_c(angle, np.abs(q0), s)[1] * ratio
    out[0] = q1 * signed
    out[1] = q2 * signed
    out[2] = q3 * signed
    out[3] = b1 * signed - out[0] * k
    out[4] = b2 * signed - out[1] * k
    out[5] = b3 * signed - out[2] * k


def log(eta) -> np.ndarray:
    """
    Return the principal logarithm of unit dual quaternions (Theorem 3, eq. 97-99), (..., 6).

    ``η`` is first replaced by ``−η`` where its real part ``w`` is negative (same pose), so
    the rotation part ``a`` has ``|a| ≤ π/2`` (rotation angle ``2|a| ≤ π``). With
    ``α = atan2(|u|, w)`` for ``Q = w + u`` the result inverts :func:`exp` exactly::

        a = (α/|u|) u,   a·b = −(α/|u|) B_w,   b = (α/|u|)(B_u − (a·b) c(α) a),

    which equals eq. 99 on unit dual quaternions. Identity and pure translations (``u = 0``)
    and half turns (``w = 0``) need no special case and give no NaN. A half turn has two
    principal values ``±π/2 s``; the one from the sign of the input is returned.
    """
    eta = _array(eta, 8, 'eta')
    if eta.ndim == 1:
        return _log_single(eta)
    return _blockwise(_log_into, 6, eta)


def power(eta, t) -> np.ndarray:
    """
    Return ``η^t = exp(t log η)`` for unit dual quaternions and real exponents ``t``.

    ``t`` broadcasts against the leading axes of ``eta``; ``η^t`` is the pose reached after
    the fraction ``t`` of the constant-twist screw motion from the identity to ``η``.
    """
    t = np.asarray(t, dtype=float)
    return exp(log(eta) * t[..., None])


def slerp(eta1, eta2, t) -> np.ndarray:
    """
    Return the screw interpolation ``η1 exp(t log(η̄1 η2))`` (eq. 93), shape (..., 8).

    The motion has the constant twist ``log(η̄1 η2)`` (body frame, per unit of ``t``). The
    double-cover sign is chosen so that the real part of ``η̄1 η2`` is non-negative, i.e. the
    shorter way round; at ``t = 1`` the result is ``η2`` or, if that needed the other sign,
    ``−η2`` (the same pose).
    """
    eta1 = _array(eta1, 8, 'eta1')
    eta2 = _array(eta2, 8, 'eta2')
    t = np.asarray(t, dtype=float)
    step = log(multiply(conjugate(eta1), eta2))
    return multiply(eta1, exp(step * t[..., None]))


def lie_difference(eta, eta_r) -> np.ndarray:
    """
    Return the Lie difference ``η △ η_r = ½(η̄_r η − η̄ η_r) = Im(η̄_r η)`` (eq. 43), (..., 6).

    For ``η = η_r (1 + θ)`` with small pure ``θ`` this is ``θ + O(θ²)`` (eq. 44): the
    perturbation of ``η`` from ``η_r`` in the body frame of ``η_r``.
    """
    return to_pure(multiply(conjugate(eta_r), eta))


def cross(alpha, beta) -> np.ndarray:
    """
    Return ``α × β = ½(αβ − βα) = a × c + ε(a × d + b × c)`` (eq. 115), (..., 6).

    ``α = a + εb`` and ``β = c + εd`` are pure dual quaternions as 6-vectors.
    """
    alpha = _array(alpha, 6, 'alpha')
    beta = _array(beta, 6, 'beta')
    a, b = alpha[..., :3], alpha[..., 3:]
    c, d = beta[..., :3], beta[..., 3:]
    out = np.empty(np.broadcast_shapes(alpha.shape, beta.shape))
    out[..., :3] = _cross3(a, c)
    out[..., 3:] = _cross3(a, d) + _cross3(b, c)
    return out


def ltimes(alpha, beta) -> np.ndarray:
    """
    Return the adjoint product ``α ⋉ β = c × a + d × b + ε(c × b)`` (eq. 116), (..., 6).

    ``α = a + εb``, ``β = c + εd``; it satisfies ``(α × β)·γ = α·(γ ⋉ β)`` (eq. 118).
    """
    alpha = _array(alpha, 6, 'alpha')
    beta = _array(beta, 6, 'beta')
    a, b = alpha[..., :3], alpha[..., 3:]
    c, d = beta[..., :3], beta[..., 3:]
    out = np.empty(np.broadcast_shapes(alpha.shape, beta.shape))
    out[..., :3] = _cross3(c, a) + _cross3(d, b)
    out[..., 3:] = _cross3(c, b)
    return out


def rtimes(alpha, beta) -> np.ndarray:
    """
    Return the adjoint product ``α ⋊ β = −β ⋉ α`` (eq. 117), (..., 6).

    It satisfies ``(α × β)·γ = β·(α ⋊ γ)`` (eq. 118).
    """
    return -ltimes(beta, alpha)


# ---------------------------------------------------------------------------------------------
# Euler angles and rotation vectors
# ---------------------------------------------------------------------------------------------

def quaternion_from_euler_zyx(yaw, pitch, roll) -> np.ndarray:
    """
    Return the unit quaternion (..., 4) of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (radians).

    Intrinsic z-y'-x'' Euler angles, the same rotation as REP 103 fixed-axis roll, pitch,
    yaw; the inputs broadcast.
    """
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                             (yaw, pitch, roll)))
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    out = np.empty(yaw.shape + (4,))
    out[..., 0] = cy * cp * cr + sy * sp * sr
    out[..., 1] = cy * cp * sr - sy * sp * cr
    out[..., 2] = cy * sp * cr + sy * cp * sr
    out[..., 3] = sy * cp * cr - cy * sp * sr
    return out


from_euler_zyx = quaternion_from_euler_zyx


def euler_zyx_from_quaternion(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return ``(yaw, pitch, roll)`` in radians with ``R(q) = Rz(yaw) Ry(pitch) Rx(roll)``.

    ``yaw, roll ∈ (−π, π]`` and ``pitch ∈ [−π/2, π/2]``, all from atan2; at gimbal lock
    (pitch = ±π/2) the split between yaw and roll is arbitrary but the rotation is right.
    """
    r = rotation_matrix_from_quaternion(q)
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    pitch = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 2, 1], r[..., 2, 2]))
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    lock = np.hypot(r[..., 0, 0], r[..., 1, 0]) < 1e-9
    yaw = np.where(lock, np.arctan2(-r[..., 0, 1], r[..., 1, 1]), yaw)
    roll = np.where(lock, 0.0, roll)
    return yaw, pitch, roll


def quaternion_from_rpy(roll, pitch, yaw) -> np.ndarray:
    """
    Return the unit quaternion (..., 4) of REP 103 fixed-axis roll (x), pitch (y), yaw (z).

    Roll about world x, then pitch about world y, then yaw about world z:
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``, as in URDF ``rpy`` attributes.
    """
    return quaternion_from_euler_zyx(yaw, pitch, roll)


def rpy_from_quaternion(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return REP 103 ``(roll, pitch, yaw)`` in radians of unit quaternions (..., 4)."""
    yaw, pitch, roll = euler_zyx_from_quaternion(q)
    return roll, pitch, yaw


def quaternion_from_rotation_vector(rotvec) -> np.ndarray:
    """
    Return the unit quaternion (..., 4) of rotation vectors (axis × angle in radians, (..., 3)).

    ``Q = cos(|r|/2) + sin(|r|/2) r/|r|``, NaN-free at ``r = 0``.
    """
    rotvec = _array(rotvec, 3, 'rotvec')
    half = 0.5 * np.sqrt(_dot3(rotvec, rotvec))
    out = np.empty(rotvec.shape[:-1] + (4,))
    out[..., 0] = np.cos(half)
    out[..., 1:] = rotvec * (0.5 * _sinc(half))[..., None]
    return out


def rotation_vector_from_quaternion(q) -> np.ndarray:
    """
    Return the rotation vector (..., 3), angle in ``[0, π]`` times axis, of unit quaternions.

    The sign of ``q`` is made canonical (``w ≥ 0``) first; the angle comes from atan2.
    """
    q = _array(q, 4, 'q')
    q = np.where(q[..., 0:1] < 0.0, -q, q)
    s = np.sqrt(_dot3(q[..., 1:], q[..., 1:]))
    angle = np.arctan2(s, q[..., 0])
    zero = s == 0.0
    ratio = np.where(zero, 2.0, 2.0 * angle / np.where(zero, 1.0, s))
    return q[..., 1:] * ratio[..., None]
