"""
Independent constructions of the cable models, to check the kernel's closed forms against.

Plain numpy, sharing no code with :mod:`cdpr_dq.kernel.cables`: a cable over a swivelling
pulley found by a brute-force search over the pulley's swivel angle and the tangent point,
used by ``cdpr-dq bench models`` and by the tests.
"""

import math

import numpy as np

SWIVEL_STEPS = 721
"""Swivel angles γ of the coarse grid over [−π, π]."""

WRAP_STEPS = 541
"""Wrap angles ψ of the coarse grid over [0, 1.5π]."""

CANDIDATES = 8
"""Best coarse grid points refined."""

ZOOMS = 18
"""Refinements of each candidate, each shrinking its window by 5."""

HIT_TOLERANCE = 1e-10
"""Largest miss distance (m) of a refined tangent ray counted as passing through the point."""


def brute_force_length(a: np.ndarray, z: np.ndarray, r: float, p: np.ndarray) -> float:
    """
    Return the length of the cable from a (arriving along z) over its pulley to p, m.

    Independent of the kernel's closed form: the pulley plane at every swivel angle γ about
    z, the cable wrapped by ψ from a and leaving along the circle's tangent there; the
    configurations whose tangent ray passes through p are found on a (γ, ψ) grid and refined
    by zooming in, and the shortest, r ψ + the distance along the ray, is returned.

    Parameters
    ----------
    a : (3,) array
        Where the cable enters the pulley, m, world frame.
    z : (3,) array
        Swivel axis: the direction the cable arrives in (any length > 0).
    r : float
        Pulley radius, m, > 0.
    p : (3,) array
        The platform anchor, m, world frame, outside the pulley circle.

    Raises
    ------
    ValueError
        When no tangent ray passes through p (p inside the circle, or a grid too coarse).

    """
    a, p = np.asarray(a, dtype=float), np.asarray(p, dtype=float)
    z = np.asarray(z, dtype=float) / np.linalg.norm(z)
    e1 = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(z, e1)

    def rays(gamma, psi):
        gamma, psi = np.broadcast_arrays(gamma, psi)
        u = np.cos(gamma)[..., None] * e1 + np.sin(gamma)[..., None] * e2
        tangent = r * (u - np.cos(psi)[..., None] * u + np.sin(psi)[..., None] * z)
        direction = np.sin(psi)[..., None] * u + np.cos(psi)[..., None] * z
        w = p - a - tangent
        along = np.einsum('...i,...i->...', w, direction)
        miss = np.linalg.norm(w - along[..., None] * direction, axis=-1)
        return np.where(along > 0, miss, np.inf), r * psi + along

    gammas = np.linspace(-math.pi, math.pi, SWIVEL_STEPS)[:, None]
    psis = np.linspace(0.0, 1.5 * math.pi, WRAP_STEPS)[None, :]
    miss, _ = rays(gammas, psis)
    found = []
    for flat in np.argsort(miss, axis=None)[:CANDIDATES]:
        k, j = np.unravel_index(flat, miss.shape)
        centre = np.array([gammas[k, 0], psis[0, j]])
        width = np.array([gammas[1, 0] - gammas[0, 0], psis[0, 1] - psis[0, 0]])
        for _ in range(ZOOMS):
            grid = [np.linspace(c - w, c + w, 21) for c, w in zip(centre, width)]
            miss_local, _ = rays(grid[0][:, None], grid[1][None, :])
            k, j = np.unravel_index(np.argmin(miss_local), miss_local.shape)
            centre = np.array([grid[0][k], grid[1][j]])
            width *= 0.2
        miss_end, length = rays(centre[0], centre[1])
        if miss_end < HIT_TOLERANCE:
            found.append(float(length))
    if not found:
        raise ValueError('no tangent ray of the pulley passes through the point')
    return min(found)
