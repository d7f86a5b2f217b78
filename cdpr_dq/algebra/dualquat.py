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

The products, normalization, exp, log and the pose conversions are those of the compiled
kernel (:mod:`cdpr_dq.kernel.dq`, one implementation each), run as numpy generalized
ufuncs: numpy broadcasts and loops in C, the kernel computes one value per call.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from cdpr_dq.algebra import vectors
from cdpr_dq.kernel import dq as kernel
from cdpr_dq.kernel.gufunc import gufunc, into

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
    'rotation_vector_from_quaternion', 'canonical', 'prepare',
]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
IDENTITY.setflags(write=False)

_CONJ = np.array([1.0, -1.0, -1.0, -1.0, 1.0, -1.0, -1.0, -1.0])
_DUAL_CONJ = np.array([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0])
_QCONJ = np.array([1.0, -1.0, -1.0, -1.0])


def _array(x, width: int, name: str) -> np.ndarray:
    """Return ``x`` as a float array whose last axis has ``width`` entries, or raise."""
    arr = np.asarray(x, dtype=float)
    if arr.shape[-1:] != (width,):
        raise ValueError(f'{name} must have shape (..., {width}), got shape {arr.shape}')
    return arr


# The gufunc bodies: one kernel call each (numba compiles them once, cached on disk).

def _multiply(a, b, out):
    kernel.multiply(a, b, out)


def _quaternion_multiply(p, q, out):
    kernel.quaternion_multiply(p, q, out)


def _normalize(eta, out):
    kernel.normalize(eta, out)


def _rotate(q, v, out):
    kernel.rotate(q, v, out)


def _transform_point(eta, r, out):
    kernel.transform_point(eta, r, out)


def _from_quaternion_translation(q, t, out):
    kernel.from_quaternion_translation(q, t, out)


def _translation(eta, out):
    kernel.translation(eta, out)


def _rotation_matrix(q, out):
    kernel.rotation_matrix(q, out)


def _quaternion_from_rotation_matrix(r, out):
    kernel.quaternion_from_rotation_matrix(r, out)


def _exp(theta, out):
    kernel.exp(theta, out)


def _log(eta, out):
    kernel.log(eta, out)


def _velocities_from_twist(phi, out):
    kernel.velocities_from_twist(phi, out[:3], out[3:])


def _torque_force_from_wrench(tau, out):
    kernel.torque_force_from_wrench(tau, out[:3], out[3:])


_V, _M = 'float64[:]', 'float64[:, :]'
# name: (argument types, layout); a layout without '->' writes into its last argument.
_GUFUNCS = {
    '_multiply': ((_V, _V, _V), '(n),(n)->(n)'),
    '_quaternion_multiply': ((_V, _V, _V), '(n),(n)->(n)'),
    '_normalize': ((_V, _V), '(n)->(n)'),
    '_rotate': ((_V, _V, _V), '(n),(m)->(m)'),
    '_transform_point': ((_V, _V, _V), '(n),(m)->(m)'),
    '_from_quaternion_translation': ((_V, _V, _V), '(n),(m),(k)'),
    '_translation': ((_V, _V), '(n),(m)'),
    '_rotation_matrix': ((_V, _M), '(n),(m,m)'),
    '_quaternion_from_rotation_matrix': ((_M, _V), '(m,m),(n)'),
    '_exp': ((_V, _V), '(n),(m)'),
    '_log': ((_V, _V), '(n),(m)'),
    '_velocities_from_twist': ((_V, _V), '(n)->(n)'),
    '_torque_force_from_wrench': ((_V, _V), '(n)->(n)'),
}


@functools.cache
def _gufunc(name: str) -> np.ufunc:
    """Return the numpy gufunc of one body above (:func:`cdpr_dq.kernel.gufunc.gufunc`)."""
    return gufunc(globals()[name], *_GUFUNCS[name])


def prepare() -> float:
    """
    Compile or load every compiled operation of this module now; return the seconds it took.

    They are compiled on first use otherwise (about a second each from an empty cache, then
    loaded from it): a node calls this before its first timer tick or message.
    """
    start = time.perf_counter()
    for name in _GUFUNCS:
        _gufunc(name)
    return time.perf_counter() - start


def _into(name: str, shape: tuple, *arrays: tuple) -> np.ndarray:
    """Run a writing gufunc (:func:`cdpr_dq.kernel.gufunc.into`) of one body above."""
    return into(_gufunc(name), shape, *arrays)


# ---------------------------------------------------------------------------------------------
# Products and conjugations
# ---------------------------------------------------------------------------------------------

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
    return _gufunc('_multiply')(_array(a, 8, 'a'), _array(b, 8, 'b'))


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
    if np.any(np.all(eta[..., :4] == 0.0, axis=-1)):
        raise ValueError('eta has a zero real part Q and cannot be normalized')
    return _gufunc('_normalize')(eta)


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

def quaternion_multiply(p, q) -> np.ndarray:
    """Return the Hamilton product ``p q`` of quaternions (..., 4) (i² = j² = k² = ijk = −1)."""
    return _gufunc('_quaternion_multiply')(_array(p, 4, 'p'), _array(q, 4, 'q'))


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


def rotate(q, v) -> np.ndarray:
    """
    Return ``Q v Q̄`` for 3-vectors ``v`` (..., 3): ``v`` rotated by the unit quaternion ``q``.

    Uses ``Q v Q̄ = (w² − u·u) v + 2(u·v) u + 2w (u × v)`` with ``Q = w + u``.
    """
    return _gufunc('_rotate')(_array(q, 4, 'q'), _array(v, 3, 'v'))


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
    return _into('_from_quaternion_translation', (8,), (_array(q, 4, 'q'), 1),
                 (_array(t, 3, 't'), 1))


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
    return _into('_translation', (3,), (_array(eta, 8, 'eta'), 1))


def to_quaternion_translation(eta) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(q, t)``: rotation quaternion (..., 4) and translation (..., 3) of a pose."""
    return rotation(eta), translation(eta)


def rotation_matrix_from_quaternion(q) -> np.ndarray:
    """
    Return the 3×3 rotation matrix ``R`` with ``R v = Q v Q̄``, shape (..., 3, 3).

    ``q`` need not be exactly unit: the result is that of ``q/|q|``.
    """
    return _into('_rotation_matrix', (3, 3), (_array(q, 4, 'q'), 1))


def quaternion_from_rotation_matrix(r) -> np.ndarray:
    """
    Return the unit quaternion (..., 4), ``w ≥ 0``, of rotation matrices (..., 3, 3).

    Each entry is computed from the largest of ``4w², 4x², 4y², 4z²`` (Shepperd's method), so
    no branch divides by a small number.
    """
    r = np.asarray(r, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f'rotation matrix must have shape (..., 3, 3), got shape {r.shape}')
    return _into('_quaternion_from_rotation_matrix', (4,), (r, 2))


def to_matrix(eta) -> np.ndarray:
    """Return the 4×4 homogeneous matrix ``[[R, t], [0, 1]]`` (eq. 4) of poses, (..., 4, 4)."""
    eta = _array(eta, 8, 'eta')
    out = np.zeros(eta.shape[:-1] + (4, 4))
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
    return _gufunc('_transform_point')(_array(eta, 8, 'eta'), _array(r, 3, 'r'))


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
    """
    Return ``(w, v)`` of the twist ``φ = ½w + ½εv`` (eq. 32), each (..., 3).

    Angular (rad/s) and linear (m/s) velocity in the frame of φ (the body frame for η⁻¹η̇).
    """
    velocities = _gufunc('_velocities_from_twist')(_array(phi, 6, 'phi'))
    return velocities[..., :3], velocities[..., 3:]


def wrench_from_torque_force(q, p) -> np.ndarray:
    """
    Return the wrench ``τ = 2q + 2εp`` (eq. 33) as a 6-vector (..., 6).

    ``q`` torque (N m) and ``p`` force (N) act at the body origin, body frame, each (..., 3).
    """
    return _pair(q, p, 2.0, ('q', 'p'))


def torque_force_from_wrench(tau) -> tuple[np.ndarray, np.ndarray]:
    """
    Return ``(q, p)`` of the wrench ``τ = 2q + 2εp`` (eq. 33), each (..., 3).

    Torque (N m) and force (N) at the origin of the frame of τ (the body origin).
    """
    torque_force = _gufunc('_torque_force_from_wrench')(_array(tau, 6, 'tau'))
    return torque_force[..., :3], torque_force[..., 3:]


def twist_about_com(phi, r0) -> np.ndarray:
    """
    Return the twist about the centre of mass, ``φ0 = φ + ½ ε w × r0`` (eq. 34), (..., 6).

    ``r0`` (..., 3) is the centre of mass in metres, body frame.
    """
    phi = _array(phi, 6, 'phi')
    r0 = _array(r0, 3, 'r0')
    out = np.empty(np.broadcast_shapes(phi.shape[:-1], r0.shape[:-1]) + (6,))
    out[..., :3] = phi[..., :3]
    out[..., 3:] = phi[..., 3:] + vectors.cross(phi[..., :3], r0)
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
    out[..., :3] = tau[..., :3] + vectors.cross(tau[..., 3:], r0)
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
    return _into('_exp', (8,), (_array(theta, 6, 'theta'), 1))


def canonical(eta) -> np.ndarray:
    """Return ``±η`` with non-negative real part ``w`` (both represent the same pose)."""
    eta = _array(eta, 8, 'eta')
    return np.where(eta[..., 0:1] < 0.0, -eta, eta)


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
    return _into('_log', (6,), (_array(eta, 8, 'eta'), 1))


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
    out[..., :3] = vectors.cross(a, c)
    out[..., 3:] = vectors.cross(a, d) + vectors.cross(b, c)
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
    out[..., :3] = vectors.cross(c, a) + vectors.cross(d, b)
    out[..., 3:] = vectors.cross(c, b)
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
    half = 0.5 * np.sqrt(vectors.dot(rotvec, rotvec))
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
    s = np.sqrt(vectors.dot(q[..., 1:], q[..., 1:]))
    angle = np.arctan2(s, q[..., 0])
    zero = s == 0.0
    ratio = np.where(zero, 2.0, 2.0 * angle / np.where(zero, 1.0, s))
    return q[..., 1:] * ratio[..., None]
