"""
Forward kinematics of cable robots: Newton-Raphson on unit dual quaternions (paper §12).

Given measured cable lengths ℓ the solver minimizes the loss b(η) = ½|L(η) − ℓ|² (eq. 77) over
unit poses η with the retraction θ ↦ η·normalize(1 + θ) (eq. 79): the gradient δ = Λᵀ r
(eq. 80, r = L(η) − ℓ) and the Hessian H (eq. 81) are Lie derivatives, and the Newton step is
θ = −H⁻¹δ, η ← η·normalize(1 + θ) (eq. 82), in the basis (i, j, k, εi, εj, εk).

Safeguards:

* far from a solution (RMS residual above ``far_residual`` and the last accepted step larger
  than 0.01) the residual-curvature part of H is dropped, H ≈ ΛᵀΛ (Gauss-Newton): there the
  full H is often indefinite and pulls the iteration into wrong minima; the full eq. 81
  Hessian is used everywhere else (also at minima with a large residual);
* when H is not positive definite, or a step does not lower the loss, the step is damped,
  θ = −(H + μD)⁻¹δ with D = diag(1, 1, 1, l⁻², l⁻², l⁻²) (Levenberg-Marquardt on the same
  parameterization, l the characteristic length), μ growing until the loss decreases; only
  steps that lower the loss are accepted;
* the size ‖θ‖ (eq. 11) of a step is limited to ``max_step``;
* positions are kept inside the robot's workspace bounds: a step that would leave them holds
  each coordinate it leaves at to the bound (to first order) and minimizes the quadratic
  model under that (projected Newton / Levenberg-Marquardt step with that active set); a
  solve that stops while held on a bound is not converged (the loss still falls outward: a
  minimum outside the workspace), and a warm start that ends so is retried once from the
  same orientation with the position ``_INWARD`` (5 %) of the workspace extent inside.

Iteration stops when the size (eq. 11) of the change η_{k+1} − η_k is below the tolerance, or
at the iteration cap. After an undamped Newton step with the full Hessian, the single solve
first tries the next step with the new gradient and the previous Hessian (equal to the Newton
step to relative O(step size)); when that is below the tolerance it is the last step, which
spares assembling a Hessian only to find that the step is tiny. The batch solver computes the
full step there; both take the same decisions up to rounding.

Cold start (no initial pose; or, with ``fallback``, a warm start that failed or converged to a
residual above ``residual_limit``): a position estimate from the intersection of the boxes
|x − a_i| <= ℓ_i + |b_i| (per axis), clipped to the workspace, then several orientations; the
converged solution with the smallest residual is kept (every solution is inside the bounds).

The batch solver runs the same iteration vectorized over rows in cache-sized chunks.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import math
import numbers

import numpy as np

from .robot import CableRobot

try:
    # The gufuncs behind np.linalg.cholesky / solve: the public wrappers cost ~3 µs of checks
    # per 6×6 call, several times the factorization itself. A failed factorization gives NaN.
    from numpy.linalg import _umath_linalg as _gufuncs
    _cholesky_lo, _solve6 = _gufuncs.cholesky_lo, _gufuncs.solve1
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _cholesky_lo, _solve6 = None, np.linalg.solve

# Orientations tried by a cold start, as rotation vectors (rad), identity first.
COLD_START_ROTATIONS = np.array([
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 0.5 * math.pi], [0.0, 0.0, -0.5 * math.pi], [0.0, 0.0, math.pi],
    [0.5 * math.pi, 0.0, 0.0], [-0.5 * math.pi, 0.0, 0.0],
    [0.0, 0.5 * math.pi, 0.0], [0.0, -0.5 * math.pi, 0.0],
])

_MU_UP = 8.0
_MU_DOWN = 1.0 / 8.0
_MU_START = 1e-4  # relative to the largest scaled diagonal entry of H
# Gauss-Newton far from a solution ends once an accepted step is smaller than this (size,
# eq. 11): at a minimum with a large residual (stretched cables) it would converge slowly.
_NEAR_STEP = 0.01
# The last-step check is tried after steps s with s² below this many tolerances (quadratic
# convergence, next step ~ C s²): after larger ones it would only fail.
_CHECK_RATIO = 100.0
# A step "lowers the loss" unless it raises it by more than rounding: next to a noisy minimum
# the loss (residuals ~1 mm of ~10 m lengths, so ~1e-12 relative rounding) cannot resolve the
# changes of steps near the tolerance.
_NOT_WORSE = 1.0 + 1e-9
# A warm start that stalls on a workspace bound is retried from this fraction of the
# workspace extent inside the bounds.
_INWARD = 0.05
# Distance (m) from a bound within which a position counts as on it: a bounded step aims at
# the bound to first order only.
_ON_BOUND = 1e-6
_CHUNK = 2048  # rows per vectorized block: its arrays stay in cache


@functools.lru_cache(maxsize=1)
def _openblas_threads():
    """Return (get, set) of the thread count of the OpenBLAS numpy loaded, or None."""
    try:
        with open('/proc/self/maps', encoding='utf-8') as maps:
            paths = sorted({line.split()[-1] for line in maps
                            if 'openblas' in line.lower() and '.so' in line})
        for path in paths:
            lib = ctypes.CDLL(path)
            for prefix, suffix in (('scipy_openblas', '64_'), ('openblas', '64_'),
                                   ('openblas', '')):
                getter = getattr(lib, f'{prefix}_get_num_threads{suffix}', None)
                setter = getattr(lib, f'{prefix}_set_num_threads{suffix}', None)
                if getter is not None and setter is not None:
                    return getter, setter
    except (OSError, ValueError):
        pass
    return None


@contextlib.contextmanager
def _one_blas_thread():
    """
    Run the block with numpy's OpenBLAS limited to one thread (process-wide, then restored).

    The batch solver's products are small (2048 × 80 by 80 × 36): OpenBLAS splits them over
    threads that then spin-wait, 10 to 20 times slower than one thread on a busy machine.
    """
    controls = _openblas_threads()
    previous = controls[0]() if controls is not None else 1
    if previous <= 1:
        yield
        return
    controls[1](1)
    try:
        yield
    finally:
        controls[1](previous)


def _positive_definite(h: np.ndarray) -> bool:
    """
    Return whether the symmetric 6×6 matrix h is positive definite (Cholesky succeeds).

    Call under ``np.errstate(invalid='ignore')``.
    """
    if _cholesky_lo is not None:
        return not math.isnan(_cholesky_lo(h)[0, 0])
    try:
        np.linalg.cholesky(h)
    except np.linalg.LinAlgError:
        return False
    return True


def _condition(gram: np.ndarray) -> np.ndarray:
    """Return cond(Λ) = (λ_max / λ_min)^½ of ΛᵀΛ (..., 6, 6); inf when singular."""
    eig = np.linalg.eigvalsh(gram)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(eig[..., 0] > 0, np.sqrt(eig[..., -1] / eig[..., 0]), np.inf)


@dataclasses.dataclass(frozen=True)
class FkResult:
    """
    Outcome of one forward-kinematics solve.

    ``condition`` and ``covariance`` are computed from ``gram`` when first read (a few µs).

    Attributes
    ----------
    pose : ndarray (8,)
        Unit dual quaternion of the platform (eq. 21).
    iterations : int
        Steps computed by the local solve that gave the pose.
    converged : bool
        Its last step was smaller than the tolerance (size, eq. 11) within the iteration cap.
    residual_rms : float
        RMS of L(η) − ℓ over the cables used, m (at the last evaluated iterate).
    cables_used : ndarray (n,) of bool
        Cables that entered the solve.
    degraded : bool
        Fewer than all cables were used.
    cold_start : bool
        A cold start was run (no initial pose, or the warm start was not good enough).
    gram : ndarray (6, 6)
        ΛᵀΛ over the cables used, at the solution.
    stddev : float or None
        The cable-length standard deviation σ (m) given to the solve.

    """

    pose: np.ndarray
    iterations: int
    converged: bool
    residual_rms: float
    cables_used: np.ndarray
    degraded: bool
    cold_start: bool
    gram: np.ndarray
    stddev: float | None = None

    @classmethod
    def _fast(cls, **fields) -> 'FkResult':
        # The 1 kHz path: a frozen dataclass's __init__ spends a microsecond in
        # object.__setattr__; the fields are the solver's own, already checked.
        result = object.__new__(cls)
        result.__dict__.update(fields)
        return result

    @functools.cached_property
    def condition(self) -> float:
        """Return the condition number of Λ (cables used) at the solution."""
        return float(_condition(self.gram))

    @functools.cached_property
    def covariance(self) -> np.ndarray | None:
        """
        Return σ²(ΛᵀΛ)⁻¹ (6, 6), or None when no σ was given.

        The covariance of θ in η_estimate = η_true·normalize(1 + θ): basis (i, j, k, εi, εj,
        εk), platform (body) frame. θ = ½a + ½εb, so the covariance of the rotation vector a
        (rad) and the translation b (m, platform frame) is 4 times this.
        """
        if self.stddev is None:
            return None
        return self.stddev ** 2 * np.linalg.inv(self.gram)


@dataclasses.dataclass(frozen=True)
class FkBatchResult:
    """
    The fields of :class:`FkResult` stacked over N measurements (leading axis N).

    ``gram`` (ΛᵀΛ at each pose), ``condition`` and ``covariance`` are computed from the poses
    when first read: 36 numbers per row that a replay may not need.
    """

    pose: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    residual_rms: np.ndarray
    cables_used: np.ndarray
    degraded: np.ndarray
    cold_start: np.ndarray
    stddev: float | None = None
    solver: 'ForwardKinematics | None' = dataclasses.field(
        default=None, repr=False, compare=False)

    @functools.cached_property
    def gram(self) -> np.ndarray:
        """Return ΛᵀΛ (N, 6, 6) over the cables used, at each pose."""
        gram = np.empty((len(self.pose), 6, 6))
        if self.cables_used.all():
            patterns, groups = self.cables_used[:1], np.zeros(len(self.pose), dtype=int)
        else:
            patterns, groups = np.unique(self.cables_used, axis=0, return_inverse=True)
        with _one_blas_thread():
            for g, pattern in enumerate(patterns):
                rows = np.flatnonzero(groups.ravel() == g)
                cables = self.solver._cables_for(pattern)
                for k in range(0, rows.size, _CHUNK):
                    part = rows[k:k + _CHUNK]
                    q, t = _quaternion_translation_rows(self.pose[part])
                    chord, geometric, _, _ = cables.evaluate_rows(
                        _rotation_rows(q), t, np.zeros((part.size, cables.m)))
                    gram[part] = cables.gram_rows(cables.directions_rows(chord, geometric))
        return gram

    @functools.cached_property
    def condition(self) -> np.ndarray:
        """Return cond(Λ) per row (N,)."""
        return _condition(self.gram)

    @functools.cached_property
    def covariance(self) -> np.ndarray | None:
        """Return σ²(ΛᵀΛ)⁻¹ per row (N, 6, 6) (see :attr:`FkResult.covariance`), or None."""
        if self.stddev is None:
            return None
        gram = self.gram.reshape(-1, 36)
        out = np.empty_like(gram)
        for k in range(0, len(gram), _CHUNK):
            out[k:k + _CHUNK] = _spd_inverse(gram[k:k + _CHUNK])
        return self.stddev ** 2 * out.reshape(-1, 6, 6)

    def __len__(self) -> int:
        """Return N."""
        return len(self.pose)

    def __getitem__(self, k: int) -> FkResult:
        """Return row ``k`` as an :class:`FkResult`."""
        return FkResult(
            pose=self.pose[k], iterations=int(self.iterations[k]),
            converged=bool(self.converged[k]), residual_rms=float(self.residual_rms[k]),
            cables_used=self.cables_used[k], degraded=bool(self.degraded[k]),
            cold_start=bool(self.cold_start[k]), gram=self.gram[k], stddev=self.stddev)


# ----------------------------------------------------------------------------------------------
# Pose arithmetic on (quaternion, translation) pairs, in Python floats for the single solve.


def _rotation_list(q: list) -> list:
    w, x, y, z = q
    return [[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]]


def _dual_part(q: list, t: list) -> list:
    """Return B = ½ t Q of eq. 21."""
    w, x, y, z = q
    tx, ty, tz = t
    return [-0.5 * (tx * x + ty * y + tz * z),
            0.5 * (w * tx + ty * z - tz * y),
            0.5 * (w * ty + tz * x - tx * z),
            0.5 * (w * tz + tx * y - ty * x)]


def _retract(q: list, t: list, rot: list, theta: tuple) -> tuple[list, list]:
    """
    Return (Q, t) of η·normalize(1 + θ) (eq. 79, 82).

    normalize(1 + θ) with θ = α + εβ has the quaternion (1, α)/√(1 + |α|²) and the translation
    2(β + α × β)/(1 + |α|²) (platform frame).
    """
    a0, a1, a2, b0, b1, b2 = theta
    s2 = 1.0 + a0 * a0 + a1 * a1 + a2 * a2
    s = 1.0 / math.sqrt(s2)
    k = 2.0 / s2
    d0 = k * (b0 + a1 * b2 - a2 * b1)
    d1 = k * (b1 + a2 * b0 - a0 * b2)
    d2 = k * (b2 + a0 * b1 - a1 * b0)
    w, x, y, z = q
    c0, c1, c2 = a0 * s, a1 * s, a2 * s
    w, x, y, z = (w * s - x * c0 - y * c1 - z * c2,
                  w * c0 + x * s + y * c2 - z * c1,
                  w * c1 - x * c2 + y * s + z * c0,
                  w * c2 + x * c1 - y * c0 + z * s)
    norm = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    r0, r1, r2 = rot
    return [w * norm, x * norm, y * norm, z * norm], [
        t[0] + r0[0] * d0 + r0[1] * d1 + r0[2] * d2,
        t[1] + r1[0] * d0 + r1[1] * d1 + r1[2] * d2,
        t[2] + r2[0] * d0 + r2[1] * d1 + r2[2] * d2]


def _step_size(q0: list, b0: list, q1: list, b1: list, inv_l2: float) -> float:
    """Return ‖η₁ − η₀‖ = (|ΔQ|² + l⁻²|ΔB|²)^½ (eq. 11); b = B of η (``_dual_part``)."""
    e0, e1, e2, e3 = b0
    f0, f1, f2, f3 = b1
    d0, d1, d2, d3 = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2], q1[3] - q0[3]
    f0, f1, f2, f3 = f0 - e0, f1 - e1, f2 - e2, f3 - e3
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
                     + inv_l2 * (f0 * f0 + f1 * f1 + f2 * f2 + f3 * f3))


def _bounded_step(damped: np.ndarray, theta: np.ndarray, q: list, t: list, rot: list,
                  limits: tuple[list, list], max_step2: float,
                  inv_l2: float) -> tuple[list, list, float]:
    """
    Return (Q, t) after the step and its size: the step of the quadratic model with bounds.

    ``theta`` = −(H + μD)⁻¹δ is the unconstrained step, whose position leaves the bounds.
    For every coordinate j it leaves them at, the world-frame translation change
    Δt_j ≈ 2 R_j·β (first order in θ = α + εβ) is held to s_j = bound_j − t_j, 0 on the bound:
    the minimizer of ½θᵀ(H + μD)θ + δᵀθ under Cᵀθ = s is θ − W(CᵀW)⁻¹(Cᵀθ − s), W =
    (H + μD)⁻¹C (a projected Newton/Levenberg-Marquardt step with that active set). Clipping
    the unconstrained step instead stalls on the bound while the loss still falls along it.
    """
    lo, hi = limits
    active: dict[int, float] = {}
    step = theta
    for _ in range(4):  # at most one pass per coordinate, then the last retraction
        qc, tc = _retract(q, t, rot, tuple(step.tolist()))
        added = False
        for j in range(3):
            if j in active:
                continue
            if tc[j] > hi[j]:
                active[j], added = hi[j] - t[j], True
            elif tc[j] < lo[j]:
                active[j], added = lo[j] - t[j], True
        if not added:
            break
        coords = list(active)
        c = np.zeros((6, len(coords)))
        for col, j in enumerate(coords):
            c[3:, col] = rot[j]
        c[3:] *= 2.0
        w = np.linalg.solve(damped, c)
        gap = c.T @ theta - np.array([active[j] for j in coords])
        step = theta - w @ np.linalg.solve(c.T @ w, gap)
        a0, a1, a2, b0, b1, b2 = step.tolist()
        size2 = a0 * a0 + a1 * a1 + a2 * a2 + inv_l2 * (b0 * b0 + b1 * b1 + b2 * b2)
        if size2 > max_step2:
            step = step * math.sqrt(max_step2 / size2)
    return qc, _clip(tc, limits)


def _on_bound(t: list, limits: tuple[list, list]) -> bool:
    """Return whether t is within ``_ON_BOUND`` of a bound (held there by bounded steps)."""
    lo, hi = limits
    return any(x - a < _ON_BOUND or b - x < _ON_BOUND for x, a, b in zip(t, lo, hi))


def _clip(t: list, limits: tuple[list, list]) -> list:
    lo, hi = limits
    x, y, z = t
    if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
        return t
    return [min(max(x, lo[0]), hi[0]), min(max(y, lo[1]), hi[1]), min(max(z, lo[2]), hi[2])]


def _evaluate(anchors: np.ndarray, attach: np.ndarray, target: np.ndarray, rot: list,
              t: list):
    """
    Return chords in the platform frame, their lengths, the residuals and the loss (eq. 77).

    Rᵀ(t + R b_i − a_i) = b_i + Rᵀt − Rᵀa_i: one product of the augmented frame anchors
    [a_i, 1] with the 4×3 matrix [−R; (Rᵀt)ᵀ], and the directions need no rotation.
    """
    r0, r1, r2 = rot
    t0, t1, t2 = t
    frame = np.array((-r0[0], -r0[1], -r0[2], -r1[0], -r1[1], -r1[2], -r2[0], -r2[1], -r2[2],
                      r0[0] * t0 + r1[0] * t1 + r2[0] * t2,
                      r0[1] * t0 + r1[1] * t1 + r2[1] * t2,
                      r0[2] * t0 + r1[2] * t1 + r2[2] * t2)).reshape(4, 3)
    chord = anchors.dot(frame) + attach
    geometric = np.sqrt((chord * chord).dot(_ONES3))
    residual = geometric - target
    return chord, geometric, residual, 0.5 * float(residual.dot(residual))


def _quaternion_translation_list(pose: np.ndarray) -> tuple[list, list]:
    """
    Return (Q, t) of one pose (8,) as lists of floats, Q normalized, t = 2 B Q̄.

    Raises ValueError for a non-finite pose or a zero quaternion.
    """
    values = pose.tolist()
    if not math.isfinite(sum(values)):
        raise ValueError('initial pose is not finite')
    w, x, y, z, b0, b1, b2, b3 = values
    square = w * w + x * x + y * y + z * z
    if square < 1e-12:
        raise ValueError('initial pose has a zero rotation quaternion')
    norm = 1.0 / math.sqrt(square)
    w, x, y, z = w * norm, x * norm, y * norm, z * norm
    return [w, x, y, z], [2.0 * (w * b1 - b0 * x + y * b3 - z * b2),
                          2.0 * (w * b2 - b0 * y + z * b1 - x * b3),
                          2.0 * (w * b3 - b0 * z + x * b2 - y * b1)]


# ----------------------------------------------------------------------------------------------
# The same arithmetic over rows (k, ...) for the batch solver.


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return a × b over the last axis (np.cross costs tens of µs per call)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _pose_rows(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Return η = Q + ½εtQ (..., 8) of quaternions (..., 4) and translations (..., 3)."""
    out = np.empty(np.broadcast_shapes(q.shape[:-1], t.shape[:-1]) + (8,))
    w, v = q[..., 0], q[..., 1:]
    out[..., :4] = q
    out[..., 4] = -0.5 * np.einsum('...i,...i->...', t, v)
    out[..., 5:] = 0.5 * (w[..., None] * t + _cross(t, v))
    return out


def _quaternion_translation_rows(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (Q (..., 4), t (..., 3)) of poses (..., 8), Q normalized, t = 2 B Q̄."""
    q = pose[..., :4] / np.linalg.norm(pose[..., :4], axis=-1, keepdims=True)
    b = pose[..., 4:]
    w, v = q[..., :1], q[..., 1:]
    return q, 2.0 * (w * b[..., 1:] - b[..., :1] * v + _cross(v, b[..., 1:]))


def _quaternions_from_rotation_vectors(rotvec: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    safe = np.where(angle > 1e-12, angle, 1.0)
    scale = np.where(angle > 1e-12, np.sin(0.5 * angle) / safe, 0.5)
    return np.concatenate([np.cos(0.5 * angle), scale * rotvec], axis=-1)


def _rotation_rows(q: np.ndarray) -> np.ndarray:
    """Return the rotation matrices of quaternions (k, 4) as rows (k, 9), row-major."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    rot = np.empty((q.shape[0], 9))
    rot[:, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[:, 1] = 2.0 * (x * y - w * z)
    rot[:, 2] = 2.0 * (x * z + w * y)
    rot[:, 3] = 2.0 * (x * y + w * z)
    rot[:, 4] = 1.0 - 2.0 * (x * x + z * z)
    rot[:, 5] = 2.0 * (y * z - w * x)
    rot[:, 6] = 2.0 * (x * z - w * y)
    rot[:, 7] = 2.0 * (y * z + w * x)
    rot[:, 8] = 1.0 - 2.0 * (x * x + y * y)
    return rot


def _retract_rows(q: np.ndarray, t: np.ndarray, rot: np.ndarray, theta: np.ndarray):
    """Vectorized :func:`_retract`."""
    a, b = theta[:, :3], theta[:, 3:]
    s2 = 1.0 + np.einsum('ki,ki->k', a, a)
    s = 1.0 / np.sqrt(s2)
    d = (2.0 / s2)[:, None] * (b + _cross(a, b))
    c0, c1, c2 = a[:, 0] * s, a[:, 1] * s, a[:, 2] * s
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    qn = np.empty_like(q)
    qn[:, 0] = w * s - x * c0 - y * c1 - z * c2
    qn[:, 1] = w * c0 + x * s + y * c2 - z * c1
    qn[:, 2] = w * c1 - x * c2 + y * s + z * c0
    qn[:, 3] = w * c2 + x * c1 - y * c0 + z * s
    qn /= np.sqrt(np.einsum('ki,ki->k', qn, qn))[:, None]
    tn = t + np.einsum('kij,kj->ki', rot.reshape(-1, 3, 3), d)
    return qn, tn


def _step_size_rows(pose0: np.ndarray, q1: np.ndarray, t1: np.ndarray,
                    weights: np.ndarray) -> np.ndarray:
    """Vectorized :func:`_step_size` from poses (k, 8); weights (1,)*4 + (l⁻²,)*4."""
    diff = _pose_rows(q1, t1) - pose0
    diff *= diff
    return np.sqrt(diff @ weights)


def _bounded_step_rows(damped: np.ndarray, theta: np.ndarray, q: np.ndarray, t: np.ndarray,
                       rot: np.ndarray, bounds: tuple[np.ndarray, np.ndarray],
                       max_step2: float, metric: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Vectorized :func:`_bounded_step` for rows: damped (k, 6, 6), theta (k, 6), rot (k, 9).

    Coordinates not (yet) held get an identity row in CᵀW and a zero gap, so their
    multiplier is 0 and every row solves one 3×3 system.
    """
    lo, hi = bounds
    count = theta.shape[0]
    held = np.zeros((count, 3), dtype=bool)
    aim = np.zeros((count, 3))
    c = np.zeros((count, 6, 3))
    c[:, 3:, :] = 2.0 * rot.reshape(-1, 3, 3).transpose(0, 2, 1)
    w = np.linalg.solve(damped, c)
    eye = np.eye(3)
    step = theta
    for _ in range(4):  # at most one pass per coordinate, then the last retraction
        qc, tc = _retract_rows(q, t, rot, step)
        above, below = (tc > hi) & ~held, (tc < lo) & ~held
        added = above | below
        if not added.any():
            break
        aim = np.where(above, hi - t, np.where(below, lo - t, aim))
        held |= added
        mask = held[:, :, None] & held[:, None, :]
        system = np.where(mask, np.einsum('kia,kib->kab', c, w), eye)
        gap = np.where(held, np.einsum('kia,ki->ka', c, theta) - aim, 0.0)
        step = theta - np.einsum('kia,ka->ki', w, np.linalg.solve(system, gap[..., None])[..., 0])
        size2 = (step * step) @ metric
        step = step * np.where(size2 > max_step2, np.sqrt(max_step2 / np.maximum(
            size2, max_step2)), 1.0)[:, None]
    return qc, np.clip(tc, lo, hi)


def _cholesky_factor(h: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Factor h + diag(shift) = L Lᵀ for rows h (k, 36), shift (k, 6); flag PD rows.

    Returns L packed row by row, L[i, j] (j <= i) at i(i+1)/2 + j, as (21, k), and the flags.
    A Cholesky factorization written over the row axis: numpy's batched LAPACK calls cost
    about a microsecond per matrix, this a few tens of nanoseconds.
    """
    a = np.ascontiguousarray(h.T)
    a[_DIAGONAL] += shift.T
    low = np.empty((21, a.shape[1]))
    ok = np.ones(a.shape[1], dtype=bool)
    for j in range(6):
        s = a[7 * j].copy()
        for k in range(j):
            s -= low[_TRI[j][k]] ** 2
        ok &= s > 0.0
        root = np.sqrt(np.where(s > 0.0, s, 1.0))
        low[_TRI[j][j]] = root
        inv = 1.0 / root
        for i in range(j + 1, 6):
            v = a[6 * i + j].copy()
            for k in range(j):
                v -= low[_TRI[i][k]] * low[_TRI[j][k]]
            low[_TRI[i][j]] = v * inv
    return low, ok


def _cholesky_substitute(low: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve L Lᵀ x = g for packed factors ``low`` (21, k) and rows g (k, 6)."""
    b = np.ascontiguousarray(g.T)
    y = [None] * 6
    for i in range(6):
        v = b[i].copy()
        for k in range(i):
            v -= low[_TRI[i][k]] * y[k]
        y[i] = v / low[_TRI[i][i]]
    x = [None] * 6
    for i in range(5, -1, -1):
        v = y[i].copy()
        for k in range(i + 1, 6):
            v -= low[_TRI[k][i]] * x[k]
        x[i] = v / low[_TRI[i][i]]
    return np.stack(x, axis=1)


def _cholesky_solve(h: np.ndarray, g: np.ndarray,
                    shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve (h + diag(shift)) x = g for rows h (k, 36), g (k, 6), shift (k, 6); flag PD rows."""
    low, ok = _cholesky_factor(h, shift)
    return _cholesky_substitute(low, g), ok


def _spd_inverse(h: np.ndarray) -> np.ndarray:
    """
    Return the inverses (k, 36) of symmetric positive definite rows h (k, 36).

    H⁻¹ = L⁻ᵀ L⁻¹ from the row-wise Cholesky factor (NaN where not positive definite); about
    four times faster than np.linalg.inv's per-matrix LAPACK calls.
    """
    low, ok = _cholesky_factor(h, np.zeros((h.shape[0], 6)))
    inv = [[None] * 6 for _ in range(6)]  # L⁻¹, lower triangular
    for i in range(6):
        diagonal = 1.0 / low[_TRI[i][i]]
        inv[i][i] = diagonal
        for j in range(i):
            v = low[_TRI[i][j]] * inv[j][j]
            for k in range(j + 1, i):
                v = v + low[_TRI[i][k]] * inv[k][j]
            inv[i][j] = -v * diagonal
    out = np.empty((6, 6, h.shape[0]))
    for i in range(6):
        for j in range(i + 1):
            v = inv[i][i] * inv[i][j]
            for k in range(i + 1, 6):
                v = v + inv[k][i] * inv[k][j]
            out[i, j] = out[j, i] = v
    out[:, :, ~ok] = np.nan
    return out.reshape(36, -1).T


_TRI = [[i * (i + 1) // 2 + j for j in range(6)] for i in range(6)]


# ----------------------------------------------------------------------------------------------


class _Cables:
    """Constant arrays of the cables of one mask, arranged for the solver's inner loops."""

    def __init__(self, robot: CableRobot, mask: np.ndarray) -> None:
        index = np.flatnonzero(mask)
        self.mask = mask
        mask.setflags(write=False)
        self.m = m = index.size
        self.anchors = robot.frame_anchors[index]
        self.attach = robot.platform_anchors[index]
        self.offsets = robot.length_offsets[index]
        self.offset = bool(np.any(self.offsets))
        self.reach = np.linalg.norm(self.attach, axis=-1)
        self.limits = (None if robot.workspace_min is None
                       else (robot.workspace_min.tolist(), robot.workspace_max.tolist()))
        self.bounds = (None if robot.workspace_min is None
                       else (robot.workspace_min, robot.workspace_max))
        self.inner_bounds = self.inner = None
        if self.bounds is not None:
            margin = _INWARD * (robot.workspace_max - robot.workspace_min)
            self.inner_bounds = (robot.workspace_min + margin, robot.workspace_max - margin)
            self.inner = tuple(bound.tolist() for bound in self.inner_bounds)
        # Λ_i = 2 ũ_iᵀ J_i with J_i = [−[b_i]×, I] (see CableRobot.length_hessians).
        jac = np.zeros((m, 3, 6))
        bx, by, bz = self.attach.T
        jac[:, 0, 1], jac[:, 0, 2] = bz, -by
        jac[:, 1, 0], jac[:, 1, 2] = -bz, bx
        jac[:, 2, 0], jac[:, 2, 1] = by, -bx
        jac[:, :, 3:] = np.eye(3)
        # Σ r_i H_i = 4 Σ w_i J_iᵀJ_i − Σ w_i Λ_iᵀΛ_i + 4 Σ_ik r_i ũ_ik S_k(b_i), w_i = r_i/|d_i|,
        # with S_k(b) the matrix of the a·a and a·b terms of CableRobot.length_hessians.
        gram = 4.0 * np.einsum('nki,nkj->nij', jac, jac)
        turn = np.zeros((3, m, 6, 6))
        eye = np.eye(3)
        for k in range(3):
            outer = eye[k][None, :, None] * self.attach[:, None, :]
            turn[k, :, :3, :3] = 2.0 * (outer + np.swapaxes(outer, 1, 2)) \
                - 4.0 * self.attach[:, k, None, None] * eye
            skew = np.cross(eye[k], -eye)
            turn[k, :, :3, 3:] = -2.0 * skew
            turn[k, :, 3:, :3] = 2.0 * skew
        # Single solve: Λ.ravel() = ũ.ravel() @ jac_flat, H = Λᵀ diag(1 − w) Λ
        # + [w, (r ũ).ravel()] @ curvature.
        self.jac_flat = np.zeros((3 * m, 6 * m))
        for i in range(m):
            self.jac_flat[3 * i:3 * i + 3, 6 * i:6 * i + 6] = 2.0 * jac[i]
        self.curvature_w = gram.reshape(m, 36)
        self.curvature_u = np.swapaxes(turn, 0, 1).reshape(3 * m, 36)
        self.curvature = np.concatenate([self.curvature_w, self.curvature_u])
        self.anchors_augmented = np.hstack([self.anchors, np.ones((m, 1))])
        # Batch: H = coef @ hess_rows with coef = [w | (1 − w) ũ_a ũ_b for a <= b | r ũ_k],
        # blocks of m columns; Λ_iᵀΛ_i = 4 Σ_ab ũ_a ũ_b J_i[a]ᵀ J_i[b]; δ = (r ũ) @ grad_rows.
        pairs = []
        for a, b in _PAIRS:
            block = np.einsum('ni,nj->nij', jac[:, a], jac[:, b])
            if a != b:
                block = block + np.swapaxes(block, 1, 2)
            pairs.append(4.0 * block.reshape(m, 36))
        self.hess_rows = np.concatenate([self.curvature_w] + pairs + [
            turn[k].reshape(m, 36) for k in range(3)])
        self.grad_rows = np.concatenate([2.0 * jac[:, k] for k in range(3)])

    def gram_rows(self, direction: np.ndarray) -> np.ndarray:
        """Return ΛᵀΛ (k, 6, 6) = 4 Σ_i J_iᵀ ũ_i ũ_iᵀ J_i from the directions ũ (3, k, m)."""
        m = self.m
        coef = np.empty((direction.shape[1], 6 * m))
        for p, (a, b) in enumerate(_PAIRS):
            np.multiply(direction[a], direction[b], out=coef[:, p * m:(p + 1) * m])
        return (coef @ self.hess_rows[m:7 * m]).reshape(-1, 6, 6)

    def box_center(self, lengths: np.ndarray) -> np.ndarray:
        """
        Return the centre of the intersection of the boxes |x − a_i| <= ℓ_i + |b_i| (..., 3).

        Clipped to the workspace; where the boxes do not intersect, the midpoint of the
        tightest bounds is used all the same.
        """
        radius = (lengths - self.offsets + self.reach)[..., None]
        low = np.max(self.anchors - radius, axis=-2)
        high = np.min(self.anchors + radius, axis=-2)
        center = 0.5 * (low + high)
        if self.bounds is not None:
            center = np.clip(center, *self.bounds)
        return center

    def evaluate_rows(self, rot: np.ndarray, t: np.ndarray, target: np.ndarray):
        """
        Return chords (3, k, m), lengths, residuals and losses of rows of poses.

        The chords are in the platform frame, Rᵀ(t + R b_i − a_i) = b_i + Rᵀ(t − a_i), so the
        directions need no rotation.
        """
        count = t.shape[0]
        rel = [t[:, j:j + 1] - self.anchors[:, j] for j in range(3)]
        chord = np.empty((3, count, self.m))
        for k in range(3):
            out = chord[k]
            np.multiply(rel[0], rot[:, k:k + 1], out=out)
            out += rel[1] * rot[:, 3 + k:4 + k]
            out += rel[2] * rot[:, 6 + k:7 + k]
            out += self.attach[:, k]
        geometric = np.sqrt(np.einsum('jkm,jkm->km', chord, chord))
        residual = geometric - target
        loss = 0.5 * np.einsum('ki,ki->k', residual, residual)
        return chord, geometric, residual, loss

    @staticmethod
    def directions_rows(chord: np.ndarray, geometric: np.ndarray) -> np.ndarray:
        """Return ũ = Rᵀ d / |d| (3, k, m), platform frame, from platform-frame chords."""
        return chord / geometric

    def gradient_rows(self, direction, residual) -> np.ndarray:
        """Return δ = Λᵀr (k, 6) (eq. 80) from the directions ũ and the residuals."""
        m = self.m
        coef = np.empty((residual.shape[0], 3 * m))
        for k in range(3):
            np.multiply(residual, direction[k], out=coef[:, k * m:(k + 1) * m])
        return coef @ self.grad_rows

    def hessian_rows(self, direction, geometric, residual, far) -> np.ndarray:
        """Return H (k, 36) (eq. 81; Gauss-Newton ΛᵀΛ in ``far`` rows)."""
        m = self.m
        u = direction
        coef = np.empty((residual.shape[0], 10 * m))
        weight = residual / geometric
        for k in range(3):
            np.multiply(residual, u[k], out=coef[:, (7 + k) * m:(8 + k) * m])
        if far.any():
            weight[far] = 0.0
            coef[far, 7 * m:] = 0.0
        coef[:, :m] = weight
        keep = 1.0 - weight
        for p, (a, b) in enumerate(_PAIRS):
            block = coef[:, (1 + p) * m:(2 + p) * m]
            np.multiply(u[a], u[b], out=block)
            block *= keep
        return coef @ self.hess_rows


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_ONES3 = np.ones(3)
_DIAGONAL = np.arange(6) * 7


class ForwardKinematics:
    """
    Newton-Raphson forward kinematics of one cable robot (see the module docstring).

    Parameters
    ----------
    robot : CableRobot
        The robot.
    tolerance : float
        Stop when the size ‖η_{k+1} − η_k‖ (eq. 11, with the robot's characteristic length) of
        a step is below this.
    max_iterations : int
        Cap on the steps of one local solve.
    max_step : float
        Largest size ‖θ‖ (eq. 11) of one step; longer steps are shortened.
    far_residual : float
        RMS residual (m) above which H is replaced by its Gauss-Newton part ΛᵀΛ.
    residual_limit : float
        RMS residual (m) above which a converged warm start counts as a wrong minimum and
        triggers a cold start (raised to 5σ when a length standard deviation σ is given).
    fallback : bool
        Cold-start when a warm start fails or converges to a residual above the limit.
    rotations : array_like (k, 3)
        Rotation vectors (rad) of the orientations a cold start tries, in order.

    """

    def __init__(self, robot: CableRobot, tolerance: float = 1e-10, max_iterations: int = 30,
                 max_step: float = 0.3, far_residual: float = 0.02,
                 residual_limit: float = 1e-3, fallback: bool = True,
                 rotations: np.ndarray = COLD_START_ROTATIONS) -> None:
        """Check the settings and precompute the robot's constant arrays."""
        for name, value in (('tolerance', tolerance), ('max_step', max_step),
                            ('far_residual', far_residual),
                            ('residual_limit', residual_limit)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) \
                    or not math.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, numbers.Integral) \
                or max_iterations < 1:
            raise ValueError(f'max_iterations must be an integer >= 1, got {max_iterations!r}')
        max_iterations = int(max_iterations)
        self.robot = robot
        self._n = robot.n
        self.tolerance = float(tolerance)
        self.max_iterations = max_iterations
        self.max_step = float(max_step)
        self.far_residual = float(far_residual)
        self.residual_limit = float(residual_limit)
        self.fallback = bool(fallback)
        rotations = np.asarray(rotations, dtype=float).reshape(-1, 3)
        if rotations.shape[0] == 0 or not np.all(np.isfinite(rotations)):
            raise ValueError('rotations must hold at least one finite rotation vector')
        self.start_quaternions = _quaternions_from_rotation_vectors(rotations)
        self._inv_l2 = 1.0 / robot.characteristic_length ** 2
        self._metric_diag = np.array([1.0, 1.0, 1.0] + [self._inv_l2] * 3)
        self._metric = np.diag(self._metric_diag)
        self._cables: dict[bytes, _Cables] = {}
        self._full = self._cables_for(np.ones(robot.n, dtype=bool))

    def _cables_for(self, mask: np.ndarray) -> _Cables:
        key = mask.tobytes()
        cables = self._cables.get(key)
        if cables is None:
            used = int(mask.sum())
            if used < 6:
                names = [n for n, k in zip(self.robot.cable_names, mask) if k]
                raise ValueError(f'need at least 6 valid cables, got {used} {names}')
            cables = self._cables[key] = _Cables(self.robot, mask.copy())
        return cables

    # -- validation ------------------------------------------------------------------------------

    def _check(self, lengths, mask, initial, batch: bool):
        n = self._n
        lengths = np.asarray(lengths, dtype=float)
        if batch:
            if lengths.ndim != 2 or lengths.shape[1] != n:
                raise ValueError(f'lengths must have shape (N, {n}), got {lengths.shape}')
        elif lengths.shape != (n,):
            raise ValueError(f'lengths must have shape ({n},), got {lengths.shape}')
        if not batch and mask is None and math.isfinite(sum(lengths.tolist())):
            mask_valid = None  # every cable: the common case, without a mask array
        else:
            mask_valid = np.isfinite(lengths)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != lengths.shape or mask.dtype != bool:
                raise ValueError(f'mask must be booleans of shape {lengths.shape}, '
                                 f'got {mask.dtype} {mask.shape}')
            mask_valid &= mask
        if initial is not None:
            initial = np.asarray(initial, dtype=float)
            want = lengths.shape[:-1] + (8,)
            if initial.shape != want:
                raise ValueError(f'initial must have shape {want}, got {initial.shape}')
            if batch:
                if not np.isfinite(initial).all():
                    raise ValueError('initial pose is not finite')
                if (np.einsum('ki,ki->k', initial[:, :4], initial[:, :4]) < 1e-12).any():
                    raise ValueError('initial pose has a zero rotation quaternion')
        return lengths, mask_valid, initial

    def _limit(self, stddev) -> tuple[float | None, float]:
        if stddev is None:
            return None, self.residual_limit
        stddev = float(stddev)
        if not (math.isfinite(stddev) and stddev > 0):
            raise ValueError(f'stddev must be a finite number > 0, got {stddev}')
        return stddev, max(self.residual_limit, 5.0 * stddev)

    # -- single solve ----------------------------------------------------------------------------

    def solve(self, lengths: np.ndarray, initial: np.ndarray | None = None,
              mask: np.ndarray | None = None, stddev: float | None = None) -> FkResult:
        """
        Return the pose that best explains one set of cable lengths.

        Parameters
        ----------
        lengths : array_like (n,)
            Measured cable lengths, m, in the robot's cable order; non-finite values are
            treated as missing.
        initial : array_like (8,) or None
            Warm start (usually the previous solution); None for a cold start.
        mask : array_like (n,) of bool or None
            Cables to use (at least 6 valid ones); the result is flagged degraded when some
            are left out.
        stddev : float or None
            Cable-length standard deviation σ (m) for the covariance σ²(ΛᵀΛ)⁻¹.

        Raises
        ------
        ValueError
            On wrong shapes, a non-finite initial pose, or fewer than 6 usable cables.

        """
        lengths, mask, initial = self._check(lengths, mask, initial, batch=False)
        stddev, limit = self._limit(stddev)
        if mask is None or mask.all():
            cables = self._full
            used = lengths
        else:
            cables = self._cables_for(mask)
            used = lengths[mask]
        target = used - cables.offsets if cables.offset else used
        cold = initial is None
        start = None if cold else _quaternion_translation_list(initial)
        with np.errstate(invalid='ignore'):
            if not cold:
                best = self._warm(cables, target, *start)
                cold = self.fallback and not self._good(best, cables, limit)
            if cold:
                candidate = self._cold(cables, target, used, limit)
                if initial is None or _better(candidate, best):
                    best = candidate
        q, t, lam, converged, loss, iterations = best
        return FkResult._fast(
            pose=np.array(q + _dual_part(q, t)), iterations=iterations, converged=converged,
            residual_rms=math.sqrt(2.0 * loss / cables.m), cables_used=cables.mask,
            degraded=cables.m < self._n, cold_start=cold, gram=lam.T.dot(lam), stddev=stddev)

    @staticmethod
    def _good(outcome, cables: _Cables, limit: float) -> bool:
        return outcome[3] and 2.0 * outcome[4] <= cables.m * limit * limit

    def _cold(self, cables: _Cables, target: np.ndarray, lengths: np.ndarray, limit: float):
        center = cables.box_center(lengths).tolist()
        best = None
        for q in self.start_quaternions.tolist():
            outcome = self._local(cables, target, q, center)
            if best is None or _better(outcome, best):
                best = outcome
            if self._good(best, cables, limit):
                break
        return best

    def _warm(self, cables: _Cables, target: np.ndarray, q: list, t: list):
        """
        Run :meth:`_local` from a warm start; once more from inside if it stalls on a bound.

        A local solve that ends held on a workspace bound (not converged) started in the
        basin of a minimum outside the workspace; the retry starts from the same orientation
        with the position at least ``_INWARD`` of the workspace extent inside every bound.
        """
        outcome = self._local(cables, target, q, t)
        if outcome[3] or cables.inner is None or not _on_bound(outcome[1], cables.limits):
            return outcome
        retry = self._local(cables, target, q, _clip(t, cables.inner))
        return retry if _better(retry, outcome) else outcome

    def _warm_rows(self, cables: _Cables, target: np.ndarray, q: np.ndarray,
                   t: np.ndarray) -> '_Outcomes':
        """Vectorized :meth:`_warm`."""
        state = self._local_rows(cables, target, q, t)
        if cables.inner is None:
            return state
        lo, hi = cables.bounds
        stalled = np.flatnonzero(~state.converged & (
            (state.t - lo < _ON_BOUND) | (hi - state.t < _ON_BOUND)).any(axis=1))
        if stalled.size:
            state.merge(stalled, self._local_rows(cables, target[stalled], q[stalled],
                                                  np.clip(t[stalled], *cables.inner_bounds)))
        return state

    def _local(self, cables: _Cables, target: np.ndarray, q: list, t: list):
        """
        Run the safeguarded Newton iteration; return (Q, t, Λ, converged, loss, iterations).

        The hot path of tracking: Python floats for the pose, one numpy call per array step.
        Small products use ``ndarray.dot`` (BLAS): ``@`` (the matmul ufunc) costs 0.3 µs more
        per call here, and 2 µs for the transposed ΛᵀΛ.
        """
        limits = cables.limits
        if limits is not None:
            t = _clip(t, limits)
        inv_l2, tol, max_step2 = self._inv_l2, self.tolerance, self.max_step ** 2
        anchors, attach, jac_flat = cables.anchors_augmented, cables.attach, cables.jac_flat
        curvature, m = cables.curvature, cables.m
        far_loss = 0.5 * m * self.far_residual ** 2
        settle = _CHECK_RATIO * tol
        rot = _rotation_list(q)
        chord, geometric, residual, loss = _evaluate(anchors, attach, target, rot, t)
        dual = _dual_part(q, t)
        mu = mu_start = 0.0
        fresh, converged, iterations, moved = True, False, 0, math.inf
        lam = grad = hess = None
        full = settled = False
        while iterations < self.max_iterations:
            iterations += 1
            if fresh:
                direction = chord / geometric[:, None]
                lam = direction.ravel().dot(jac_flat).reshape(m, 6)
                grad = residual.dot(lam)
                if settled:
                    # After an undamped full Newton step the Hessian has moved by O(step):
                    # the step with it and the new gradient is the Newton step to relative
                    # O(step). Below the tolerance, that is the last step: take it, done.
                    a0, a1, a2, b0, b1, b2 = _solve6(hess, grad).tolist()
                    qc, tc = _retract(q, t, rot, (-a0, -a1, -a2, -b0, -b1, -b2))
                    inside = limits is None or _clip(tc, limits) is tc
                    if inside and _step_size(q, dual, qc, _dual_part(qc, tc), inv_l2) < tol:
                        q, t = qc, tc
                        converged = True
                        break
                full = not (loss > far_loss and moved > _NEAR_STEP)
                if full:
                    weight = residual / geometric
                    coef = np.concatenate((weight, (residual[:, None] * direction).ravel()))
                    hess = (lam.T * (1.0 - weight)).dot(lam) + coef.dot(curvature).reshape(6, 6)
                else:
                    hess = lam.T.dot(lam)
                fresh = False
            damped = hess if mu == 0.0 else hess + mu * self._metric
            while not _positive_definite(damped):
                if mu_start == 0.0:
                    mu_start = self._mu_start(hess)
                mu = max(mu * _MU_UP, mu_start)
                damped = hess + mu * self._metric
            a0, a1, a2, b0, b1, b2 = _solve6(damped, grad).tolist()
            size2 = a0 * a0 + a1 * a1 + a2 * a2 + inv_l2 * (b0 * b0 + b1 * b1 + b2 * b2)
            scale = -1.0 if size2 <= max_step2 else -math.sqrt(max_step2 / size2)
            qc, tc = _retract(q, t, rot, (scale * a0, scale * a1, scale * a2,
                                          scale * b0, scale * b1, scale * b2))
            newton = full and mu == 0.0 and scale == -1.0
            pressed = limits is not None and _clip(tc, limits) is not tc
            if pressed:
                qc, tc = _bounded_step(damped, np.array((-a0, -a1, -a2, -b0, -b1, -b2)),
                                       q, t, rot, limits, max_step2, inv_l2)
                newton = False
            dual_c = _dual_part(qc, tc)
            if _step_size(q, dual, qc, dual_c, inv_l2) < tol:
                # Held on a bound, the loss still falls outward: a minimum outside the
                # workspace (for CoGiRo, toward the mirror image), not a solution.
                q, t = qc, tc
                converged = not pressed
                break
            rot_c = _rotation_list(qc)
            chord_c, geometric_c, residual_c, loss_c = _evaluate(anchors, attach, target,
                                                                 rot_c, tc)
            if loss_c < loss * _NOT_WORSE:
                q, t, rot, dual = qc, tc, rot_c, dual_c
                chord, geometric, residual, loss = chord_c, geometric_c, residual_c, loss_c
                fresh = True
                moved = abs(scale) * math.sqrt(size2)
                mu = 0.0 if mu <= mu_start else mu * _MU_DOWN
                settled = newton and moved * moved < settle
            else:
                if mu_start == 0.0:
                    mu_start = self._mu_start(hess)
                mu = max(mu * _MU_UP, mu_start)
                settled = False
        return q, t, lam, converged, loss, iterations

    def _mu_start(self, hess: np.ndarray) -> float:
        """Return the first damping μ: a small fraction of the largest scaled diagonal of H."""
        return _MU_START * max(float(np.max(np.abs(np.diag(hess)) / self._metric_diag)),
                               1e-300)

    # -- batch solve -----------------------------------------------------------------------------

    def solve_batch(self, lengths: np.ndarray, initial: np.ndarray | None = None,
                    mask: np.ndarray | None = None,
                    stddev: float | None = None) -> FkBatchResult:
        """
        Solve N measurements at once, vectorized over N; row k equals ``solve`` of row k.

        Parameters
        ----------
        lengths : array_like (N, n)
            Measured cable lengths, m; non-finite values are treated as missing.
        initial : array_like (N, 8) or None
            Start of each row; None cold-starts every row.
        mask : array_like (N, n) of bool or None
            Cables to use per row (at least 6 valid ones per row).
        stddev : float or None
            Cable-length standard deviation σ (m) for the covariances.

        """
        lengths, mask, initial = self._check(lengths, mask, initial, batch=True)
        stddev, limit = self._limit(stddev)
        count, n = lengths.shape
        cold = np.zeros(count, dtype=bool)
        out = _Outcomes.empty(count)
        used_cables = np.empty(count)
        if mask.all():
            patterns, groups = mask[:1], None
        else:
            patterns, groups = np.unique(mask, axis=0, return_inverse=True)
            groups = groups.ravel()
        with np.errstate(invalid='ignore'), _one_blas_thread():
            for g, pattern in enumerate(patterns):
                if groups is None:
                    rows, used = slice(None), lengths
                else:
                    rows = np.flatnonzero(groups == g)
                    used = lengths[rows][:, pattern]
                cables = self._cables_for(pattern)
                target = used - cables.offsets
                if initial is None:
                    state = self._cold_rows(cables, target, used, limit)
                    cold[rows] = True
                else:
                    state = self._warm_rows(cables, target,
                                            *_quaternion_translation_rows(initial[rows]))
                    if self.fallback:
                        bad = np.flatnonzero(~state.good(cables, limit))
                        if bad.size:
                            state.merge(bad, self._cold_rows(cables, target[bad], used[bad],
                                                             limit))
                            cold[np.arange(count)[rows][bad]] = True
                if groups is None:
                    out = state
                else:
                    for name in _Outcomes.FIELDS:
                        getattr(out, name)[rows] = getattr(state, name)
                used_cables[rows] = cables.m
        return FkBatchResult(
            pose=_pose_rows(out.q, out.t), iterations=out.iterations, converged=out.converged,
            residual_rms=np.sqrt(2.0 * out.loss / used_cables), cables_used=mask,
            degraded=used_cables < n, cold_start=cold, stddev=stddev, solver=self)

    def _cold_rows(self, cables: _Cables, target: np.ndarray, lengths: np.ndarray,
                   limit: float) -> '_Outcomes':
        center = cables.box_center(lengths)
        state = None
        todo = np.arange(target.shape[0])
        for q0 in self.start_quaternions:
            q = np.broadcast_to(q0, (todo.size, 4))
            trial = self._local_rows(cables, target[todo], q, center[todo])
            if state is None:
                state = trial
            else:
                state.merge(todo, trial)
            todo = np.flatnonzero(~state.good(cables, limit))
            if todo.size == 0:
                break
        return state

    def _local_rows(self, cables: _Cables, target: np.ndarray, q: np.ndarray,
                    t: np.ndarray) -> '_Outcomes':
        """Run :meth:`_local` on every row, in chunks of rows that stay in cache."""
        count = target.shape[0]
        out = _Outcomes.empty(count)
        for k in range(0, count, _CHUNK):
            part = slice(k, k + _CHUNK)
            self._local_chunk(cables, target[part], q[part], t[part],
                              tuple(getattr(out, name)[part] for name in _Outcomes.FIELDS))
        return out

    def _local_chunk(self, cables: _Cables, target: np.ndarray, q: np.ndarray,
                     t: np.ndarray, out: tuple) -> None:
        """
        Vectorized :meth:`_local`, numpy over the rows; results into ``out`` (views).

        ``out`` holds Q, t, converged, loss and iterations of the chunk's rows.

        Rows leave the working set when they converge; while every row is still in it, whole
        arrays are used instead of gathering rows.
        """
        count = target.shape[0]
        q = np.array(q, dtype=float)
        t = np.array(t, dtype=float)
        if cables.bounds is not None:
            t = np.clip(t, *cables.bounds)
        inv_l2, tol, max_step2 = self._inv_l2, self.tolerance, self.max_step ** 2
        far_loss = 0.5 * cables.m * self.far_residual ** 2
        settle = _CHECK_RATIO * tol
        metric = self._metric_diag
        rot = _rotation_rows(q)
        pose = _pose_rows(q, t)
        weights = np.array([1.0] * 4 + [inv_l2] * 4)
        chord, geometric, residual, loss = cables.evaluate_rows(rot, t, target)
        grad, hess = np.zeros((count, 6)), np.zeros((count, 36))
        factor = np.zeros((21, count))
        mu, mu_start = np.zeros(count), np.zeros(count)
        moved = np.full(count, np.inf)
        full = np.zeros(count, dtype=bool)
        settled = np.zeros(count, dtype=bool)
        fresh = np.ones(count, dtype=bool)
        converged = np.zeros(count, dtype=bool)
        iterations = np.zeros(count, dtype=int)
        active = np.arange(count)
        for _ in range(self.max_iterations):
            if active.size == 0:
                break
            rows = slice(None) if active.size == count else active
            iterations[rows] += 1
            new = active[fresh[rows]]
            if new.size:
                pick = slice(None) if new.size == count else new
                u = cables.directions_rows(chord[:, pick], geometric[pick])
                grad[pick] = cables.gradient_rows(u, residual[pick])
                check = settled[pick]
                if check.any():
                    # The single solve's last-step check: the previous Hessian's factor and
                    # the new gradient; rows whose step is below the tolerance are done.
                    sub = new[check]
                    qc, tc = _retract_rows(q[sub], t[sub], rot[sub],
                                           -_cholesky_substitute(factor[:, sub], grad[sub]))
                    small = _step_size_rows(pose[sub], qc, tc, weights) < tol
                    if cables.bounds is not None:
                        small &= (np.clip(tc, *cables.bounds) == tc).all(axis=1)
                    if small.any():
                        done = sub[small]
                        q[done], t[done] = qc[small], tc[small]
                        converged[done] = True
                        left = ~converged[new]
                        keep = ~converged[active]
                        active, new = active[keep], new[left]
                        u = u[:, left]
                        pick = slice(None) if new.size == count else new
                        rows = slice(None) if active.size == count else active
                        if active.size == 0:
                            break
                far = (loss[pick] > far_loss) & (moved[pick] > _NEAR_STEP)
                full[pick] = ~far
                hess[pick] = cables.hessian_rows(u, geometric[pick], residual[pick], far)
                fresh[pick] = False
            low, ok = _cholesky_factor(hess[rows], mu[rows, None] * metric)
            theta = _cholesky_substitute(low, grad[rows])
            while not ok.all():
                bad = np.flatnonzero(~ok)
                sick = active[bad]
                unset = sick[mu_start[sick] == 0.0]
                mu_start[unset] = _mu_start_rows(hess[unset], metric)
                mu[sick] = np.maximum(mu[sick] * _MU_UP, mu_start[sick])
                low[:, bad], ok[bad] = _cholesky_factor(hess[sick], mu[sick, None] * metric)
                theta[bad] = _cholesky_substitute(low[:, bad], grad[sick])
            factor[:, rows] = low
            whole = active.size == count
            size2 = (theta * theta) @ metric
            scale = np.where(size2 <= max_step2, -1.0,
                             -np.sqrt(max_step2 / np.maximum(size2, max_step2)))
            solution = theta
            theta = theta * scale[:, None]
            step = np.abs(scale) * np.sqrt(size2)
            q_a, t_a = q[rows], t[rows]
            qc, tc = _retract_rows(q_a, t_a, rot[rows], theta)
            newton = full[rows] & (mu[rows] == 0.0) & (scale == -1.0)
            pressed = np.zeros(newton.size, dtype=bool)
            if cables.bounds is not None:
                pressed = (np.clip(tc, *cables.bounds) != tc).any(axis=1)
                out_of = np.flatnonzero(pressed)
                if out_of.size:
                    newton[out_of] = False
                    held = active[out_of]
                    damped = hess[held].reshape(-1, 6, 6) + mu[held, None, None] * self._metric
                    qc[out_of], tc[out_of] = _bounded_step_rows(
                        damped, -solution[out_of], q[held], t[held], rot[held], cables.bounds,
                        max_step2, metric)
            small = _step_size_rows(pose[rows], qc, tc, weights) < tol
            if small.any():
                done = active[small]
                q[done], t[done] = qc[small], tc[small]
                converged[done] = ~pressed[small]
                keep = ~small
                active, qc, tc, step = active[keep], qc[keep], tc[keep], step[keep]
                newton = newton[keep]
                whole = False
            rest = slice(None) if whole else active
            rot_c = _rotation_rows(qc)
            chord_c, geometric_c, residual_c, loss_c = cables.evaluate_rows(rot_c, tc,
                                                                            target[rest])
            accept = loss_c < loss[rest] * _NOT_WORSE
            if whole and accept.all():
                q, t, rot, chord = qc, tc, rot_c, chord_c
                pose = _pose_rows(q, t)
                geometric, residual, loss, moved = geometric_c, residual_c, loss_c, step
                fresh[:] = True
                mu = np.where(mu <= mu_start, 0.0, mu * _MU_DOWN)
                settled = newton & (step * step < settle)
            else:
                up = active[accept]
                q[up], t[up], rot[up] = qc[accept], tc[accept], rot_c[accept]
                pose[up] = _pose_rows(q[up], t[up])
                chord[:, up] = chord_c[:, accept]
                geometric[up], residual[up] = geometric_c[accept], residual_c[accept]
                loss[up] = loss_c[accept]
                moved[up] = step[accept]
                fresh[up] = True
                mu[up] = np.where(mu[up] <= mu_start[up], 0.0, mu[up] * _MU_DOWN)
                settled[up] = newton[accept] & (step[accept] ** 2 < settle)
                down = active[~accept]
                unset = down[mu_start[down] == 0.0]
                mu_start[unset] = _mu_start_rows(hess[unset], metric)
                mu[down] = np.maximum(mu[down] * _MU_UP, mu_start[down])
                settled[down] = False
        for view, value in zip(out, (q, t, converged, loss, iterations)):
            view[...] = value


def _mu_start_rows(hess: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """Vectorized :meth:`ForwardKinematics._mu_start` for rows of Hessians (k, 36)."""
    diagonal = np.abs(hess[:, _DIAGONAL]) / metric
    return _MU_START * np.maximum(diagonal.max(axis=1, initial=0.0), 1e-300)


def _better(a: tuple, b: tuple) -> bool:
    """
    Return whether local outcome a beats b: converged first, then the smaller loss.

    Losses within rounding (``_NOT_WORSE``) tie and keep b, the earlier: several cold-start
    orientations reach the same minimum (also as −η), and the batch must pick as the single
    solve does.
    """
    if a[3] != b[3]:
        return a[3]
    return a[4] * _NOT_WORSE < b[4]


class _Outcomes:
    """Outcomes of local solves over rows: Q, t, converged, loss, iterations."""

    FIELDS = ('q', 't', 'converged', 'loss', 'iterations')

    def __init__(self, q, t, converged, loss, iterations) -> None:
        self.q, self.t = q, t
        self.converged, self.loss, self.iterations = converged, loss, iterations

    @classmethod
    def empty(cls, count: int) -> '_Outcomes':
        return cls(np.empty((count, 4)), np.empty((count, 3)), np.empty(count, dtype=bool),
                   np.empty(count), np.empty(count, dtype=int))

    def good(self, cables: _Cables, limit: float) -> np.ndarray:
        return self.converged & (2.0 * self.loss <= cables.m * limit * limit)

    def merge(self, rows: np.ndarray, other: '_Outcomes') -> None:
        """Take the rows of ``other`` (standing for ``rows`` of self) that beat self's."""
        mine, loss = self.converged[rows], self.loss[rows]
        better = np.where(other.converged != mine, other.converged,
                          other.loss * _NOT_WORSE < loss)
        for name in self.FIELDS:
            getattr(self, name)[rows[better]] = getattr(other, name)[better]
