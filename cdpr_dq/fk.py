"""
Forward kinematics of cable robots: Newton-Raphson on unit dual quaternions (paper §12).

Given measured cable lengths ℓ the solver minimizes the loss b(η) = ½|L(η) − ℓ|² (eq. 77) over
unit poses η with the retraction θ ↦ η·normalize(1 + θ) (eq. 79): the gradient δ = Λᵀ r
(eq. 80, r = L(η) − ℓ) and the Hessian H (eq. 81) are Lie derivatives, and the Newton step is
θ = −H⁻¹δ, η ← η·normalize(1 + θ) (eq. 82), in the basis (i, j, k, εi, εj, εk).

Safeguards: when H is not positive definite, or a step does not lower the loss, the step is
damped, θ = −(H + μD)⁻¹δ with D = diag(1, 1, 1, l⁻², l⁻², l⁻²) (Levenberg-Marquardt on the same
parameterization, l the characteristic length), μ growing until the loss decreases; only steps
that lower the loss are accepted and the size ‖θ‖ (eq. 11) of a step is limited. Positions are
kept inside the robot's workspace bounds. Iteration stops when the size (eq. 11) of the change
η_{k+1} − η_k is below the tolerance, or at the iteration cap.

Cold start (no initial pose, or a warm start that failed or converged to a residual far above
the measurement noise): a position estimate from the intersection of the boxes |x − a_i| ≤
ℓ_i + |b_i| (per axis), clipped to the workspace, then several orientations; the converged,
in-bounds solution with the smallest residual is kept.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .robot import CableRobot, RobotConfigError

# Orientations tried by a cold start, as rotation vectors (rad), identity first.
COLD_START_ROTATIONS = np.array([
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 0.5 * math.pi], [0.0, 0.0, -0.5 * math.pi], [0.0, 0.0, math.pi],
    [0.5 * math.pi, 0.0, 0.0], [-0.5 * math.pi, 0.0, 0.0],
    [0.0, 0.5 * math.pi, 0.0], [0.0, -0.5 * math.pi, 0.0],
])

try:
    # The gufuncs behind np.linalg.cholesky / solve: the public wrappers cost ~3 µs of checks
    # per 6×6 call, several times the factorization itself. A failed factorization gives NaN.
    from numpy.linalg import _umath_linalg as _gufuncs
    _cholesky_lo, _solve6 = _gufuncs.cholesky_lo, _gufuncs.solve1
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _cholesky_lo, _solve6 = None, np.linalg.solve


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


_MU_UP = 8.0
_MU_DOWN = 1.0 / 8.0
_MU_START = 1e-4  # relative to the largest scaled diagonal entry of H


@dataclasses.dataclass(frozen=True)
class FkResult:
    """
    Outcome of one forward-kinematics solve.

    Attributes
    ----------
    pose : ndarray (8,)
        Unit dual quaternion of the platform (eq. 21).
    iterations : int
        Newton / damped steps computed (of the last local solve when cold-starting).
    converged : bool
        The last step was smaller than the tolerance (size, eq. 11) within the iteration cap.
    residual_rms : float
        RMS of L(η) − ℓ over the cables used, m.
    cables_used : ndarray (n,) of bool
        Cables that entered the solve.
    degraded : bool
        Fewer than all cables were used.
    cold_start : bool
        The result comes from a cold start.
    condition : float
        Condition number of Λ (over the cables used) at the solution.
    covariance : ndarray (6, 6) or None
        σ²(ΛᵀΛ)⁻¹ for a cable-length standard deviation σ (m): covariance of θ in
        η_estimate = η_true·normalize(1 + θ), basis (i, j, k, εi, εj, εk), platform (body)
        frame. θ = ½a + ½εb, so the covariance of the rotation vector a (rad) and translation
        b (m) is 4 times this. None when no σ was given.

    """

    pose: np.ndarray
    iterations: int
    converged: bool
    residual_rms: float
    cables_used: np.ndarray
    degraded: bool
    cold_start: bool
    condition: float
    covariance: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class FkBatchResult:
    """The fields of :class:`FkResult` stacked over N measurements (leading axis N)."""

    pose: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    residual_rms: np.ndarray
    cables_used: np.ndarray
    degraded: np.ndarray
    cold_start: np.ndarray
    condition: np.ndarray
    covariance: np.ndarray | None

    def __len__(self) -> int:
        """Return N."""
        return len(self.pose)

    def __getitem__(self, k: int) -> FkResult:
        """Return row ``k`` as an :class:`FkResult`."""
        return FkResult(
            pose=self.pose[k], iterations=int(self.iterations[k]),
            converged=bool(self.converged[k]), residual_rms=float(self.residual_rms[k]),
            cables_used=self.cables_used[k], degraded=bool(self.degraded[k]),
            cold_start=bool(self.cold_start[k]), condition=float(self.condition[k]),
            covariance=None if self.covariance is None else self.covariance[k])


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


def _retract(q: list, t: list, rot: list, theta: list) -> tuple[list, list]:
    """
    Return (q, t) of η·normalize(1 + θ) (eq. 79, 82).

    normalize(1 + θ) with θ = α + εβ has the quaternion (1, α)/√(1 + |α|²) and the
    translation 2(β + α × β)/(1 + |α|²).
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
    qn = [w * s - x * c0 - y * c1 - z * c2,
          w * c0 + x * s + y * c2 - z * c1,
          w * c1 - x * c2 + y * s + z * c0,
          w * c2 + x * c1 - y * c0 + z * s]
    norm = 1.0 / math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
    qn = [v * norm for v in qn]
    r0, r1, r2 = rot
    tn = [t[0] + r0[0] * d0 + r0[1] * d1 + r0[2] * d2,
          t[1] + r1[0] * d0 + r1[1] * d1 + r1[2] * d2,
          t[2] + r2[0] * d0 + r2[1] * d1 + r2[2] * d2]
    return qn, tn


def _step_size(q0: list, t0: list, q1: list, t1: list, inv_l2: float) -> float:
    """Return ‖η₁ − η₀‖ = (|ΔQ|² + l⁻²|ΔB|²)^½ (eq. 11)."""
    e0, e1, e2, e3 = _dual_part(q0, t0)
    f0, f1, f2, f3 = _dual_part(q1, t1)
    d0, d1, d2, d3 = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2], q1[3] - q0[3]
    f0, f1, f2, f3 = f0 - e0, f1 - e1, f2 - e2, f3 - e3
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
                     + inv_l2 * (f0 * f0 + f1 * f1 + f2 * f2 + f3 * f3))


def _clip(t: list, limits: tuple[list, list]) -> list:
    lo, hi = limits
    return [min(max(t[0], lo[0]), hi[0]), min(max(t[1], lo[1]), hi[1]),
            min(max(t[2], lo[2]), hi[2])]


def _array3(rot: list) -> np.ndarray:
    return np.array(rot)


def _evaluate(augmented: np.ndarray, anchors: np.ndarray, target: np.ndarray, rot: list,
              t: list):
    """
    Return chords d_i = R b_i + t − a_i, their lengths, the residuals and the loss (eq. 77).

    One product with the augmented attachment points [b_i, 1] and the 4×3 matrix [Rᵀ; tᵀ].
    """
    r0, r1, r2 = rot
    chord = augmented @ np.array(((r0[0], r1[0], r2[0]), (r0[1], r1[1], r2[1]),
                                  (r0[2], r1[2], r2[2]), t)) - anchors
    geometric = np.sqrt(np.einsum('ij,ij->i', chord, chord))
    residual = geometric - target
    return chord, geometric, residual, 0.5 * float(residual @ residual)


def _pose_array(q, t) -> np.ndarray:
    """Return η = Q + ½εtQ (..., 8) of quaternions (..., 4) and translations (..., 3)."""
    q = np.asarray(q, dtype=float)
    t = np.asarray(t, dtype=float)
    out = np.empty(np.broadcast_shapes(q.shape[:-1], t.shape[:-1]) + (8,))
    w, v = q[..., 0], q[..., 1:]
    out[..., :4] = q
    out[..., 4] = -0.5 * np.sum(t * v, axis=-1)
    out[..., 5:] = 0.5 * (w[..., None] * t + _cross(t, v))
    return out


def _quaternion_translation(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (Q (..., 4), t (..., 3)) of poses (..., 8), Q normalized, t = 2 B Q̄."""
    pose = np.asarray(pose, dtype=float)
    q = pose[..., :4] / np.linalg.norm(pose[..., :4], axis=-1, keepdims=True)
    b = pose[..., 4:]
    w, v = q[..., :1], q[..., 1:]
    t = 2.0 * (w * b[..., 1:] - b[..., :1] * v + _cross(v, b[..., 1:]))
    return q, t


def _quaternion_translation_list(pose: np.ndarray) -> tuple[list, list]:
    """Return (Q, t) of one pose (8,) as lists of floats, Q normalized, t = 2 B Q̄."""
    w, x, y, z, b0, b1, b2, b3 = pose.tolist()
    norm = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * norm, x * norm, y * norm, z * norm
    return [w, x, y, z], [2.0 * (w * b1 - b0 * x + y * b3 - z * b2),
                          2.0 * (w * b2 - b0 * y + z * b1 - x * b3),
                          2.0 * (w * b3 - b0 * z + x * b2 - y * b1)]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return a × b over the last axis (np.cross costs tens of microseconds per call)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _quaternions_from_rotation_vectors(rotvec: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    scale = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5)
    return np.concatenate([np.cos(half), scale * rotvec], axis=-1)


# ----------------------------------------------------------------------------------------------


class _Cables:
    """Constant arrays of the cables of one mask, arranged for the solver's inner loop."""

    def __init__(self, robot: CableRobot, mask: np.ndarray) -> None:
        index = np.flatnonzero(mask)
        self.mask = mask
        self.m = index.size
        self.anchors = robot.frame_anchors[index]
        self.attach = robot.platform_anchors[index]
        self.offsets = robot.length_offsets[index]
        self.reach = np.linalg.norm(self.attach, axis=-1)
        m = self.m
        jac = np.zeros((m, 3, 6))
        bx, by, bz = self.attach.T
        jac[:, 0, 1], jac[:, 0, 2] = bz, -by
        jac[:, 1, 0], jac[:, 1, 2] = -bz, bx
        jac[:, 2, 0], jac[:, 2, 1] = by, -bx
        jac[:, :, 3:] = np.eye(3)
        # Λ_i = 2 ũ_iᵀ J_i with J_i = [−[b_i]×, I] (see CableRobot.length_hessians).
        self.jac2 = 2.0 * jac
        gram = np.einsum('nki,nkj->nij', jac, jac).reshape(m, 36)
        turn = np.zeros((m, 3, 6, 6))
        eye = np.eye(3)
        for k in range(3):
            e = eye[k]
            outer = e[None, :, None] * self.attach[:, None, :]
            turn[:, k, :3, :3] = 0.5 * (outer + np.swapaxes(outer, 1, 2)) \
                - self.attach[:, k, None, None] * eye
            skew = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
            turn[:, k, :3, 3:] = -0.5 * skew
            turn[:, k, 3:, :3] = 0.5 * skew
        # Σ r_i H_i = 4 Σ (r_i/|d_i|) J_iᵀJ_i − Σ (r_i/|d_i|) Λ_iᵀΛ_i + 4 Σ_ik r_i ũ_ik S(e_k).
        self.curvature = 4.0 * np.concatenate([gram, turn.reshape(3 * m, 36)])
        self.curvature_w = self.curvature[:m].copy()
        self.curvature_u = self.curvature[m:].copy()
        # Λ.ravel() = ũ.ravel() @ jac_flat: the per-cable products as one block-diagonal matrix.
        self.jac_flat = np.zeros((3 * m, 6 * m))
        for i in range(m):
            self.jac_flat[3 * i:3 * i + 3, 6 * i:6 * i + 6] = self.jac2[i]
        self.augmented = np.hstack([self.attach, np.ones((m, 1))])
        self.limits = (None if robot.workspace_min is None
                       else (robot.workspace_min.tolist(), robot.workspace_max.tolist()))
        self.bounds = (None if robot.workspace_min is None
                       else (robot.workspace_min, robot.workspace_max))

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


class ForwardKinematics:
    """
    Newton-Raphson forward kinematics of one cable robot (see the module docstring).

    Parameters
    ----------
    robot : CableRobot
        The robot.
    tolerance : float
        Stop when the size ‖η_{k+1} − η_k‖ (eq. 11, characteristic length of the robot) of a
        step is below this.
    max_iterations : int
        Cap on the steps of one local solve.
    max_step : float
        Largest size ‖θ‖ (eq. 11) of one step; longer steps are shortened.
    residual_limit : float
        RMS residual (m) above which a converged warm start counts as a wrong minimum and
        triggers a cold start (raised to 5σ when a length standard deviation σ is given).
    fallback : bool
        Cold-start when a warm start fails (or converges to a residual above the limit).
    rotations : array_like (k, 3)
        Rotation vectors (rad) of the orientations a cold start tries, in order.

    """

    def __init__(self, robot: CableRobot, tolerance: float = 1e-10, max_iterations: int = 30,
                 max_step: float = 0.5, residual_limit: float = 1e-3, fallback: bool = True,
                 rotations: np.ndarray = COLD_START_ROTATIONS) -> None:
        """Check the settings and precompute the robot's constant arrays."""
        for name, value in (('tolerance', tolerance), ('max_step', max_step),
                            ('residual_limit', residual_limit)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        if int(max_iterations) != max_iterations or max_iterations < 1:
            raise ValueError(f'max_iterations must be an integer >= 1, got {max_iterations!r}')
        self.robot = robot
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.max_step = float(max_step)
        self.residual_limit = float(residual_limit)
        self.fallback = bool(fallback)
        rotations = np.asarray(rotations, dtype=float).reshape(-1, 3)
        self.start_quaternions = _quaternions_from_rotation_vectors(rotations)
        self._inv_l2 = 1.0 / robot.characteristic_length ** 2
        self._metric = np.diag([1.0, 1.0, 1.0] + [self._inv_l2] * 3)
        self._metric_diag = np.diag(self._metric).copy()
        self._cables: dict[bytes, _Cables] = {}
        self._full = self._cables_for(np.ones(robot.n, dtype=bool))

    def _cables_for(self, mask: np.ndarray) -> _Cables:
        key = np.packbits(mask).tobytes() + bytes([mask.size % 8])
        cables = self._cables.get(key)
        if cables is None:
            if mask.sum() < 6:
                raise ValueError(f'need at least 6 valid cables, got {int(mask.sum())} '
                                 f'({[n for n, k in zip(self.robot.cable_names, mask) if k]})')
            cables = self._cables[key] = _Cables(self.robot, mask.copy())
        return cables

    # -- validation ------------------------------------------------------------------------------

    def _check(self, lengths, mask, initial, batch: bool):
        n = self.robot.n
        lengths = np.asarray(lengths, dtype=float)
        shape = (lengths.shape[0], n) if batch and lengths.ndim == 2 else (n,)
        if lengths.shape != shape or (batch and lengths.ndim != 2):
            want = f'(N, {n})' if batch else f'({n},)'
            raise ValueError(f'lengths must have shape {want}, got {lengths.shape}')
        finite = np.isfinite(lengths)
        if mask is None:
            mask = finite
        else:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != lengths.shape:
                raise ValueError(f'mask must have shape {lengths.shape}, got {mask.shape}')
            mask = mask & finite
        if initial is not None:
            initial = np.asarray(initial, dtype=float)
            want = lengths.shape[:-1] + (8,)
            if initial.shape != want:
                raise ValueError(f'initial must have shape {want}, got {initial.shape}')
            if not np.all(np.isfinite(initial)):
                raise ValueError('initial pose is not finite')
        return lengths, mask, initial

    @staticmethod
    def _sigma(stddev) -> float | None:
        if stddev is None:
            return None
        stddev = float(stddev)
        if not (math.isfinite(stddev) and stddev > 0):
            raise ValueError(f'stddev must be a finite number > 0, got {stddev}')
        return stddev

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
            Cables to use (at least 6); the result is flagged degraded when some are left out.
        stddev : float or None
            Cable-length standard deviation σ (m) for the covariance σ²(ΛᵀΛ)⁻¹.

        """
        lengths, mask, initial = self._check(lengths, mask, initial, batch=False)
        sigma = self._sigma(stddev)
        cables = self._full if mask.all() else self._cables_for(mask)
        target = lengths[cables.mask] - cables.offsets
        limit = self.residual_limit if sigma is None else max(self.residual_limit, 5.0 * sigma)
        cold = initial is None
        with np.errstate(invalid='ignore'):
            if not cold:
                q, t = _quaternion_translation_list(initial)
                best = self._local(cables, target, q, t)
                if self.fallback and not self._good(best, cables, limit):
                    cold = True
            if cold:
                candidate = self._cold(cables, target, lengths[cables.mask], limit)
                if initial is None or _better(candidate, best, cables):
                    best = candidate
        return self._result(best, cables, sigma, cold)

    def _good(self, outcome, cables, limit) -> bool:
        converged, loss = outcome[3], outcome[4]
        return converged and math.sqrt(2.0 * loss / cables.m) <= limit

    def _cold(self, cables: _Cables, target: np.ndarray, lengths: np.ndarray, limit: float):
        center = cables.box_center(lengths).tolist()
        best = None
        for q in self.start_quaternions.tolist():
            outcome = self._local(cables, target, q, center)
            if best is None or _better(outcome, best, cables):
                best = outcome
            if self._good(best, cables, limit):
                break
        return best

    def _local(self, cables: _Cables, target: np.ndarray, q: list, t: list):
        """
        Run the safeguarded Newton iteration; return (q, t, Λ, converged, loss, iterations).

        The hot path of tracking: Python floats for the pose, one numpy call per array step.
        """
        limits = cables.limits
        if limits is not None:
            t = _clip(t, limits)
        inv_l2, tol, max_step2 = self._inv_l2, self.tolerance, self.max_step ** 2
        augmented, anchors, jac_flat = cables.augmented, cables.anchors, cables.jac_flat
        curv_w, curv_u, m = cables.curvature_w, cables.curvature_u, cables.m
        rot = _rotation_list(q)
        chord, geometric, residual, loss = _evaluate(augmented, anchors, target, rot, t)
        mu = mu_start = 0.0
        fresh, converged, iterations = True, False, 0
        lam = grad = hess = None
        while iterations < self.max_iterations:
            iterations += 1
            if fresh:
                direction = (chord @ _array3(rot)) / geometric[:, None]
                lam = (direction.ravel() @ jac_flat).reshape(m, 6)
                grad = residual @ lam
                weight = residual / geometric
                hess = (lam.T * (1.0 - weight)) @ lam + (
                    weight @ curv_w + (residual[:, None] * direction).ravel() @ curv_u
                ).reshape(6, 6)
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
            if limits is not None:
                tc = _clip(tc, limits)
            if _step_size(q, t, qc, tc, inv_l2) < tol:
                q, t = qc, tc
                converged = True
                break
            rot_c = _rotation_list(qc)
            chord_c, geometric_c, residual_c, loss_c = _evaluate(augmented, anchors, target,
                                                                 rot_c, tc)
            if loss_c < loss:
                q, t, rot = qc, tc, rot_c
                chord, geometric, residual, loss = chord_c, geometric_c, residual_c, loss_c
                fresh = True
                mu = 0.0 if mu <= mu_start else mu * _MU_DOWN
            else:
                if mu_start == 0.0:
                    mu_start = self._mu_start(hess)
                mu = max(mu * _MU_UP, mu_start)
        return q, t, lam, converged, loss, iterations

    def _mu_start(self, hess: np.ndarray) -> float:
        """Return the first damping μ: a small fraction of the largest scaled diagonal of H."""
        return _MU_START * max(float(np.max(np.abs(np.diag(hess)) / self._metric_diag)),
                               1e-300)

    def _result(self, outcome, cables: _Cables, sigma, cold: bool) -> FkResult:
        q, t, lam, converged, loss, iterations = outcome
        gram = lam.T @ lam
        eig = np.linalg.eigvalsh(gram)
        condition = math.sqrt(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
        covariance = None if sigma is None else sigma * sigma * np.linalg.inv(gram)
        return FkResult(
            pose=np.array(q + _dual_part(q, t)), iterations=iterations, converged=converged,
            residual_rms=math.sqrt(2.0 * loss / cables.m), cables_used=cables.mask.copy(),
            degraded=cables.m < self.robot.n, cold_start=cold, condition=condition,
            covariance=covariance)

    # -- batch solve -----------------------------------------------------------------------------

    def solve_batch(self, lengths: np.ndarray, initial: np.ndarray | None = None,
                    mask: np.ndarray | None = None,
                    stddev: float | None = None) -> FkBatchResult:
        """
        Solve N measurements at once, vectorized over N; rows equal :meth:`solve`'s.

        Parameters
        ----------
        lengths : array_like (N, n)
            Measured cable lengths, m; non-finite values are treated as missing.
        initial : array_like (N, 8) or None
            Start of each row; None cold-starts every row.
        mask : array_like (N, n) of bool or None
            Cables to use per row (at least 6 per row).
        stddev : float or None
            Cable-length standard deviation σ (m) for the covariances.

        """
        lengths, mask, initial = self._check(lengths, mask, initial, batch=True)
        sigma = self._sigma(stddev)
        count, n = lengths.shape
        limit = self.residual_limit if sigma is None else max(self.residual_limit, 5.0 * sigma)
        out_q = np.zeros((count, 4))
        out_t = np.zeros((count, 3))
        out_it = np.zeros(count, dtype=int)
        out_conv = np.zeros(count, dtype=bool)
        out_loss = np.zeros(count)
        out_cold = np.zeros(count, dtype=bool)
        out_lam = np.zeros((count, n, 6))
        out_rms = np.zeros(count)
        patterns, groups = np.unique(mask, axis=0, return_inverse=True)
        for g, pattern in enumerate(patterns):
            rows = np.flatnonzero(groups.ravel() == g)
            cables = self._cables_for(pattern)
            target = lengths[np.ix_(rows, np.flatnonzero(pattern))] - cables.offsets
            if initial is None:
                state = self._cold_batch(cables, target, lengths[np.ix_(rows, np.flatnonzero(
                    pattern))], limit)
                cold = np.ones(rows.size, dtype=bool)
            else:
                q, t = _quaternion_translation(initial[rows])
                state = _BatchState(*self._local_batch(cables, target, q, t))
                cold = np.zeros(rows.size, dtype=bool)
                if self.fallback:
                    bad = ~state.good(cables, limit)
                    if bad.any():
                        retry = self._cold_batch(cables, target[bad], lengths[np.ix_(
                            rows[bad], np.flatnonzero(pattern))], limit)
                        state.merge(np.flatnonzero(bad), retry, cables)
                        cold[bad] = True
            out_q[rows], out_t[rows] = state.q, state.t
            out_it[rows], out_conv[rows], out_loss[rows] = state.its, state.conv, state.loss
            out_cold[rows] = cold
            out_lam[np.ix_(rows, np.flatnonzero(pattern))] = state.lam
            out_rms[rows] = np.sqrt(2.0 * state.loss / cables.m)
        gram = np.einsum('kni,knj->kij', out_lam, out_lam)
        eig = np.linalg.eigvalsh(gram)
        with np.errstate(divide='ignore', invalid='ignore'):
            condition = np.where(eig[:, 0] > 0, np.sqrt(eig[:, -1] / eig[:, 0]), np.inf)
        covariance = None if sigma is None else sigma * sigma * np.linalg.inv(gram)
        used = mask.sum(axis=1)
        return FkBatchResult(
            pose=_pose_array(out_q, out_t), iterations=out_it, converged=out_conv,
            residual_rms=out_rms, cables_used=mask, degraded=used < n, cold_start=out_cold,
            condition=condition, covariance=covariance)

    def _cold_batch(self, cables: _Cables, target: np.ndarray, lengths: np.ndarray,
                    limit: float) -> '_BatchState':
        center = cables.box_center(lengths)
        rows = target.shape[0]
        state = None
        todo = np.arange(rows)
        for q0 in self.start_quaternions:
            q = np.broadcast_to(q0, (todo.size, 4)).copy()
            trial = _BatchState(*self._local_batch(cables, target[todo], q, center[todo]))
            if state is None:
                state = trial
            else:
                state.merge(todo, trial, cables)
            todo = np.flatnonzero(~state.good(cables, limit))
            if todo.size == 0:
                break
        return state

    def _local_batch(self, cables: _Cables, target: np.ndarray, q: np.ndarray, t: np.ndarray):
        """Vectorized :meth:`_local`: the same decisions row by row, arrays over rows."""
        count = target.shape[0]
        q = np.array(q, dtype=float)
        t = np.array(t, dtype=float)
        if cables.bounds is not None:
            t = np.clip(t, *cables.bounds)
        inv_l2, tol, max_step2 = self._inv_l2, self.tolerance, self.max_step ** 2
        m = cables.m
        rot = _rotation_batch(q)
        chord, geometric, residual, loss = _evaluate_batch(cables, rot, t, target)
        lam = np.zeros((count, m, 6))
        grad = np.zeros((count, 6))
        hess = np.zeros((count, 6, 6))
        mu = np.zeros(count)
        mu_start = np.zeros(count)
        fresh = np.ones(count, dtype=bool)
        converged = np.zeros(count, dtype=bool)
        iterations = np.zeros(count, dtype=int)
        active = np.arange(count)
        for _ in range(self.max_iterations):
            if active.size == 0:
                break
            iterations[active] += 1
            new = active[fresh[active]]
            if new.size:
                lam[new], grad[new], hess[new] = _derivatives_batch(
                    cables, rot[new], chord[new], geometric[new], residual[new])
                fresh[new] = False
            h = hess[active]
            damped = h + mu[active, None, None] * self._metric
            theta, ok = _cholesky_solve(damped, grad[active])
            while not ok.all():
                bad = np.flatnonzero(~ok)
                rows = active[bad]
                unset = mu_start[rows] == 0.0
                if unset.any():
                    mu_start[rows[unset]] = _mu_start_batch(hess[rows[unset]],
                                                            self._metric_diag)
                mu[rows] = np.maximum(mu[rows] * _MU_UP, mu_start[rows])
                damped[bad] = hess[rows] + mu[rows, None, None] * self._metric
                theta[bad], ok[bad] = _cholesky_solve(damped[bad], grad[rows])
            squares = theta * theta
            size2 = squares[:, :3].sum(axis=1) + inv_l2 * squares[:, 3:].sum(axis=1)
            scale = np.where(size2 <= max_step2, -1.0,
                             -np.sqrt(max_step2 / np.maximum(size2, max_step2)))
            theta *= scale[:, None]
            qc, tc = _retract_batch(q[active], t[active], rot[active], theta)
            if cables.bounds is not None:
                tc = np.clip(tc, *cables.bounds)
            small = _step_size_batch(q[active], t[active], qc, tc, inv_l2) < tol
            done = active[small]
            q[done], t[done] = qc[small], tc[small]
            converged[done] = True
            keep = ~small
            rest = active[keep]
            qc, tc = qc[keep], tc[keep]
            rot_c = _rotation_batch(qc)
            chord_c, geometric_c, residual_c, loss_c = _evaluate_batch(cables, rot_c, tc,
                                                                       target[rest])
            accept = loss_c < loss[rest]
            up = rest[accept]
            q[up], t[up], rot[up] = qc[accept], tc[accept], rot_c[accept]
            chord[up], geometric[up] = chord_c[accept], geometric_c[accept]
            residual[up], loss[up] = residual_c[accept], loss_c[accept]
            fresh[up] = True
            mu[up] = np.where(mu[up] <= mu_start[up], 0.0, mu[up] * _MU_DOWN)
            down = rest[~accept]
            unset = down[mu_start[down] == 0.0]
            if unset.size:
                mu_start[unset] = _mu_start_batch(hess[unset], self._metric_diag)
            mu[down] = np.maximum(mu[down] * _MU_UP, mu_start[down])
            active = rest
        return q, t, lam, converged, loss, iterations


def _better(a, b, cables: _Cables) -> bool:
    """Return whether local outcome a beats b: converged first, then the smaller loss."""
    if a[3] != b[3]:
        return a[3]
    return a[4] < b[4]


class _BatchState:
    """Outcomes of a batch of local solves (q, t, Λ, converged, loss, iterations)."""

    def __init__(self, q, t, lam, conv, loss, its) -> None:
        self.q, self.t, self.lam, self.conv, self.loss, self.its = q, t, lam, conv, loss, its

    def good(self, cables: _Cables, limit: float) -> np.ndarray:
        return self.conv & (np.sqrt(2.0 * self.loss / cables.m) <= limit)

    def merge(self, rows: np.ndarray, other: '_BatchState', cables: _Cables) -> None:
        """Take the rows of ``other`` (for ``rows`` of self) where they beat self's."""
        conv, loss = self.conv[rows], self.loss[rows]
        better = np.where(other.conv != conv, other.conv, other.loss < loss)
        take = rows[better]
        for name in ('q', 't', 'lam', 'conv', 'loss', 'its'):
            getattr(self, name)[take] = getattr(other, name)[better]


def _rotation_batch(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    rot = np.empty((q.shape[0], 3, 3))
    rot[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[:, 0, 1] = 2.0 * (x * y - w * z)
    rot[:, 0, 2] = 2.0 * (x * z + w * y)
    rot[:, 1, 0] = 2.0 * (x * y + w * z)
    rot[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rot[:, 1, 2] = 2.0 * (y * z - w * x)
    rot[:, 2, 0] = 2.0 * (x * z - w * y)
    rot[:, 2, 1] = 2.0 * (y * z + w * x)
    rot[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return rot


def _evaluate_batch(cables: _Cables, rot, t, target):
    chord = cables.attach @ np.swapaxes(rot, 1, 2) + (t[:, None, :] - cables.anchors)
    geometric = np.sqrt(np.einsum('kij,kij->ki', chord, chord))
    residual = geometric - target
    loss = 0.5 * np.einsum('ki,ki->k', residual, residual)
    return chord, geometric, residual, loss


def _derivatives_batch(cables: _Cables, rot, chord, geometric, residual):
    direction = (chord / geometric[..., None]) @ rot
    lam = np.einsum('kni,nij->knj', direction, cables.jac2, optimize=True)
    grad = np.einsum('kn,kni->ki', residual, lam)
    weight = residual / geometric
    coef = np.concatenate((weight, (residual[..., None] * direction).reshape(len(rot), -1)),
                          axis=1)
    hess = np.einsum('kni,knj->kij', lam * (1.0 - weight)[..., None], lam, optimize=True) \
        + (coef @ cables.curvature).reshape(-1, 6, 6)
    return lam, grad, hess


def _mu_start_batch(hess, metric_diag):
    diag = np.abs(np.diagonal(hess, axis1=1, axis2=2)) / metric_diag
    return _MU_START * np.maximum(np.max(diag, axis=1), 1e-300)


def _cholesky_solve(h: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Solve h x = g for stacks of 6×6 matrices (k, 6, 6); also return which are positive definite.

    A hand-written Cholesky over the stack axis: numpy's batched LAPACK calls cost about a
    microsecond per matrix, this costs a few nanoseconds.
    """
    a = np.ascontiguousarray(np.moveaxis(h, 0, -1))
    b = np.ascontiguousarray(g.T)
    size = a.shape[0]
    ok = np.ones(a.shape[-1], dtype=bool)
    low = [[None] * size for _ in range(size)]
    for j in range(size):
        s = a[j, j].copy()
        for k in range(j):
            s -= low[j][k] * low[j][k]
        ok &= s > 0.0
        root = np.sqrt(np.where(s > 0.0, s, 1.0))
        low[j][j] = root
        inv = 1.0 / root
        for i in range(j + 1, size):
            v = a[i, j].copy()
            for k in range(j):
                v -= low[i][k] * low[j][k]
            low[i][j] = v * inv
    y = [None] * size
    for i in range(size):
        v = b[i].copy()
        for k in range(i):
            v -= low[i][k] * y[k]
        y[i] = v / low[i][i]
    x = [None] * size
    for i in range(size - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, size):
            v = v - low[k][i] * x[k]
        x[i] = v / low[i][i]
    return np.stack(x, axis=1), ok


def _retract_batch(q, t, rot, theta):
    """Vectorized :func:`_retract`."""
    a, b = theta[:, :3], theta[:, 3:]
    s2 = 1.0 + np.sum(a * a, axis=1)
    s = 1.0 / np.sqrt(s2)
    d = (2.0 / s2)[:, None] * (b + _cross(a, b))
    c = a * s[:, None]
    w, x, y, z = q.T
    c0, c1, c2 = c.T
    qn = np.stack([w * s - x * c0 - y * c1 - z * c2,
                   w * c0 + x * s + y * c2 - z * c1,
                   w * c1 - x * c2 + y * s + z * c0,
                   w * c2 + x * c1 - y * c0 + z * s], axis=1)
    qn /= np.linalg.norm(qn, axis=1, keepdims=True)
    tn = t + np.einsum('kij,kj->ki', rot, d)
    return qn, tn


def _step_size_batch(q0, t0, q1, t1, inv_l2):
    b0 = _pose_array(q0, t0)[:, 4:]
    b1 = _pose_array(q1, t1)[:, 4:]
    return np.sqrt(np.sum((q1 - q0) ** 2, axis=1) + inv_l2 * np.sum((b1 - b0) ** 2, axis=1))


__all__ = ['COLD_START_ROTATIONS', 'FkBatchResult', 'FkResult', 'ForwardKinematics',
           'RobotConfigError']
