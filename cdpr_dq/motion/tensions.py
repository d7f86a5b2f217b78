"""
Cable tensions for a wanted platform wrench: the tension distribution.

Sign convention.  The actuator forces f of eq. (64) are defined by the power f·ℓ̇ they put
into the robot (eq. 65), and their wrench on the platform is τ = Λᵀ f (eq. 68-69).  A cable in
tension t ≥ 0 pulls the platform toward its frame anchor: when the cable pays out (ℓ̇ > 0) the
platform moves away from the anchor against the pull, so the cable's power is −t ℓ̇, that is
f = −t.  Hence the wrench of tensions t is −Λᵀ t, and a wanted wrench τ needs Λᵀ t = −τ.

With n cables there are n − 6 degrees of redundancy.  :func:`distribute` returns, for each
sample, the tensions of minimum Euclidean norm with −Λᵀ t = τ and t_min ≤ t ≤ t_max, or flags
the sample infeasible.  It writes t = t_p + N λ (t_p the least-norm solution, N an orthonormal
basis of the null space of Λᵀ), so the problem becomes the projection of λ = 0 onto the polytope
t_min − t_p ≤ N λ ≤ t_max − t_p; samples whose t_p is within the bounds are done.  The others
are solved exactly, either way:

* batches: the projection is the least-norm point of the affine subspace spanned by its active
  constraints, of which at most n − 6 are independent, so every such candidate is evaluated at
  once (vectorised over samples) and the feasible one of least norm kept; along a trajectory
  most samples first try the active set of a neighbour and keep it where it passes the KKT test.
  The work grows combinatorially with n − 6, which is small for real robots (2 for 8 cables);
* a few samples: the dual active-set method of Goldfarb and Idnani, one sample at a time.

The tensions of a motion (inverse dynamics, then this distribution) are in
:mod:`cdpr_dq.motion.feedforward`, the controllers that close the loop on the cable lengths
in :mod:`cdpr_dq.motion.control`. Numpy only.
"""

import math
from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations, product
from operator import mul
from typing import Any, Optional, Tuple

import numpy as np


CHUNK = 2048
SEED_SPACING = 8
SINGLE_SAMPLES = 4


@dataclass(frozen=True)
class TensionDistribution:
    """
    Result of :func:`distribute` for a batch of samples.

    Attributes
    ----------
    tensions : numpy.ndarray
        (..., n) cable tensions, N, pulling (t ≥ 0 for taut cables).  Where infeasible: the
        least-norm tensions that balance the wrench, clipped to the bounds.
    feasible : numpy.ndarray
        (...,) bool: a distribution within the bounds exists and was found.
    residual : numpy.ndarray
        (...,) largest component of |−Λᵀ t − τ| (N, N·m).

    """

    tensions: np.ndarray
    feasible: np.ndarray
    residual: np.ndarray


@lru_cache(maxsize=32)
def _active_sets(n: int, k: int) -> Tuple[np.ndarray, np.ndarray]:
    # cable index sets of size k and, for each, every choice of lower (0) / upper (1) bound
    cables = np.array(list(combinations(range(n), k)), dtype=int).reshape(-1, k)
    sides = np.array(list(product((0, 1), repeat=k)), dtype=int).reshape(-1, k)
    return cables, sides


def _inverse_gram(gram: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    # inverse of small Gram matrices (..., k, k) and whether each is well conditioned
    k = gram.shape[-1]
    diagonal = np.prod(np.diagonal(gram, axis1=-2, axis2=-1), axis=-1)
    if k == 1:
        valid = diagonal > 0.0
        return 1.0 / np.where(valid, gram[..., 0, 0], 1.0)[..., None, None], valid
    if k == 2:
        det = gram[..., 0, 0] * gram[..., 1, 1] - gram[..., 0, 1] * gram[..., 1, 0]
        valid = det > 1e-10 * diagonal
        adjugate = np.empty(gram.shape)
        adjugate[..., 0, 0] = gram[..., 1, 1]
        adjugate[..., 1, 1] = gram[..., 0, 0]
        adjugate[..., 0, 1] = -gram[..., 0, 1]
        adjugate[..., 1, 0] = -gram[..., 1, 0]
        return adjugate / np.where(valid, det, 1.0)[..., None, None], valid
    det = np.linalg.det(gram)
    valid = det > 1e-10 * diagonal
    safe = np.where(valid[..., None, None], gram, np.eye(k))
    return np.linalg.inv(safe), valid


def _affine_points(rows: np.ndarray, rhs: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    # least-norm λ (S, C, P, r) with rows λ = rhs, rows (S, C, k, r), rhs (S, C, P, k); the
    # one- and two-row cases in closed form (the common eight-cable robot has r = 2)
    k, r = rows.shape[-2:]
    if k == 1:
        row = rows[:, :, None, 0, :]
        square = np.sum(row * row, axis=-1)
        valid = square > 0.0
        scale = rhs[..., 0] / np.where(valid, square, 1.0)
        return row * scale[..., None], np.broadcast_to(valid, scale.shape)
    if k == 2 and r == 2:
        a, b = rows[:, :, None, 0, 0], rows[:, :, None, 0, 1]
        c, d = rows[:, :, None, 1, 0], rows[:, :, None, 1, 1]
        det = a * d - b * c
        valid = np.abs(det) > 1e-5 * np.sqrt((a * a + b * b) * (c * c + d * d))
        det = np.where(valid, det, 1.0)
        first, second = rhs[..., 0], rhs[..., 1]
        lam = np.stack([(d * first - b * second) / det, (a * second - c * first) / det],
                       axis=-1)
        return lam, np.broadcast_to(valid, first.shape)
    inverse, valid = _inverse_gram(rows @ np.swapaxes(rows, -1, -2))
    lam = (rhs @ inverse) @ rows  # the Gram inverse is symmetric
    return lam, np.broadcast_to(valid[:, :, None], lam.shape[:-1])


def _candidates(basis: np.ndarray, lower: np.ndarray, upper: np.ndarray
                ) -> Tuple[np.ndarray, np.ndarray]:
    # least-norm points λ (S, K, r) of every active set, and whether each is defined
    samples, n, redundancy = basis.shape
    points = [np.zeros((samples, 1, redundancy))]
    defined = [np.ones((samples, 1), dtype=bool)]
    bounds = np.stack([lower, upper], axis=-1)  # (S, n, 2), already shifted by t_p
    for k in range(1, redundancy + 1):
        cables, sides = _active_sets(n, k)
        rows = basis[:, cables, :]  # (S, C, k, r)
        # right-hand sides (S, C, P, k): the chosen bound of each active cable
        rhs = bounds[:, cables[:, None, :], sides[None, :, :]]
        lam, valid = _affine_points(rows, rhs)
        ok = valid & np.all(np.isfinite(lam), axis=-1)
        points.append(np.where(ok[..., None], lam, 0.0).reshape(samples, -1, redundancy))
        defined.append(ok.reshape(samples, -1))
    return np.concatenate(points, axis=1), np.concatenate(defined, axis=1)


def _least_norm(jacobian: np.ndarray, target: np.ndarray) -> np.ndarray:
    # t_p = Λ (ΛᵀΛ)⁻¹ target: the least-norm solution of Λᵀ t = target.  The normal equations
    # lose accuracy in t_p only along badly conditioned directions; the residual Λᵀ t_p − target
    # stays at rounding level (backward-stable solve) and is checked by the caller.
    gram = np.swapaxes(jacobian, -1, -2) @ jacobian
    try:
        return (jacobian @ np.linalg.solve(gram, target[..., None]))[..., 0]
    except np.linalg.LinAlgError:
        return (jacobian @ (np.linalg.pinv(gram) @ target[..., None]))[..., 0]


def _null_space(jacobian: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    # orthonormal basis (S, n, n − 6) of the null space of Λᵀ, and whether Λ has full rank
    q, r = np.linalg.qr(jacobian, mode='complete')
    diagonal = np.abs(np.diagonal(r[:, :6, :], axis1=-2, axis2=-1))
    regular = diagonal.min(axis=-1) > 1e-12 * np.maximum(diagonal.max(axis=-1), 1e-300)
    return q[:, :, 6:], regular


def _inside(tensions: np.ndarray, lower: np.ndarray, upper: np.ndarray,
            slack: np.ndarray) -> np.ndarray:
    return np.all((tensions >= lower - slack) & (tensions <= upper + slack), axis=-1)


@lru_cache(maxsize=32)
def _set_table(n: int, redundancy: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    # size k, cables and sides (padded to r) of every candidate, in the order of _candidates
    sizes, cables, sides = [0], [np.zeros(redundancy, dtype=int)], [np.zeros(redundancy,
                                                                             dtype=int)]
    for k in range(1, redundancy + 1):
        sets, choices = _active_sets(n, k)
        for chosen in sets:
            for side in choices:
                sizes.append(k)
                cables.append(np.pad(chosen, (0, redundancy - k)))
                sides.append(np.pad(side, (0, redundancy - k)))
    return np.array(sizes), np.array(cables), np.array(sides)


def _enumerate(basis: np.ndarray, particular: np.ndarray, lower: np.ndarray,
               upper: np.ndarray, slack: np.ndarray
               ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    # tensions, found and candidate index of the least-norm feasible candidate of each sample
    lam, defined = _candidates(basis, lower - particular, upper - particular)
    tensions = np.repeat(particular[:, None, :], lam.shape[1], axis=1)
    for j in range(basis.shape[-1]):
        tensions += lam[:, :, j, None] * basis[:, None, :, j]
    admissible = defined & _inside(tensions, lower[:, None, :], upper[:, None, :],
                                   slack[:, None, None])
    cost = np.where(admissible, np.sum(lam * lam, axis=-1), np.inf)
    best = np.argmin(cost, axis=1)
    rows = np.arange(particular.shape[0])
    return tensions[rows, best], np.isfinite(cost[rows, best]), best


def _optimal_for_set(basis: np.ndarray, particular: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray, slack: np.ndarray, choice: np.ndarray
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the tensions of one candidate active set per sample and whether they are optimal.

    The least-norm point λ = Σ w_i N_i of the set's bounds is the optimum exactly when it
    satisfies the KKT conditions of this strictly convex problem: it is feasible and the
    multipliers have their signs (w_i ≥ 0 on a lower bound, w_i ≤ 0 on an upper one).
    """
    samples, n, redundancy = basis.shape
    sizes, cables, sides = _set_table(n, redundancy)
    tensions = particular.copy()
    optimal = np.zeros(samples, dtype=bool)
    bounds = np.stack([lower - particular, upper - particular], axis=-1)
    for k in range(1, redundancy + 1):
        index = np.flatnonzero(sizes[choice] == k)
        if not index.size:
            continue
        chosen, side = cables[choice[index], :k], sides[choice[index], :k]
        rows = basis[index[:, None], chosen]  # (m, k, r)
        inverse, valid = _inverse_gram(rows @ np.swapaxes(rows, -1, -2))
        rhs = bounds[index[:, None], chosen, side]  # (m, k)
        weights = (rhs[:, None, :] @ inverse)[:, 0, :]
        lam = (weights[:, None, :] @ rows)[:, 0, :]
        candidate = particular[index] + (basis[index] @ lam[..., None])[..., 0]
        tolerance = 1e-12 * np.maximum(1.0, np.abs(weights).max(axis=-1, keepdims=True))
        signs = np.all(np.where(side == 0, weights >= -tolerance, weights <= tolerance),
                       axis=-1)
        optimal[index] = valid & signs & _inside(candidate, lower[index], upper[index],
                                                 slack[index, None])
        tensions[index] = candidate
    return tensions, optimal


def _dot(a: Any, b: Any) -> float:
    return sum(map(mul, a, b))


def _solve_small(gram: list, rhs: list) -> list:
    # Gaussian elimination with partial pivoting on a k×k system of Python floats (k ≤ n − 6)
    k = len(rhs)
    rows = [list(gram[i]) + [rhs[i]] for i in range(k)]
    for col in range(k):
        pivot = max(range(col, k), key=lambda i: abs(rows[i][col]))
        rows[col], rows[pivot] = rows[pivot], rows[col]
        for i in range(col + 1, k):
            factor = rows[i][col] / rows[col][col]
            for j in range(col, k + 1):
                rows[i][j] -= factor * rows[col][j]
    out = [0.0] * k
    for i in reversed(range(k)):
        out[i] = (rows[i][k] - sum(rows[i][j] * out[j] for j in range(i + 1, k))) / rows[i][i]
    return out


class _Stalled(Exception):
    """The active-set iterations did not settle (rounding); the caller enumerates instead."""


def _dual_active_set(normals: np.ndarray, offsets: np.ndarray,
                     tolerance: float) -> Optional[list]:
    """
    Return the projection of 0 onto {x : a_iᵀx ≥ b_i}, or None if the set is empty.

    The dual active-set method of Goldfarb and Idnani with the identity as Hessian, in plain
    Python floats (one sample, a handful of iterations): starting from x = 0 it adds the most
    violated constraint, moving x along the part of its normal orthogonal to the active ones
    and dropping active constraints whose multiplier reaches zero; a violated constraint
    whose normal lies in the span of active ones with no multiplier to release proves
    infeasibility.
    """
    r = normals.shape[1]
    rows_of = [tuple(row) for row in normals.tolist()]
    x = [0.0] * r
    active: list = []
    multipliers: list = []
    for _ in range(4 * len(rows_of) + 10):
        values = normals @ x - offsets
        p = int(np.argmin(values))
        if values[p] >= -tolerance:
            return x
        a_p = rows_of[p]
        added = 0.0
        while True:
            rows = [rows_of[i] for i in active]
            if rows:
                gram = [[_dot(u, v) for v in rows] for u in rows]
                dual = _solve_small(gram, [_dot(u, a_p) for u in rows])
                z = list(a_p)
                for weight, row in zip(dual, rows):
                    z = [zj - weight * vj for zj, vj in zip(z, row)]
            else:
                dual, z = [], list(a_p)
            partial, drop = math.inf, None
            for index, (rate, value) in enumerate(zip(dual, multipliers)):
                if rate > 1e-12 and value / rate < partial:
                    partial, drop = value / rate, index
            along = _dot(z, a_p)
            if along <= 1e-12 * _dot(a_p, a_p):
                if drop is None:
                    return None
                step = partial
            else:
                full = (float(offsets[p]) - _dot(a_p, x)) / along
                step = min(partial, full)
                x = [xj + step * zj for xj, zj in zip(x, z)]
            multipliers = [value - step * rate for value, rate in zip(multipliers, dual)]
            added += step
            if drop is None or step < partial:
                active.append(p)
                multipliers.append(added)
                break
            del active[drop], multipliers[drop]
    raise _Stalled


def _projection_single(basis: np.ndarray, particular: np.ndarray, lower: np.ndarray,
                       upper: np.ndarray, slack: float) -> Tuple[np.ndarray, bool]:
    # one sample by the dual active-set method: constraints N_i λ ≥ lo_i − t_i, −N_i λ ≥ t_i − hi_i
    normals = np.concatenate([basis, -basis])
    offsets = np.concatenate([lower - particular, particular - upper])
    try:
        lam = _dual_active_set(normals, offsets, float(slack))
    except _Stalled:
        lam = []
    if lam is None:
        return particular, False
    tensions = particular + basis @ np.array(lam) if lam else particular
    if lam and _inside(tensions, lower, upper, slack):
        return tensions, True
    # not settled, or off the bounds by rounding: the enumeration decides
    tensions, found, _ = _enumerate(basis[None], particular[None], lower[None], upper[None],
                                    np.array([slack]))
    return tensions[0], bool(found[0])


def _projection(jacobian: np.ndarray, particular: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, slack: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the least-norm feasible tensions of samples whose t_p is outside the bounds.

    Every SEED_SPACING-th sample is solved by enumeration; the others first try the active set
    of the seed before them (neighbouring samples of a trajectory mostly share it), accepted
    only where it passes the KKT test, and the rest are enumerated too.
    """
    basis, regular = _null_space(jacobian)
    # remove the rounding-level part of t_p along the null space, so that |t|² = |t_p|² + |λ|²
    particular = particular - ((particular[:, None, :] @ basis) @ np.swapaxes(basis, -1, -2))[
        :, 0, :]
    samples = particular.shape[0]
    if samples <= SINGLE_SAMPLES:
        pairs = [_projection_single(basis[k], particular[k], lower[k], upper[k], slack[k])
                 for k in range(samples)]
        return (np.array([pair[0] for pair in pairs]),
                np.array([pair[1] for pair in pairs]) & regular)
    if samples < 2 * SEED_SPACING:
        tensions, found, _ = _enumerate(basis, particular, lower, upper, slack)
        return tensions, found & regular
    seeds = np.arange(0, samples, SEED_SPACING)
    tensions = np.empty_like(particular)
    found = np.zeros(samples, dtype=bool)
    tensions[seeds], found[seeds], best = _enumerate(basis[seeds], particular[seeds],
                                                     lower[seeds], upper[seeds], slack[seeds])
    others = np.setdiff1d(np.arange(samples), seeds)
    # the active set of the seed before, or after where that one has no feasible solution
    before = others // SEED_SPACING
    after = np.minimum(before + 1, seeds.size - 1)
    seed_found = found[seeds]
    fallback = np.where(seed_found[after], best[after], 0)
    guess = np.where(seed_found[before], best[before], fallback)
    tensions[others], found[others] = _optimal_for_set(
        basis[others], particular[others], lower[others], upper[others], slack[others], guess)
    rest = others[~found[others]]
    if rest.size:
        tensions[rest], found[rest], _ = _enumerate(basis[rest], particular[rest],
                                                    lower[rest], upper[rest], slack[rest])
    return tensions, found & regular


def _distribute_one(jacobian: np.ndarray, target: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray, tolerance: float, bound_scale: float
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    # the same as _distribute_chunk for one sample, with fewer array operations
    try:
        particular = jacobian @ np.linalg.solve(jacobian.T @ jacobian, target)
    except np.linalg.LinAlgError:
        particular = jacobian @ (np.linalg.pinv(jacobian.T @ jacobian) @ target)
    slack = tolerance * max(bound_scale, float(np.abs(particular).max()))
    result, feasible = particular, bool(_inside(particular, lower, upper, slack))
    if not feasible and jacobian.shape[0] > 6:
        basis, regular = _null_space(jacobian[None])
        result, feasible = _projection_single(basis[0], particular, lower, upper, slack)
        feasible = feasible and bool(regular[0])
    if not feasible:
        result = np.clip(np.nan_to_num(particular), lower, upper)
    residual = np.abs(jacobian.T @ result - target).max()
    return result, np.array(feasible and residual <= slack), residual


def _distribute_chunk(jacobian: np.ndarray, target: np.ndarray, lower: np.ndarray,
                      upper: np.ndarray, tolerance: float, bound_scale: float
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    particular = _least_norm(jacobian, target)
    slack = tolerance * np.maximum(bound_scale, np.max(np.abs(particular), axis=-1))
    # the unconstrained optimum t_p is the answer wherever it lies within the bounds; NaN
    # (singular Λ) fails the comparisons
    feasible = _inside(particular, lower, upper, slack[:, None])
    result = particular
    if not feasible.all():
        result = particular.copy()
        hard = np.flatnonzero(~feasible)
        if jacobian.shape[-2] > 6:
            chosen, found = _projection(jacobian[hard], particular[hard],
                                        np.broadcast_to(lower, particular.shape)[hard],
                                        np.broadcast_to(upper, particular.shape)[hard],
                                        slack[hard])
            result[hard] = chosen
            feasible[hard] = found
        if not feasible.all():
            result = np.where(feasible[:, None], result,
                              np.clip(np.nan_to_num(particular), lower, upper))
    residual = np.max(np.abs((np.swapaxes(jacobian, -1, -2) @ result[..., None])[..., 0]
                             - target), axis=-1)
    return result, feasible & (residual <= slack), residual


def _bounds(low: Any, high: Any, shape: Tuple[int, ...], n: int
            ) -> Tuple[np.ndarray, np.ndarray, float]:
    # checked bounds, each (1, n) or (samples, n), and the largest finite magnitude (≥ 1)
    if isinstance(low, (int, float)) and isinstance(high, (int, float)):
        ok = math.isfinite(low) and low <= high
        scale = max(1.0, abs(low), abs(high) if math.isfinite(high) else 0.0)
        lower, upper = np.full((1, n), float(low)), np.full((1, n), float(high))
    else:
        lower, upper = _flat_bounds(low, shape, n), _flat_bounds(high, shape, n)
        ok = bool(np.all(lower <= upper) and np.all(np.isfinite(lower)))
        scale = max(1.0, float(np.abs(lower).max()),
                    float(np.abs(upper[np.isfinite(upper)]).max(initial=0.0))) if ok else 1.0
    if not ok:
        raise ValueError('tension bounds must be numbers with min_tension <= max_tension, '
                         'min_tension finite (max_tension may be infinite)')
    return lower, upper, scale


def _flat_bounds(value: Any, shape: Tuple[int, ...], n: int) -> np.ndarray:
    # bounds as (1, n) when shared by all samples, else (samples, n)
    array = np.asarray(value, dtype=float)
    if array.ndim <= 1:
        return np.broadcast_to(array, (n,))[None, :]
    return np.broadcast_to(array, shape + (n,)).reshape(-1, n)


def _rows(bounds: np.ndarray, start: int) -> np.ndarray:
    return bounds if bounds.shape[0] == 1 else bounds[start:start + CHUNK]


def distribute(jacobian: np.ndarray, wrench: np.ndarray, min_tension: Any = 0.0,
               max_tension: Any = np.inf, tolerance: float = 1e-10) -> TensionDistribution:
    """
    Return minimum-norm cable tensions that apply ``wrench`` within the bounds.

    Solves min |t|² subject to −Λᵀ t = τ and t_min ≤ t ≤ t_max for each sample exactly (see
    the module docstring), vectorised over samples.

    Parameters
    ----------
    jacobian : numpy.ndarray
        (..., n, 6) Λ of eq. (66), n ≥ 6 (``robot.jacobian(pose)``).
    wrench : numpy.ndarray
        (..., 6) wanted wrench τ on the platform (eq. 33).
    min_tension, max_tension : float or numpy.ndarray
        Bounds (N), scalars or (n,) / (..., n) arrays; ``max_tension`` may be infinite.
    tolerance : float
        Relative tolerance on the bounds and on the wrench balance.

    Returns
    -------
    TensionDistribution

    """
    jacobian = np.asarray(jacobian, dtype=float)
    wrench = np.asarray(wrench, dtype=float)
    if jacobian.ndim < 2 or jacobian.shape[-1] != 6 or jacobian.shape[-2] < 6:
        raise ValueError(f'jacobian must have shape (..., n, 6) with n >= 6, '
                         f'got {jacobian.shape}')
    n = jacobian.shape[-2]
    shape = jacobian.shape[:-2]
    if wrench.shape[:-1] != shape:
        shape = np.broadcast_shapes(shape, wrench.shape[:-1])
        jacobian = np.broadcast_to(jacobian, shape + (n, 6))
        wrench = np.broadcast_to(wrench, shape + (6,))
    lower, upper, bound_scale = _bounds(min_tension, max_tension, shape, n)
    flat_jac = jacobian.reshape(-1, n, 6)
    flat_target = -wrench.reshape(-1, 6)
    count = flat_jac.shape[0]
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        if count == 1:
            tensions, feasible, residual = _distribute_one(
                flat_jac[0], flat_target[0], lower[0], upper[0], tolerance, bound_scale)
        elif count <= CHUNK:
            tensions, feasible, residual = _distribute_chunk(
                flat_jac, flat_target, lower, upper, tolerance, bound_scale)
        else:
            parts = [_distribute_chunk(flat_jac[i:i + CHUNK], flat_target[i:i + CHUNK],
                                       _rows(lower, i), _rows(upper, i), tolerance, bound_scale)
                     for i in range(0, count, CHUNK)]
            tensions, feasible, residual = (np.concatenate(items) for items in zip(*parts))
    return TensionDistribution(tensions=tensions.reshape(shape + (n,)),
                               feasible=feasible.reshape(shape),
                               residual=residual.reshape(shape))


def tension_bounds(robot: Any) -> Tuple[float, float]:
    """Return (min_tension, max_tension) of ``robot`` in N, defaults 0 and infinity."""
    low = getattr(robot, 'min_tension', None)
    high = getattr(robot, 'max_tension', None)
    return (0.0 if low is None else float(low), np.inf if high is None else float(high))
