"""
Small dense linear algebra for the kernel: Cholesky, triangular solves, eigenvalues.

numba implements ``numpy.linalg`` through scipy's LAPACK, which is not a runtime dependency;
and for the 6×6 systems of the solver, loops over fixed small sizes compile to a few hundred
instructions, far less than a LAPACK call's overhead. Sizes come from the arrays: numba
compiles a function once per literal integer or boolean argument value, so none is passed.
"""

import math

import numpy as np

from .jit import jit


@jit
def runtime(flag):
    """
    Return the boolean ``flag`` as a run-time value.

    numba compiles a function once for every literal boolean or integer it is called with
    (``f(x, True)`` and ``f(x, False)`` are two compilations, seconds each for the solver),
    and a literal returned stays literal; one read from an array does not.
    """
    box = np.empty(1, dtype=np.bool_)
    box[0] = flag
    return box[0]


@jit
def assign(dst, src):
    """
    Copy the 1-D array ``src`` into ``dst``.

    An explicit loop: ``dst[:] = src`` costs numba dozens of helper compilations (its
    shape-mismatch message), seconds of every cold start.
    """
    for k in range(dst.size):
        dst[k] = src[k]


@jit
def cholesky(a, shift, low):
    """
    Factor the k × k ``a + diag(shift) = L Lᵀ``; return whether it is positive definite.

    ``low`` receives L in its lower triangle (the upper one is left as is). Only the lower
    triangle of ``a`` is read. On failure the factor is incomplete.
    """
    k = a.shape[0]
    for j in range(k):
        s = a[j, j] + shift[j]
        for m in range(j):
            s -= low[j, m] * low[j, m]
        if not s > 0.0:
            return False
        root = math.sqrt(s)
        low[j, j] = root
        inv = 1.0 / root
        for i in range(j + 1, k):
            v = a[i, j]
            for m in range(j):
                v -= low[i, m] * low[j, m]
            low[i, j] = v * inv
    return True


@jit
def cholesky_solve(low, b, x):
    """Solve ``L Lᵀ x = b`` for the factor of :func:`cholesky` (``x`` may alias ``b``)."""
    k = b.size
    for i in range(k):
        v = b[i]
        for m in range(i):
            v -= low[i, m] * x[m]
        x[i] = v / low[i, i]
    for i in range(k - 1, -1, -1):
        v = x[i]
        for m in range(i + 1, k):
            v -= low[m, i] * x[m]
        x[i] = v / low[i, i]


@jit
def cholesky_inverse(low, out):
    """Write ``(L Lᵀ)⁻¹ = L⁻ᵀ L⁻¹`` (symmetric, k × k) from the factor of :func:`cholesky`."""
    k = low.shape[0]
    inv = np.zeros((k, k))
    for i in range(k):
        diagonal = 1.0 / low[i, i]
        inv[i, i] = diagonal
        for j in range(i):
            v = 0.0
            for m in range(j, i):
                v += low[i, m] * inv[m, j]
            inv[i, j] = -v * diagonal
    for i in range(k):
        for j in range(i + 1):
            v = 0.0
            for m in range(i, k):
                v += inv[m, i] * inv[m, j]
            out[i, j] = v
            out[j, i] = v


@jit
def symmetric_eigenvalues(a, out):
    """
    Write the eigenvalues of the symmetric k × k matrix a in ascending order.

    Cyclic Jacobi rotations until the off-diagonal part is below 1e-15 of the whole (at most
    30 sweeps; 6×6 takes 4 to 6); ``a`` is not modified. Eigenvalues of symmetric matrices
    are well conditioned, so this matches LAPACK to rounding.
    """
    k = a.shape[0]
    m = a.copy()
    total = 0.0
    for i in range(k):
        for j in range(k):
            total += m[i, j] * m[i, j]
    for _ in range(30):
        off = 0.0
        for i in range(k):
            for j in range(i + 1, k):
                off += m[i, j] * m[i, j]
        if not off > 1e-30 * total:
            break
        for p in range(k - 1):
            for q in range(p + 1, k):
                apq = m[p, q]
                if apq == 0.0:
                    continue
                theta = (m[q, q] - m[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(k):
                    mrp, mrq = m[r, p], m[r, q]
                    m[r, p] = c * mrp - s * mrq
                    m[r, q] = s * mrp + c * mrq
                for r in range(k):
                    mpr, mqr = m[p, r], m[q, r]
                    m[p, r] = c * mpr - s * mqr
                    m[q, r] = s * mpr + c * mqr
    for i in range(k):
        # Insertion sort: k is 6, and numba's sort costs seconds of compilation.
        value = m[i, i]
        j = i
        while j > 0 and out[j - 1] > value:
            out[j] = out[j - 1]
            j -= 1
        out[j] = value
