"""
The χ² distribution of integer degrees of freedom, exactly, without scipy.

Fault isolation tests a least-squares residual against the χ² quantile of its redundant
lengths at 1 − P_FA with P_FA as small as 1e-9, where the usual approximations are off by
tens of per cent (Wilson–Hilferty gives 48.2 for the exact 41.4 at two degrees of freedom).
For integer k the survival function has a closed form, and its quantile follows by bisection.
"""

from __future__ import annotations

import math


def survival(x: float, dof: int) -> float:
    """
    Return P(χ²_k > x) for k = ``dof`` ≥ 1: the regularized upper gamma Q(k/2, x/2).

    Even k: e^(−y) Σ_{i<k/2} y^i/i!; odd k: erfc(√y) + e^(−y) Σ_{i<(k−1)/2} y^(i+½)/Γ(i+3/2),
    with y = x/2.
    """
    if x <= 0.0:
        return 1.0
    y = 0.5 * x
    if dof % 2 == 0:
        term = total = math.exp(-y)
        for i in range(1, dof // 2):
            term *= y / i
            total += term
        return total
    total = math.erfc(math.sqrt(y))
    term = math.exp(-y) * math.sqrt(y) / math.gamma(1.5)
    for i in range((dof - 1) // 2):
        total += term
        term *= y / (i + 1.5)
    return total


def quantile(probability: float, dof: int) -> float:
    """Return x with P(χ²_k > x) = ``probability`` (in (0, 1)), k = ``dof`` ≥ 1, to 1e-12."""
    if not 0.0 < probability < 1.0 or dof < 1:
        raise ValueError(f"need 0 < probability < 1 and dof >= 1, got {probability}, {dof}")
    low, high = 0.0, float(dof) + 10.0
    while survival(high, dof) > probability:
        low, high = high, 2.0 * high
    while high - low > 1e-12 * high:
        middle = 0.5 * (low + high)
        if survival(middle, dof) > probability:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)
