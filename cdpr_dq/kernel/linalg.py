"""
Small dense linear algebra for the kernel: L D Lᵀ factors, triangular solves, eigenvalues.

numba implements ``numpy.linalg`` through scipy's LAPACK, which is not a runtime dependency;
and for the 6×6 systems of the solver, loops over fixed small sizes compile to a few hundred
instructions, far less than a LAPACK call's overhead. Sizes come from the arrays: numba
compiles a function once per literal integer or boolean argument value, so none is passed.
"""

import math

import numpy as np

from .jit import jit_inline_noalloc, jit_noalloc


@jit_noalloc
def runtime(flag):
    """
    Return the boolean ``flag`` as a run-time value.

    numba compiles a function once for every literal boolean or integer it is called with
    (``f(x, True)`` and ``f(x, False)`` are two compilations, seconds each for the solver),
    and a literal returned stays literal; ``bool(flag)`` is typed as a plain bool.
    """
    return bool(flag)


@jit_noalloc
def assign(dst, src):
    """
    Copy the 1-D array ``src`` into ``dst``.

    An explicit loop: ``dst[:] = src`` costs numba dozens of helper compilations (its
    shape-mismatch message), seconds of every cold start.
    """
    for k in range(dst.size):
        dst[k] = src[k]


@jit_inline_noalloc
def mirror_upper(a):
    """Copy the upper triangle of the square ``a`` onto its lower one (a symmetric a)."""
    k = a.shape[0]
    for r in range(1, k):
        for c in range(r):
            a[r, c] = a[c, r]


@jit_inline_noalloc
def ldl(a, shift, factor):
    """
    Factor the k × k ``a + diag(shift) = L D Lᵀ``; return whether it is positive definite.

    L is unit lower triangular and D = diag(d) (the square-root-free Cholesky factorization;
    Golub & Van Loan §4.1.2). ``factor`` receives L below its diagonal and 1/d_j on it; its
    upper triangle holds d_j L_ij at (j, i), the products the next columns subtract. Only the
    lower triangle of ``a`` is read. Positive definite exactly when every d_j > 0, as for
    L Lᵀ (d_j is the square of its diagonal). No square roots, and one division a column: in
    the solver's iteration, the Cholesky factor's chain of square roots and divisions, and
    the solves' divisions by its diagonal, were a third of a warm solve (2026-12-24). On
    failure the factor is incomplete.
    """
    k = a.shape[0]
    for j in range(k):
        d = a[j, j] + shift[j]
        for m in range(j):
            d -= factor[j, m] * factor[m, j]
        if not d > 0.0:
            return False
        inverse = 1.0 / d
        factor[j, j] = inverse
        for i in range(j + 1, k):
            v = a[i, j]
            for m in range(j):
                v -= factor[i, m] * factor[m, j]
            factor[j, i] = v
            factor[i, j] = v * inverse
    return True


@jit_inline_noalloc
def ldl_solve(factor, b, x):
    """
    Solve ``L D Lᵀ x = b`` for the factor of :func:`ldl` (``x`` may alias ``b``).

    L y = b forward, then Lᵀ x = D⁻¹ y backward; each sum ends with the newest unknown, so
    that the next one waits for a multiplication and a subtraction only.
    """
    k = b.size
    for i in range(k):
        v = b[i]
        for m in range(i):
            v -= factor[i, m] * x[m]
        x[i] = v
    for i in range(k - 1, -1, -1):
        v = x[i] * factor[i, i]
        for m in range(k - 1, i, -1):
            v -= factor[m, i] * x[m]
        x[i] = v


@jit_noalloc
def ldl_inverse(factor, out):
    """
    Write ``(L D Lᵀ)⁻¹ = L⁻ᵀ D⁻¹ L⁻¹`` (symmetric, k × k) from the factor of :func:`ldl`.

    The unit lower triangular L⁻¹ is formed below the diagonal of ``out`` and the product
    overwrites it in place: row i of the product needs the rows of L⁻¹ from i on, the ones
    not yet overwritten.
    """
    k = factor.shape[0]
    inv = out
    for i in range(k):
        for j in range(i):
            v = factor[i, j]
            for m in range(j + 1, i):
                v += factor[i, m] * inv[m, j]
            inv[i, j] = -v
    for i in range(k):
        for j in range(i + 1):
            v = factor[i, i] * (inv[i, j] if i > j else 1.0)
            for m in range(i + 1, k):
                v += inv[m, i] * factor[m, m] * inv[m, j]
            out[i, j] = v
            out[j, i] = v


EPSILON = float(np.finfo(np.float64).eps)
"""Machine epsilon: off-diagonal entries below it relative to their neighbours count as 0."""


@jit_noalloc
def tridiagonalize(a, diagonal, off, work):
    """
    Reduce the symmetric k × k ``a`` to tridiagonal form by Householder reflections.

    Writes the diagonal (k) and the off-diagonal ``off`` (k, ``off[i]`` below the diagonal in
    row i + 1, the last one 0) of Qᵀ a Q; ``a`` is not modified, ``work`` (k × k) is scratch.
    Eigenvalues only: Q is not formed (Golub & Van Loan §8.3.1, rows reduced from the last).
    """
    k = a.shape[0]
    m = work
    e = off  # e[i] is off[i - 1] until the shift at the end
    for i in range(k):
        e[i] = 0.0
        for j in range(k):
            m[i, j] = a[i, j]
    for i in range(k - 1, 0, -1):
        last = i - 1
        h = 0.0
        scale = 0.0
        for j in range(i):
            scale += abs(m[i, j])
        if last == 0 or scale == 0.0:
            e[i] = m[i, last]
        else:
            for j in range(i):
                m[i, j] /= scale
                h += m[i, j] * m[i, j]
            f = m[i, last]
            g = -math.sqrt(h) if f >= 0.0 else math.sqrt(h)
            e[i] = scale * g
            h -= f * g
            m[i, last] = f - g
            f = 0.0
            for j in range(i):
                g = 0.0
                for c in range(j + 1):
                    g += m[j, c] * m[i, c]
                for c in range(j + 1, i):
                    g += m[c, j] * m[i, c]
                e[j] = g / h
                f += e[j] * m[i, j]
            half = f / (h + h)
            for j in range(i):
                f = m[i, j]
                g = e[j] - half * f
                e[j] = g
                for c in range(j + 1):
                    m[j, c] -= f * e[c] + g * m[i, c]
    for i in range(k):
        diagonal[i] = m[i, i]
    for i in range(k - 1):
        off[i] = e[i + 1]
    off[k - 1] = 0.0


@jit_noalloc
def symmetric_eigenvalues(a, out, work):
    """
    Write the eigenvalues of the symmetric k × k matrix a in ascending order.

    :func:`tridiagonalize`, then the implicit-shift QL iteration with Wilkinson shifts on the
    tridiagonal matrix (tql1; Golub & Van Loan §8.3.5), at most 60 sweeps per eigenvalue; ``a``
    is not modified. Backward stable, so it matches LAPACK to rounding (absolute errors of
    order ε‖a‖). The tridiagonal matrix is scaled to entries of at most 1 first, so that the
    rotations' (f² + g²)^½ cannot overflow and need no ``hypot`` (which took half the time).
    For 6×6, 0.9 µs where the cyclic Jacobi method it replaced took 3.8 (of a 20 µs estimate).
    ``work`` ((k + 1) × k) is scratch.
    """
    k = a.shape[0]
    d = out
    e = work[k]
    tridiagonalize(a, d, e, work[:k])
    scale = 0.0
    for i in range(k):
        scale = max(scale, abs(d[i]), abs(e[i]))
    if scale == 0.0:
        return
    for i in range(k):
        d[i] /= scale
        e[i] /= scale
    for first in range(k):
        for _ in range(60):
            split = first
            while split < k - 1 and abs(e[split]) > EPSILON * (abs(d[split]) + abs(d[split + 1])):
                split += 1
            if split == first:
                break
            g = (d[first + 1] - d[first]) / (2.0 * e[first])
            r = math.hypot(g, 1.0)
            g = d[split] - d[first] + e[first] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            deflated = False
            for i in range(split - 1, first - 1, -1):
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)
                e[i + 1] = r
                if r == 0.0:
                    # An underflowed rotation: the matrix splits here, start over.
                    d[i + 1] -= p
                    e[split] = 0.0
                    deflated = True
                    break
                inverse = 1.0 / r
                s = f * inverse
                c = g * inverse
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
            if deflated:
                continue
            d[first] -= p
            e[first] = g
            e[split] = 0.0
    for i in range(k):
        d[i] *= scale
    for i in range(1, k):
        # Insertion sort: k is 6, and numba's sort costs seconds of compilation.
        value = d[i]
        j = i
        while j > 0 and d[j - 1] > value:
            d[j] = d[j - 1]
            j -= 1
        d[j] = value
