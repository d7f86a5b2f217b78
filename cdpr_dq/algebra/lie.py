"""
Lie derivatives of functions of a pose (paper sections 9 and 11, eq. 51-56 and 71-75).

For a function ``g`` of a unit dual quaternion ``η`` and a pure dual quaternion ``θ``
(6-vector in the basis ``β1..β6 = i, j, k, εi, εj, εk``), the Lie derivative is
``L_θ g = d/dr g(η(1 + rθ))`` at ``r = 0`` (eq. 51): the change of ``g`` under a perturbation
``θ`` in the body frame. For a twist ``φ``, ``d/dt g(η) = L_φ g`` (eq. 59).

Two ways to compute them are provided: analytic, from the gradient (eq. 53) and Hessian
(eq. 72) of ``g`` in the 8 components of ``η``, and numerical, by central differences along
``η exp(rθ)`` (which agrees with ``η(1 + rθ)`` to first order and stays on the unit dual
quaternions, so ``g`` need only be defined there), for checking.

Conventions for ``g``: it maps poses ``(..., 8)`` to ``(...)`` (scalar) or ``(..., m)``
(vector) and broadcasts over leading axes. Full Lie derivatives have shape ``(..., 6)`` or
``(..., m, 6)``, second Lie derivatives ``(..., 6, 6)`` or ``(..., m, 6, 6)``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from cdpr_dq.algebra import dualquat as dq

__all__ = [
    'BASIS', 'basis_products', 'directional', 'partial', 'full_numeric',
    'directional_from_gradient', 'full_from_gradient', 'second_from_hessian',
    'hessian_from_second', 'second_numeric',
]

# β1..β6 of eq. 46 as dual quaternions (6, 8).
BASIS = dq.from_pure(np.eye(6))
BASIS.setflags(write=False)
# β_i β_j for all pairs (6, 6, 8), used by the second term of eq. 72.
_BASIS_PAIRS = dq.multiply(BASIS[:, None, :], BASIS[None, :, :])

DEFAULT_STEP = 1e-5
DEFAULT_SECOND_STEP = 1e-4

PoseFunction = Callable[[np.ndarray], np.ndarray]


def basis_products(eta) -> np.ndarray:
    """
    Return the matrix whose columns are ``η β_i`` (i = 1..6), shape (..., 8, 6).

    ``L_θ g = ∂g/∂η · (η θ)`` (eq. 53) is then ``grad @ basis_products(η) @ θ``.
    """
    eta = np.asarray(eta, dtype=float)
    return np.swapaxes(dq.multiply(eta[..., None, :], BASIS), -1, -2)


def _perturbed(eta: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """Return ``η exp(θ_k)`` for a stack of 6-vectors ``thetas`` (k, 6): shape (..., k, 8)."""
    return dq.multiply(eta[..., None, :], dq.exp(thetas))


def _evaluate(g: PoseFunction, poses: np.ndarray, lead: tuple) -> tuple[np.ndarray, bool]:
    """Call ``g`` on poses (lead + (k, 8)); return values as lead + (k, m) and vector flag."""
    values = np.asarray(g(poses), dtype=float)
    base = lead + poses.shape[-2:-1]
    if values.shape == base:
        return values[..., None], False
    if values.shape[:-1] == base:
        return values, True
    raise ValueError(f'g must map poses {poses.shape} to shape {base} or {base} + (m,), '
                     f'got {values.shape}')


def directional(g: PoseFunction, eta, theta, step: float = DEFAULT_STEP) -> np.ndarray:
    """
    Return ``L_θ g`` (eq. 51) by a central difference along ``η exp(±rθ)``.

    Parameters
    ----------
    g : callable
        Function of poses (..., 8) returning (...) or (..., m).
    eta : array_like, shape (..., 8)
        Unit dual quaternion at which to differentiate.
    theta : array_like, shape (6,)
        Direction: pure dual quaternion, body frame.
    step : float
        Finite-difference step ``r``.

    Returns
    -------
    numpy.ndarray, shape (...) or (..., m)

    """
    eta = np.asarray(eta, dtype=float)
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (6,):
        raise ValueError(f'theta must have shape (6,), got shape {theta.shape}')
    values, vector = _evaluate(g, _perturbed(eta, np.stack([step * theta, -step * theta])),
                               eta.shape[:-1])
    out = (values[..., 0, :] - values[..., 1, :]) / (2.0 * step)
    return out if vector else out[..., 0]


def partial(g: PoseFunction, eta, i: int, step: float = DEFAULT_STEP) -> np.ndarray:
    """Return the partial Lie derivative ``L_i g = L_{β_i} g`` (eq. 54), i = 0..5, numerically."""
    if not 0 <= i < 6:
        raise ValueError(f'i must be in 0..5 (basis i, j, k, εi, εj, εk), got {i}')
    return directional(g, eta, np.eye(6)[i], step)


def full_numeric(g: PoseFunction, eta, step: float = DEFAULT_STEP) -> np.ndarray:
    """
    Return the full Lie derivative ``L g = Σ L_i g β_i`` (eq. 55) by central differences.

    ``g`` is called once, on all 12 perturbed poses ``η exp(±r β_i)`` stacked on a new axis.

    Returns
    -------
    numpy.ndarray, shape (..., 6) for scalar g or (..., m, 6) for vector g

    """
    eta = np.asarray(eta, dtype=float)
    steps = np.concatenate([step * np.eye(6), -step * np.eye(6)])
    values, vector = _evaluate(g, _perturbed(eta, steps), eta.shape[:-1])
    out = np.swapaxes((values[..., :6, :] - values[..., 6:, :]) / (2.0 * step), -1, -2)
    return out if vector else out[..., 0, :]


def directional_from_gradient(grad8, eta, theta) -> np.ndarray:
    """
    Return ``L_θ g = ∂g/∂η · (η θ)`` (eq. 53) from the gradient in the 8 components.

    ``grad8`` is (..., 8) for scalar g or (..., m, 8) for vector g; ``theta`` (..., 6).
    """
    grad8 = np.asarray(grad8, dtype=float)
    eta_theta = dq.multiply(eta, dq.from_pure(theta))
    if grad8.ndim > eta_theta.ndim:
        eta_theta = eta_theta[..., None, :]
    return np.einsum('...i,...i->...', grad8, eta_theta)


def full_from_gradient(grad8, eta) -> np.ndarray:
    """
    Return the full Lie derivative ``L_i g = ∂g/∂η · (η β_i)`` (eq. 53, 55) from the gradient.

    Parameters
    ----------
    grad8 : array_like, shape (..., 8) or (..., m, 8)
        ``∂g/∂η_i`` in the component order ``(w, x, y, z, εw, εx, εy, εz)``.
    eta : array_like, shape (..., 8)
        Unit dual quaternion.

    Returns
    -------
    numpy.ndarray, shape (..., 6) or (..., m, 6)

    """
    grad8 = np.asarray(grad8, dtype=float)
    e = basis_products(eta)
    if grad8.ndim > e.ndim - 1:
        e = e[..., None, :, :]
    return np.einsum('...i,...ij->...j', grad8, e)


def second_from_hessian(hess88, grad8, eta) -> np.ndarray:
    """
    Return the second Lie derivatives ``S[i, j] = L_i L_j g`` by eq. 72.

    ``L_θ L_ψ g = (ηψ)·[∂²g/∂η²](ηθ) + ∂g/∂η·(ηθψ)`` with ``θ = β_i``, ``ψ = β_j``; here
    ``L_θ L_ψ g`` means ``L_θ`` applied to the function ``L_ψ g``.

    Parameters
    ----------
    hess88 : array_like, shape (..., 8, 8) or (..., m, 8, 8)
        Symmetric Hessian in the 8 components.
    grad8 : array_like, shape (..., 8) or (..., m, 8)
        Gradient in the 8 components.
    eta : array_like, shape (..., 8)
        Unit dual quaternion.

    Returns
    -------
    numpy.ndarray, shape (..., 6, 6) or (..., m, 6, 6)
        Not symmetric in general (eq. 73); see :func:`hessian_from_second`.

    """
    hess88 = np.asarray(hess88, dtype=float)
    grad8 = np.asarray(grad8, dtype=float)
    eta = np.asarray(eta, dtype=float)
    e = basis_products(eta)
    pairs = dq.multiply(eta[..., None, None, :], _BASIS_PAIRS)
    if grad8.ndim > eta.ndim:
        e = e[..., None, :, :]
        pairs = pairs[..., None, :, :, :]
    first = np.einsum('...ai,...ab,...bj->...ij', e, hess88, e)
    second = np.einsum('...a,...ija->...ij', grad8, pairs)
    return first + second


def hessian_from_second(second) -> np.ndarray:
    """
    Return the symmetric Hessian ``½(L_i L_j g + L_j L_i g)`` (eq. 75), shape (..., 6, 6).

    It is the Hessian in ``θ`` of ``g(normalize(η(1 + θ)))`` at ``θ = 0`` (eq. 74-75).
    """
    second = np.asarray(second, dtype=float)
    if second.shape[-2:] != (6, 6):
        raise ValueError(f'second must have shape (..., 6, 6), got shape {second.shape}')
    return 0.5 * (second + np.swapaxes(second, -1, -2))


def second_numeric(g: PoseFunction, eta, step: float = DEFAULT_SECOND_STEP) -> np.ndarray:
    """
    Return ``S[i, j] = L_i L_j g`` by central differences, for checking eq. 72.

    ``S[i, j] = ∂²/∂r∂s g(η exp(r β_i) exp(s β_j))`` at ``r = s = 0``: the inner
    perturbation is the one ``L_j`` differentiates. ``g`` is called once, on 144 poses.

    Returns
    -------
    numpy.ndarray, shape (..., 6, 6) or (..., m, 6, 6)

    """
    eta = np.asarray(eta, dtype=float)
    signs = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    outer = dq.exp(step * signs[:, 0, None, None] * np.eye(6)[None, :, :])      # (4, 6, 8)
    inner = dq.exp(step * signs[:, 1, None, None] * np.eye(6)[None, :, :])      # (4, 6, 8)
    steps = dq.multiply(outer[:, :, None, :], inner[:, None, :, :])             # (4, 6, 6, 8)
    poses = dq.multiply(eta[..., None, :], steps.reshape(144, 8))
    values, vector = _evaluate(g, poses, eta.shape[:-1])
    values = values.reshape(eta.shape[:-1] + (4, 6, 6, values.shape[-1]))
    mixed = (values[..., 0, :, :, :] - values[..., 1, :, :, :] - values[..., 2, :, :, :]
             + values[..., 3, :, :, :]) / (4.0 * step * step)
    out = np.moveaxis(mixed, -1, -3)
    return out if vector else out[..., 0, :, :]
