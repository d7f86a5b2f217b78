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
  each coordinate it leaves at the bound (to first order) and minimizes the quadratic model
  under that (projected Newton / Levenberg-Marquardt step with that active set); a solve that
  stops while held on a bound is not converged (the loss still falls outward: a minimum
  outside the workspace), and a warm start that ends so is retried once from the same
  orientation with the position 5 % of the workspace extent inside.

Iteration stops when the size (eq. 11) of the change η_{k+1} − η_k is below the tolerance, or
at the iteration cap. After an undamped Newton step with the full Hessian, the solver first
tries the next step with the previous Hessian's factor and the new gradient (equal to the
Newton step to relative O(step size)); when that is below the tolerance it is the last step,
which spares assembling a Hessian only to find that the step is tiny.

Cold start (no initial pose; or, with ``fallback``, a warm start that failed or converged to a
residual above ``residual_limit``): a position estimate from the intersection of the boxes
|x − a_i| <= ℓ_i + |b_i| (per axis), clipped to the workspace, then several orientations; the
converged solution with the smallest residual is kept (every solution is inside the bounds).

The iteration is compiled once (:mod:`cdpr_dq.kernel.solver`); this module checks the
arguments, calls it and packages the results. A batch is the same kernel looping over rows.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers

import numba
import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.kernel import batch as kernel_batch
from cdpr_dq.kernel import kernel_input
from cdpr_dq.kernel import solver as kernel_solver
from cdpr_dq.model.robot import CableRobot

# Orientations tried by a cold start, as rotation vectors (rad), identity first.
COLD_START_ROTATIONS = np.array([
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 0.5 * math.pi], [0.0, 0.0, -0.5 * math.pi], [0.0, 0.0, math.pi],
    [0.5 * math.pi, 0.0, 0.0], [-0.5 * math.pi, 0.0, 0.0],
    [0.0, 0.5 * math.pi, 0.0], [0.0, -0.5 * math.pi, 0.0],
])


def _condition(gram: np.ndarray) -> np.ndarray:
    """Return cond(Λ) = (λ_max / λ_min)^½ of ΛᵀΛ (..., 6, 6); inf when singular."""
    rows = kernel_input(np.reshape(gram, (-1, 6, 6)))
    out = np.empty(len(rows))
    kernel_batch.condition_rows(rows, out)
    return out.reshape(gram.shape[:-2])


def _covariance(gram: np.ndarray, stddev: float) -> np.ndarray:
    """Return σ²(ΛᵀΛ)⁻¹ (..., 6, 6); NaN where ΛᵀΛ is not positive definite."""
    rows = kernel_input(np.reshape(gram, (-1, 6, 6)))
    out = np.empty_like(rows)
    kernel_batch.inverse_rows(rows, out)
    return stddev ** 2 * out.reshape(gram.shape)


@dataclasses.dataclass(frozen=True)
class FkResult:
    """
    Outcome of one forward-kinematics solve.

    ``gram``, ``condition`` and ``covariance`` are computed from the pose when first read: a
    tracking solve that needs only the pose does not pay for them.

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
    stddev : float or None
        The cable-length standard deviation σ (m) given to the solve.
    solver : ForwardKinematics
        The solver (its robot's model gives ``gram``).

    """

    pose: np.ndarray
    iterations: int
    converged: bool
    residual_rms: float
    cables_used: np.ndarray
    degraded: bool
    cold_start: bool
    stddev: float | None = None
    solver: 'ForwardKinematics | None' = dataclasses.field(
        default=None, repr=False, compare=False)

    @classmethod
    def _fast(cls, pose, iterations, converged, residual_rms, cables_used, degraded, cold_start,
              stddev, solver) -> 'FkResult':
        # The per-solve path: a frozen dataclass's __init__ spends 2 µs (of a 10 µs solve) in
        # object.__setattr__ for fields the solver has just produced.
        result = object.__new__(cls)
        fields = result.__dict__
        fields['pose'] = pose
        fields['iterations'] = iterations
        fields['converged'] = converged
        fields['residual_rms'] = residual_rms
        fields['cables_used'] = cables_used
        fields['degraded'] = degraded
        fields['cold_start'] = cold_start
        fields['stddev'] = stddev
        fields['solver'] = solver
        return result

    @functools.cached_property
    def gram(self) -> np.ndarray:
        """Return ΛᵀΛ (6, 6) over the cables used, at the solution."""
        if self.solver is None:
            raise ValueError('FkResult.gram needs the solver that made the result (solver=...)')
        out = np.empty((1, 6, 6))
        kernel_batch.gram_rows(self.solver.robot.kernel_model, kernel_input(self.pose[None]),
                               kernel_input(self.cables_used[None], bool), out)
        return out[0]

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
        return _covariance(self.gram, self.stddev)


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
        out = np.empty((len(self.pose), 6, 6))
        kernel_batch.gram_rows(self.solver.robot.kernel_model,
                               kernel_input(self.pose), kernel_input(self.cables_used, bool),
                               out)
        return out

    @functools.cached_property
    def condition(self) -> np.ndarray:
        """Return cond(Λ) per row (N,)."""
        return _condition(self.gram)

    @functools.cached_property
    def covariance(self) -> np.ndarray | None:
        """Return σ²(ΛᵀΛ)⁻¹ per row (N, 6, 6) (see :attr:`FkResult.covariance`), or None."""
        if self.stddev is None:
            return None
        return _covariance(self.gram, self.stddev)

    def __len__(self) -> int:
        """Return N."""
        return len(self.pose)

    def __getitem__(self, k: int) -> FkResult:
        """Return row ``k`` as an :class:`FkResult`."""
        row = FkResult(
            pose=self.pose[k], iterations=int(self.iterations[k]),
            converged=bool(self.converged[k]), residual_rms=float(self.residual_rms[k]),
            cables_used=self.cables_used[k], degraded=bool(self.degraded[k]),
            cold_start=bool(self.cold_start[k]), stddev=self.stddev, solver=self.solver)
        # The batch's ΛᵀΛ, when it has been computed, is the row's.
        if 'gram' in self.__dict__:
            row.__dict__['gram'] = self.gram[k]
        return row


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
        """Check the settings and pack them for the kernel."""
        for name, value in (('tolerance', tolerance), ('max_step', max_step),
                            ('far_residual', far_residual),
                            ('residual_limit', residual_limit)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) \
                    or not math.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, numbers.Integral) \
                or max_iterations < 1:
            raise ValueError(f'max_iterations must be an integer >= 1, got {max_iterations!r}')
        self.robot = robot
        self._n = robot.n
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.max_step = float(max_step)
        self.far_residual = float(far_residual)
        self.residual_limit = float(residual_limit)
        self.fallback = bool(fallback)
        rotations = np.asarray(rotations, dtype=float).reshape(-1, 3)
        if rotations.shape[0] == 0 or not np.all(np.isfinite(rotations)):
            raise ValueError('rotations must hold at least one finite rotation vector')
        self.start_quaternions = dq.quaternion_from_rotation_vector(rotations)
        self.kernel_settings = kernel_solver.pack_settings(
            self.tolerance, self.max_iterations, self.max_step, self.far_residual,
            self.residual_limit, self.fallback, self.start_quaternions)
        self._all = np.ones(robot.n, dtype=bool)
        self._no_start = np.zeros(8)

    # -- validation ------------------------------------------------------------------------------

    def _check(self, lengths, mask, initial, batch: bool):
        n = self._n
        lengths = kernel_input(lengths)
        if batch:
            if lengths.ndim != 2 or lengths.shape[1] != n:
                raise ValueError(f'lengths must have shape (N, {n}), got {lengths.shape}')
        elif lengths.shape != (n,):
            raise ValueError(f'lengths must have shape ({n},), got {lengths.shape}')
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != lengths.shape or mask.dtype != bool:
                raise ValueError(f'mask must be booleans of shape {lengths.shape}, '
                                 f'got {mask.dtype} {mask.shape}')
            mask = kernel_input(mask, bool)
        if initial is not None:
            initial = kernel_input(initial)
            want = lengths.shape[:-1] + (8,)
            if initial.shape != want:
                raise ValueError(f'initial must have shape {want}, got {initial.shape}')
        return lengths, mask, initial

    def _limit(self, stddev) -> tuple[float | None, float]:
        if stddev is None:
            return None, self.residual_limit
        stddev = float(stddev)
        if not (math.isfinite(stddev) and stddev > 0):
            raise ValueError(f'stddev must be a finite number > 0, got {stddev}')
        return stddev, max(self.residual_limit, 5.0 * stddev)

    @staticmethod
    def _bad_start(status: int, row: int | None = None) -> ValueError:
        where = '' if row is None else f' (row {row})'
        if status == kernel_solver.START_NOT_FINITE:
            return ValueError(f'initial pose is not finite{where}')
        return ValueError(f'initial pose has a zero rotation quaternion{where}')

    def _too_few(self, used: np.ndarray) -> ValueError:
        names = [n for n, k in zip(self.robot.cable_names, used) if k]
        return ValueError(f'need at least 6 valid cables, got {len(names)} {names}')

    # -- solves ----------------------------------------------------------------------------------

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
        pose = np.empty(8)
        cables_used = np.empty(self._n, dtype=bool)
        status, converged, rms, iterations, cold, used = kernel_solver.solve_one(
            self.robot.kernel_model, self.kernel_settings, lengths,
            self._all if mask is None else mask, initial is not None,
            self._no_start if initial is None else initial, limit, pose, cables_used)
        if status != kernel_solver.START_OK:
            raise self._bad_start(status)
        if used < 6:
            raise self._too_few(cables_used)
        return FkResult._fast(pose, iterations, converged, rms, cables_used, used < self._n,
                              cold, stddev, self)

    def solve_batch(self, lengths: np.ndarray, initial: np.ndarray | None = None,
                    mask: np.ndarray | None = None, stddev: float | None = None,
                    parallel: bool = False) -> FkBatchResult:
        """
        Solve N measurements; row k equals ``solve`` of row k.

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
        parallel : bool
            Rows are independent: run blocks of them on numba's threads (as many as
            ``numba.get_num_threads()``; ``NUMBA_NUM_THREADS`` sets it).

        """
        lengths, mask, initial = self._check(lengths, mask, initial, batch=True)
        stddev, limit = self._limit(stddev)
        if initial is not None:
            row, status = kernel_solver.first_bad_start(initial)
            if status != kernel_solver.START_OK:
                raise self._bad_start(status, row)
        count = len(lengths)
        mask = np.ones(lengths.shape, dtype=bool) if mask is None else mask
        starts = np.zeros((count, 8)) if initial is None else initial
        pose = np.empty((count, 8))
        iterations = np.empty(count, dtype=np.int64)
        converged = np.empty(count, dtype=bool)
        rms = np.empty(count)
        cold = np.empty(count, dtype=bool)
        used = np.empty(count, dtype=np.int64)
        args = (self.robot.kernel_model, self.kernel_settings, lengths, mask,
                initial is not None, starts, limit, pose, iterations, converged, rms, cold, used)
        if parallel:
            # A few blocks per thread even out rows of unequal cost.
            kernel_solver.solve_rows_parallel(*args, 4 * numba.get_num_threads())
        else:
            kernel_solver.solve_rows(*args)
        cables_used = mask & np.isfinite(lengths)
        if count and used.min() < 6:
            raise self._too_few(cables_used[int(np.argmin(used))])
        return FkBatchResult(
            pose=pose, iterations=iterations, converged=converged, residual_rms=rms,
            cables_used=cables_used, degraded=used < self._n, cold_start=cold, stddev=stddev,
            solver=self)
