"""
Products of 3-vectors on numpy arrays, written once for the numpy modules.

The components lie along ``axis``: the last one for the (..., 3) arrays of the public API, the
first for the component-major (3, N) blocks of the trajectory sampler. Both are written as
component formulas on views, because ``np.cross`` and reductions over a short axis spend most
of their time on axis bookkeeping for these small arrays.
"""

from __future__ import annotations

import numpy as np


def cross(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    """Return a × b of 3-vectors whose components lie along ``axis``, broadcasting the rest."""
    a0, a1, a2 = np.moveaxis(np.asarray(a), axis, 0)
    b0, b1, b2 = np.moveaxis(np.asarray(b), axis, 0)
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=axis)


def dot(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    """Return Σ_k a_k b_k over the components along ``axis`` (any number of them)."""
    rows_a, rows_b = np.moveaxis(np.asarray(a), axis, 0), np.moveaxis(np.asarray(b), axis, 0)
    out = rows_a[0] * rows_b[0]
    for k in range(1, rows_a.shape[0]):
        term = rows_a[k] * rows_b[k]
        if term.shape == out.shape:
            out += term
        else:
            out = out + term
    return out
