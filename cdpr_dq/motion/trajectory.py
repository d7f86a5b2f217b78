"""
Smooth pose trajectories through waypoints: normalized cubic splines with ramps (paper §6, §14).

Three ways to interpolate unit dual quaternions η_0 ... η_n at times t_0 < ... < t_n:

``separate`` (default)
    Spline the rotation quaternions and normalize them (eq. 37); spline the translations on
    their own, so the platform origin follows the cubic spline of the positions (the paper
    advises this: collinear positions give a straight line whatever the rotation does).
``dual_quaternion``
    Spline all eight components and normalize with |γ|⁻¹γ (eq. 37 extended to poses, §6).
    With a rotation the origin arcs off the line between the waypoints.
``screw``
    Piecewise slerp, η_k exp(u log(η̄_k η_{k+1})) (eq. 93): constant twist on every segment,
    velocity jumps at the waypoints.

With ``ramp`` (default) the time is warped by s(t) of eq. 38-40 so that velocity and
acceleration are zero at t_0 and t_n and the jerk stays bounded; without it the spline is
used as is.  Splines are natural or have zero end velocity (``boundary``).  Consecutive
quaternions are made sign-consistent first (Q and -Q are one rotation).  Sampling is
vectorized and returns the pose, the body twist φ = η⁻¹η̇ (eq. 31-32) and its time
derivative α = φ̇ = Im(η̄ η̈) (η̄̇ η̇ is a dual number, so it has no imaginary part).
"""

import threading
from functools import partial
from typing import Any, NamedTuple, Optional, Tuple

import numpy as np

from cdpr_dq.algebra import dualquat, vectors
from cdpr_dq.motion.waypoints import starting_from, Waypoints

# The sampler works on component-major (k, N) blocks.
_dot = partial(vectors.dot, axis=0)
_cross = partial(vectors.cross, axis=0)

MODES = ('separate', 'dual_quaternion', 'screw')
BOUNDARIES = ('natural', 'zero_velocity')
# Samples are processed in blocks: temporaries of 2048 rows stay in the CPU cache and below
# malloc's mmap threshold (128 KiB), which avoids page faults on every numpy temporary.
CHUNK = 2048
# Equally spaced times at which a new trajectory's cable lengths are checked.
CHECK_SAMPLES = 2001


class TrajectoryError(ValueError):
    """A trajectory that cannot be built or sampled; the message says what is wrong."""


class TrajectorySample(NamedTuple):
    """
    Trajectory sampled at an array of times of shape S.

    Attributes
    ----------
    pose : ndarray, shape S + (8,)
        Unit dual quaternion η(t), platform to world.
    twist : ndarray, shape S + (6,)
        Body twist φ = η⁻¹η̇ = ½w + ½εv (eq. 31-32), basis (i, j, k, εi, εj, εk), platform frame.
    acceleration : ndarray, shape S + (6,)
        α = dφ/dt in the same basis.

    """

    pose: np.ndarray
    twist: np.ndarray
    acceleration: np.ndarray


def ramp_step(u: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return f(u) = ½ + ½(2 - u)u³ of eq. 39 and its first two derivatives.

    f(0) = ½, f'(0) = f''(0) = 0, f(1) = f'(1) = 1, f''(1) = 0.
    """
    u = np.asarray(u, dtype=float)
    return 0.5 + (1.0 - 0.5 * u) * u ** 3, (3.0 - 2.0 * u) * u * u, 6.0 * u * (1.0 - u)


def ramp_knots(times: Any) -> np.ndarray:
    """
    Return the knots ½(t_0+t_1), t_1, ..., t_{n-1}, ½(t_{n-1}+t_n) of the ramped spline (§6).

    Needs at least three times (with two, the two half-way knots coincide).
    """
    knots = np.array(times, dtype=float)
    knots[0] = 0.5 * (knots[0] + knots[1])
    knots[-1] = 0.5 * (knots[-2] + knots[-1])
    return knots


def ramp(t: Any, times: Any) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the time warp s(t) of eq. 38 and its derivatives ds/dt, d²s/dt².

    s = ½(t_0+t_1) before t_0, t_0 + (t_1-t_0) f((t-t_0)/(t_1-t_0)) on [t_0, t_1), t on
    [t_1, t_{n-1}), t_n - (t_n-t_{n-1}) f((t_n-t)/(t_n-t_{n-1})) on [t_{n-1}, t_n) and
    ½(t_{n-1}+t_n) after, with f of eq. 39; s is C² and s''' is bounded.  Needs at least
    three times.
    """
    t = np.asarray(t, dtype=float)
    t0, t1, tm, tn = times[0], times[1], times[-2], times[-1]
    s, ds, dds = t.copy(), np.ones_like(t), np.zeros_like(t)
    # Only samples in the two ramps need f; the rest of the time axis maps to itself.
    for mask, begin, span, sign in ((t < t1, t0, t1 - t0, 1.0), (t >= tm, tn, tn - tm, -1.0)):
        if np.any(mask):
            f, df, ddf = ramp_step(np.clip(sign * (t[mask] - begin) / span, 0.0, 1.0))
            s[mask], ds[mask], dds[mask] = begin + sign * span * f, df, sign * ddf / span
    return s, ds, dds


class CubicSpline:
    """
    Cubic spline through values y_k (shape (m, d)) at increasing knots x_k (shape (m,)).

    The knot second derivatives come from one tridiagonal solve at construction.  Evaluation
    finds each sample's segment with a binary search; the samples of one segment are then
    evaluated together as one matrix product of the segment's (d × 4) coefficients with the
    powers (1, u, u², u³) of u = x - x_k (and their time derivatives), so the cost per sample
    hardly depends on d.

    Parameters
    ----------
    knots : array_like, shape (m,)
        Strictly increasing, m >= 2.
    values : array_like, shape (m, d)
    boundary : {'natural', 'zero_velocity'}
        Zero second derivative or zero first derivative at both ends.

    """

    def __init__(self, knots: Any, values: Any, boundary: str = 'natural') -> None:
        if boundary not in BOUNDARIES:
            raise TrajectoryError(f'unknown boundary {boundary!r} (expected one of '
                                  f'{", ".join(BOUNDARIES)})')
        self.knots = np.asarray(knots, dtype=float)
        values = np.asarray(values, dtype=float)
        h = np.diff(self.knots)[:, None]
        slope = np.diff(values, axis=0) / h
        second = _knot_second_derivatives(h[:, 0], slope, boundary)
        # Segment k: y_k + c1 u + c2 u² + c3 u³ with u = x - x_k; stored as (m - 1, d, 4).
        c1 = slope - h * (2.0 * second[:-1] + second[1:]) / 6.0
        c3 = (second[1:] - second[:-1]) / (6.0 * h)
        self._coefficients = np.stack([values[:-1], c1, 0.5 * second[:-1], c3], axis=-1)
        self.dimension = values.shape[1]

    def __call__(self, x: Any, order: int = 0) -> Tuple[np.ndarray, ...]:
        """
        Return the spline value and its derivatives up to ``order`` (<= 2) at x (shape (N,)).

        Each returned array has shape (d, N) (component-major, so that every later arithmetic
        step runs over long contiguous rows).  Outside the knots the end cubics extend.
        """
        x = np.asarray(x, dtype=float)
        if order == 0:
            return self.along(x)
        return self.along(x, np.ones_like(x), np.zeros_like(x))[:order + 1]

    def along(self, s: np.ndarray, ds: Optional[np.ndarray] = None,
              dds: Optional[np.ndarray] = None) -> Tuple[np.ndarray, ...]:
        """
        Return γ(s(t)) and, given ds/dt and d²s/dt², also d/dt γ(s(t)) and d²/dt² γ(s(t)).

        Chain rule: d/dt uʲ = j uʲ⁻¹ s', d²/dt² uʲ = j(j - 1) uʲ⁻² s'² + j uʲ⁻¹ s''.
        Arrays (N,) in, (d, N) out.
        """
        index = np.searchsorted(self.knots, s, side='right') - 1
        np.clip(index, 0, self.knots.shape[0] - 2, out=index)
        order = None
        if index.shape[0] > 1 and np.any(index[1:] < index[:-1]):
            order = np.argsort(index, kind='stable')
            index, s = index[order], s[order]
            ds, dds = (None, None) if ds is None else (ds[order], dds[order])
        u = s - self.knots[index]
        u2 = u * u
        basis = [np.stack([np.ones_like(u), u, u2, u2 * u])]
        if ds is not None:
            zero = np.zeros_like(u)
            ds2 = ds * ds
            basis.append(np.stack([zero, ds, 2.0 * u * ds, 3.0 * u2 * ds]))
            basis.append(np.stack([zero, dds, 2.0 * (ds2 + u * dds),
                                   6.0 * u * ds2 + 3.0 * u2 * dds]))
        outputs = [np.empty((self.dimension, s.shape[0])) for _ in basis]
        starts = np.searchsorted(index, np.arange(self._coefficients.shape[0] + 1))
        for segment in np.flatnonzero(starts[1:] > starts[:-1]):
            run = slice(starts[segment], starts[segment + 1])
            for out, powers in zip(outputs, basis):
                np.matmul(self._coefficients[segment], powers[:, run], out=out[:, run])
        if order is not None:
            for k, out in enumerate(outputs):
                outputs[k] = np.empty_like(out)
                outputs[k][:, order] = out
        return tuple(outputs)


def _knot_second_derivatives(h: np.ndarray, slope: np.ndarray, boundary: str) -> np.ndarray:
    """Solve the spline's tridiagonal system for the second derivatives M_k at the knots."""
    m = h.shape[0] + 1
    sub, diag, sup = np.zeros(m), np.ones(m), np.zeros(m)
    rhs = np.zeros((m, slope.shape[1]))
    sub[1:-1], diag[1:-1], sup[1:-1] = h[:-1], 2.0 * (h[:-1] + h[1:]), h[1:]
    rhs[1:-1] = 6.0 * (slope[1:] - slope[:-1])
    if boundary == 'zero_velocity':
        diag[0], sup[0], rhs[0] = 2.0 * h[0], h[0], 6.0 * slope[0]
        sub[-1], diag[-1], rhs[-1] = h[-1], 2.0 * h[-1], -6.0 * slope[-1]
    return _solve_tridiagonal(sub, diag, sup, rhs)


def _solve_tridiagonal(sub: np.ndarray, diag: np.ndarray, sup: np.ndarray,
                       rhs: np.ndarray) -> np.ndarray:
    """Thomas algorithm; the spline systems are diagonally dominant, so no pivoting."""
    m = diag.shape[0]
    diag, rhs = diag.copy(), rhs.copy()
    for k in range(1, m):
        factor = sub[k] / diag[k - 1]
        diag[k] -= factor * sup[k - 1]
        rhs[k] -= factor * rhs[k - 1]
    solution = np.empty_like(rhs)
    solution[-1] = rhs[-1] / diag[-1]
    for k in range(m - 2, -1, -1):
        solution[k] = (rhs[k] - sup[k] * solution[k + 1]) / diag[k]
    return solution


def consistent_signs(quaternions: Any) -> np.ndarray:
    """
    Return ±1 per quaternion so that consecutive signed quaternions have Q_k · Q_{k+1} >= 0.

    The first sign makes the first nonzero component of Q_0 positive, so the result does not
    depend on the signs given.
    """
    quaternions = np.asarray(quaternions, dtype=float)
    first = quaternions[0][np.flatnonzero(quaternions[0])[0]]
    steps = np.where(np.sum(quaternions[1:] * quaternions[:-1], axis=1) < 0.0, -1.0, 1.0)
    return np.sign(first) * np.concatenate([[1.0], np.cumprod(steps)])


def _conjugate_product_vector(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Return Im(ā x) for component-major quaternions (4, N): a_0 x_v - x_0 a_v - a_v × x_v."""
    return a[0] * x[1:] - x[0] * a[1:] - _cross(a[1:], x[1:])


def _rotate_back(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return Q̄ v Q = Rᵀv for unit quaternions (4, N) and vectors (3, N), component-major."""
    w, u = q[0], q[1:]
    return (w * w - _dot(u, u)) * v + 2.0 * _dot(u, v) * u - 2.0 * w * _cross(u, v)


def _normalized_with_derivatives(g: np.ndarray, dg: np.ndarray,
                                 ddg: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Return n = g/|g|, ṅ, n̈ and r = |g|, ṙ, r̈ for a curve g(t) of 4-vectors (4, N).

    ṙ = n·ġ, ṅ = (ġ - n ṙ)/r, r̈ = ṅ·ġ + n·g̈, n̈ = (g̈ - 2ṅṙ - n r̈)/r (differentiate g = r n).
    """
    r = np.sqrt(_dot(g, g))
    n = g / r
    dr = _dot(n, dg)
    dn = (dg - n * dr) / r
    ddr = _dot(dn, dg) + _dot(n, ddg)
    ddn = (ddg - 2.0 * dn * dr - n * ddr) / r
    return n, dn, ddn, r, dr, ddr


def _normalized_pose(g: np.ndarray) -> np.ndarray:
    """Return |γ|⁻¹γ = n + ε(m - n(n·m)), n = A/|A|, m = B/|A| (eq. 13; NOTES.md), (8, N)."""
    r = np.sqrt(_dot(g[:4], g[:4]))
    n, m = g[:4] / r, g[4:] / r
    return np.concatenate([n, m - n * _dot(n, m)])


def _normalized_pose_with_derivatives(g: np.ndarray, dg: np.ndarray,
                                      ddg: np.ndarray) -> Tuple[np.ndarray, ...]:
    """
    Return η = |γ|⁻¹γ and η̇, η̈ for a curve γ = A + εB, component-major (8, N).

    η = n + ε(m - n c) with n = A/|A|, m = B/|A|, c = n·m; m r = B gives
    ṁ = (Ḃ - m ṙ)/r and m̈ = (B̈ - 2ṁṙ - m r̈)/r.
    """
    n, dn, ddn, r, dr, ddr = _normalized_with_derivatives(g[:4], dg[:4], ddg[:4])
    m = g[4:] / r
    dm = (dg[4:] - m * dr) / r
    ddm = (ddg[4:] - 2.0 * dm * dr - m * ddr) / r
    c = _dot(n, m)
    dc = _dot(dn, m) + _dot(n, dm)
    ddc = _dot(ddn, m) + 2.0 * _dot(dn, dm) + _dot(n, ddm)
    return (np.concatenate([n, m - n * c]), np.concatenate([dn, dm - dn * c - n * dc]),
            np.concatenate([ddn, ddm - ddn * c - 2.0 * dn * dc - n * ddc]))


def _pose_rows(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Return η = Q + ½εPQ (eq. 21) for component-major Q (4, N) and positions p (3, N)."""
    return np.concatenate([q, [-0.5 * _dot(p, q[1:])], 0.5 * (q[0] * p + _cross(p, q[1:]))])


class Trajectory:
    """
    A smooth pose trajectory through validated waypoints.

    Parameters
    ----------
    waypoints : Waypoints
        Times t_0 < ... < t_n (s) and poses.
    mode : {'separate', 'dual_quaternion', 'screw'}
        Interpolation (see the module docstring).
    boundary : {'natural', 'zero_velocity'}
        End condition of the cubic splines (ignored by ``screw``).
    ramp : bool
        Warp time by s(t) of eq. 38 so the trajectory starts and ends at rest.  With only two
        waypoints the half-way pose (of the chosen mode) is added at ½(t_0+t_1), because the
        ramp needs a knot between its two half-way knots.

    """

    def __init__(self, waypoints: Waypoints, mode: str = 'separate',
                 boundary: str = 'natural', ramp: bool = True) -> None:
        if mode not in MODES:
            raise TrajectoryError(f'unknown mode {mode!r} (expected one of {", ".join(MODES)})')
        if boundary not in BOUNDARIES:
            raise TrajectoryError(f'unknown boundary {boundary!r} (expected one of '
                                  f'{", ".join(BOUNDARIES)})')
        self.waypoints, self.mode, self.boundary, self.ramp = waypoints, mode, boundary, ramp
        times = waypoints.times
        quaternions = waypoints.quaternions * consistent_signs(waypoints.quaternions)[:, None]
        positions = waypoints.positions
        if ramp and times.shape[0] == 2:
            times, quaternions, positions = _with_midpoint(times, quaternions, positions, mode)
        self._times = times
        self._knots = ramp_knots(times) if ramp else times
        if mode == 'separate':
            self._spline = CubicSpline(self._knots, np.hstack([quaternions, positions]),
                                       boundary)
            return
        poses = dualquat.from_quaternion_translation(quaternions, positions)
        if mode == 'dual_quaternion':
            self._spline = CubicSpline(self._knots, poses, boundary)
            return
        self._poses = poses
        self._spans = np.diff(self._knots)
        self._screws = dualquat.log(dualquat.multiply(dualquat.conjugate(poses[:-1]), poses[1:]))

    @property
    def start(self) -> float:
        """Return t_0, s."""
        return float(self._times[0])

    @property
    def end(self) -> float:
        """Return t_n, s."""
        return float(self._times[-1])

    @property
    def duration(self) -> float:
        """Return t_n - t_0, s."""
        return self.end - self.start

    def sample_times(self, count: int) -> np.ndarray:
        """Return ``count`` (>= 2) equally spaced times from t_0 to t_n, s."""
        return np.linspace(self.start, self.end, max(int(count), 2))

    def pose(self, t: Any) -> np.ndarray:
        """Return the unit dual quaternion pose η(t), shape t.shape + (8,); t in s."""
        t = self._checked_times(t)
        flat = t.reshape(-1)
        out = np.empty((flat.shape[0], 8))
        for begin in range(0, flat.shape[0], CHUNK):
            block = slice(begin, begin + CHUNK)
            out[block] = self._pose(self._warp(flat[block])[0])
        return out.reshape(t.shape + (8,))

    def sample(self, t: Any) -> TrajectorySample:
        """
        Return pose, body twist φ = η⁻¹η̇ and α = φ̇ at times t (s), see TrajectorySample.

        Before t_0 the first pose and after t_n the last, with zero twist and acceleration.
        """
        t = self._checked_times(t)
        flat = t.reshape(-1)
        size = flat.shape[0]
        pose, twist, acceleration = np.empty((size, 8)), np.empty((size, 6)), np.empty((size, 6))
        for begin in range(0, size, CHUNK):
            block = slice(begin, begin + CHUNK)
            pose[block], twist[block], acceleration[block] = self._sample(flat[block])
        return TrajectorySample(pose.reshape(t.shape + (8,)), twist.reshape(t.shape + (6,)),
                                acceleration.reshape(t.shape + (6,)))

    def _checked_times(self, t: Any) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise TrajectoryError('sample times must be finite')
        return t

    def _warp(self, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return spline time s and ds/dt, d²s/dt² for times t."""
        if self.ramp:
            return ramp(t, self._times)
        inside = (t >= self._times[0]) & (t < self._times[-1])
        return (np.clip(t, self._times[0], self._times[-1]), inside.astype(float),
                np.zeros_like(t))

    def _segments(self, s: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        index = np.searchsorted(self._knots, s, side='right') - 1
        np.clip(index, 0, self._knots.shape[0] - 2, out=index)
        return index, (s - self._knots[index]) / self._spans[index]

    def _pose(self, s: np.ndarray) -> np.ndarray:
        """Return poses (N, 8) at spline times s."""
        if self.mode == 'screw':
            index, u = self._segments(s)
            return dualquat.multiply(self._poses[index],
                                     dualquat.exp(u[:, None] * self._screws[index]))
        (g,) = self._spline.along(s)
        if self.mode == 'dual_quaternion':
            return _normalized_pose(g).T
        return _pose_rows(g[:4] / np.sqrt(_dot(g[:4], g[:4])), g[4:]).T

    def _sample(self, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return pose (N, 8), twist (N, 6) and its derivative (N, 6) at times t."""
        s, ds, dds = self._warp(t)
        if self.mode == 'screw':
            index, u = self._segments(s)
            rate = self._screws[index] / self._spans[index][:, None]
            pose = dualquat.multiply(self._poses[index],
                                     dualquat.exp(u[:, None] * self._screws[index]))
            return pose, rate * ds[:, None], rate * dds[:, None]
        g, dg, ddg = self._spline.along(s, ds, dds)
        if self.mode == 'dual_quaternion':
            return _dual_quaternion_sample(g, dg, ddg)
        return _separate_sample(g, dg, ddg)


def _dual_quaternion_sample(g: np.ndarray, dg: np.ndarray,
                            ddg: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return η = |γ|⁻¹γ, φ = Im(η̄η̇), α = Im(η̄η̈) from the 8-component spline (8, N).

    With η̄ = Ā + εB̄: Im(η̄ξ) = Im(ĀX) + ε Im(ĀY + B̄X) for ξ = X + εY.
    """
    pose, velocity, acceleration = _normalized_pose_with_derivatives(g, dg, ddg)
    a, b = pose[:4], pose[4:]
    twist, rate = (np.concatenate([_conjugate_product_vector(a, x[:4]),
                                   _conjugate_product_vector(a, x[4:])
                                   + _conjugate_product_vector(b, x[:4])])
                   for x in (velocity, acceleration))
    return pose.T, twist.T, rate.T


def _separate_sample(g: np.ndarray, dg: np.ndarray,
                     ddg: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return η = Q + ½εtQ (eq. 21), φ and α from the stacked quaternion/position spline (7, N).

    φ = Im(Q̄Q̇) + ½εRᵀṫ (η̄η̇ with eq. 21); α = Im(Q̄Q̈) + ε(½Rᵀẗ - 2 φ_r × φ_d), from
    d/dt Rᵀ = -w* Rᵀ (eq. 26) with w = 2φ_r, v = 2φ_d.
    """
    q, dq, ddq = _normalized_with_derivatives(g[:4], dg[:4], ddg[:4])[:3]
    turn = _conjugate_product_vector(q, dq)
    move = 0.5 * _rotate_back(q, dg[4:])
    twist = np.concatenate([turn, move])
    rate = np.concatenate([_conjugate_product_vector(q, ddq),
                           0.5 * _rotate_back(q, ddg[4:]) - 2.0 * _cross(turn, move)])
    return _pose_rows(q, g[4:]).T, twist.T, rate.T


def _with_midpoint(times: np.ndarray, quaternions: np.ndarray, positions: np.ndarray,
                   mode: str) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert the half-way pose of ``mode`` between two waypoints at ½(t_0+t_1)."""
    if mode == 'separate':
        # For sign-consistent unit quaternions the normalized sum is the slerp midpoint.
        middle = quaternions[0] + quaternions[1]
        q, p = middle / np.linalg.norm(middle), 0.5 * (positions[0] + positions[1])
    else:
        poses = dualquat.from_quaternion_translation(quaternions, positions)
        middle = (dualquat.normalize(poses[0] + poses[1]) if mode == 'dual_quaternion'
                  else dualquat.slerp(poses[0], poses[1], 0.5))
        q, p = dualquat.to_quaternion_translation(middle)
    return (np.array([times[0], 0.5 * (times[0] + times[1]), times[1]]),
            np.stack([quaternions[0], q, quaternions[1]]),
            np.stack([positions[0], p, positions[1]]))


def cable_setpoints(robot: Any, sample: TrajectorySample,
                    tensions: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the winch readings and their rates that drive the platform along a sample.

    In the units of JointState.position (metres for a robot without ``position_scales``):
    the cable lengths ℓ = L(η) (m) of the full cable model and their rates ℓ̇ = Λφ (eq. 67)
    (:meth:`cdpr_dq.model.robot.CableRobot.winch_readings`), unstretched by ``tensions`` (S + (n,),
    N) on elastic cables; the rates leave the tensions' own rates out. ``robot`` is a
    :class:`cdpr_dq.model.robot.CableRobot`; shapes S + (n,).
    """
    readings = robot.winch_readings(sample.pose, tensions)
    rates = robot.winch_rates(sample.pose, sample.twist, tensions)
    return readings, rates


def check_finite(trajectory: Trajectory, samples: int = CHECK_SAMPLES) -> None:
    """
    Raise TrajectoryError if the pose or twist is not finite at a checked time.

    Checked at ``samples`` equally spaced times and at every waypoint.  Waypoints from
    :func:`cdpr_dq.motion.waypoints.make_waypoints` keep within bounds that cannot overflow; a
    :class:`Waypoints` built directly can hold anything.
    """
    times = np.union1d(trajectory.sample_times(samples), trajectory.waypoints.times)
    with np.errstate(all='ignore'):
        sample = trajectory.sample(times)
    bad = np.flatnonzero(~(np.all(np.isfinite(sample.pose), axis=-1)
                           & np.all(np.isfinite(sample.twist), axis=-1)))
    if bad.size:
        raise TrajectoryError(f'the trajectory is not finite at t = {times[bad[0]]:.6g} s')


def check_cable_lengths(robot: Any, trajectory: Trajectory, min_length: Optional[float] = None,
                        max_length: Optional[float] = None, samples: int = CHECK_SAMPLES) -> None:
    """
    Raise TrajectoryError if a cable length leaves [min_length, max_length] (m).

    The trajectory is checked at ``samples`` equally spaced times and at every waypoint; the
    message names the cable, the time and the length.  None disables a bound.
    """
    times = np.union1d(trajectory.sample_times(samples), trajectory.waypoints.times)
    lengths = robot.lengths(trajectory.pose(times))
    for bound, name, bad in ((min_length, 'min_cable_length', lambda x, b: x < b),
                             (max_length, 'max_cable_length', lambda x, b: x > b)):
        if bound is None:
            continue
        violations = np.argwhere(bad(lengths, bound))
        if violations.size:
            k, i = violations[0]
            relation = 'below' if name == 'min_cable_length' else 'above'
            raise TrajectoryError(
                f'cable {robot.cable_names[i]} length {lengths[k, i]:.4f} m at t = '
                f'{times[k]:.3f} s is {relation} {name} {bound:g} m')


class TrajectoryRunner:
    """
    What to command now: the loaded trajectory, when it started, and the held pose (no ROS).

    The trajectory node keeps one runner.  Times are seconds on any one clock (the node uses
    ROS time); a trajectory's time 0 is its ``origin``.  A new trajectory replaces the running
    one only once it has passed every check, so bad input leaves the running one going.
    The methods may be called from several threads: :meth:`prepare` builds and checks (the
    slow part) without holding the runner's lock, which :meth:`setpoint` takes only briefly,
    so one thread can keep commanding setpoints while another builds the next trajectory.

    Parameters
    ----------
    mode, boundary, ramp
        As for :class:`Trajectory`.
    start_from_current : bool
        Begin every new or restarted trajectory at the current setpoint
        (:func:`cdpr_dq.motion.waypoints.starting_from`).
    robot : CableRobot, optional
        Needed for cable length limits.
    min_cable_length, max_cable_length : float, optional
        Limits (m) every trajectory must keep (checked by :func:`check_cable_lengths`).

    """

    def __init__(self, mode: str = 'separate', boundary: str = 'natural', ramp: bool = True,
                 start_from_current: bool = False, robot: Any = None,
                 min_cable_length: Optional[float] = None,
                 max_cable_length: Optional[float] = None) -> None:
        if mode not in MODES or boundary not in BOUNDARIES:
            raise TrajectoryError(f'unknown mode {mode!r} or boundary {boundary!r}')
        if robot is None and (min_cable_length is not None or max_cable_length is not None):
            raise TrajectoryError('cable length limits need the robot geometry')
        self.mode, self.boundary, self.ramp = mode, boundary, ramp
        self.start_from_current = start_from_current
        self.robot = robot
        self.limits = (min_cable_length, max_cable_length)
        self.loaded: Optional[Waypoints] = None
        self.trajectory: Optional[Trajectory] = None
        self.origin = 0.0
        self.running = False
        self._held: Optional[np.ndarray] = None
        self._loaded_trajectory: Optional[Trajectory] = None
        self._lock = threading.RLock()

    def build(self, waypoints: Waypoints) -> Trajectory:
        """Return the checked trajectory through ``waypoints`` (raises TrajectoryError)."""
        with np.errstate(all='ignore'):  # overflow ends in check_finite's error, not warnings
            trajectory = Trajectory(waypoints, self.mode, self.boundary, self.ramp)
        check_finite(trajectory)
        if self.robot is not None and self.limits != (None, None):
            check_cable_lengths(self.robot, trajectory, *self.limits)
        return trajectory

    def prepare(self, waypoints: Waypoints, now: float) -> Trajectory:
        """Return the checked trajectory :meth:`run` would start at ``now``; changes nothing."""
        return self.build(self._from_current(waypoints, now))

    def switch(self, waypoints: Waypoints, trajectory: Trajectory, origin: float) -> Trajectory:
        """Start ``trajectory`` (:meth:`prepare` of ``waypoints``), its time 0 at ``origin``."""
        with self._lock:
            self.loaded, self.trajectory, self.origin = waypoints, trajectory, origin
            self.running, self._held = True, None
            if not self.start_from_current:
                self._loaded_trajectory = trajectory
        return trajectory

    def run(self, waypoints: Waypoints, origin: float, now: float) -> Trajectory:
        """Check and start a trajectory whose time 0 is ``origin``, replacing the current one."""
        return self.switch(waypoints, self.prepare(waypoints, now), origin)

    def load(self, waypoints: Waypoints) -> Trajectory:
        """Check and keep a trajectory to be started later by :meth:`start`."""
        trajectory = self.build(waypoints)
        with self._lock:
            self.loaded, self._loaded_trajectory = waypoints, trajectory
            if not self.running:
                self.trajectory = trajectory
        return trajectory

    def start(self, now: float) -> Trajectory:
        """
        (Re)start the loaded waypoints at ``now``; raises TrajectoryError if none.

        Only with ``start_from_current`` is the trajectory built again (from the current
        setpoint); otherwise the one checked when the waypoints came is reused.
        """
        with self._lock:
            loaded, built = self.loaded, self._loaded_trajectory
        if loaded is None:
            raise TrajectoryError('no trajectory loaded')
        if self.start_from_current:
            return self.run(loaded, now, now)
        return self.switch(loaded, built, now)

    def stop(self, now: float) -> None:
        """Stop and hold the current setpoint pose (with zero twist) from now on."""
        with self._lock:
            current = self.setpoint(now)
            self._held = None if current is None else current.pose
            self.running = False

    def setpoint(self, now: float) -> Optional[TrajectorySample]:
        """Return the pose, twist and acceleration to command at ``now``, or None if none yet."""
        with self._lock:
            if self._held is not None:
                zero = np.zeros(6)
                return TrajectorySample(self._held.copy(), zero, zero.copy())
            if not self.running or self.trajectory is None:
                return None
            return self.trajectory.sample(now - self.origin)

    def cable_setpoints(self, sample: TrajectorySample) -> Tuple[np.ndarray, np.ndarray]:
        """Return the winch readings and rates of a setpoint (see :func:`cable_setpoints`)."""
        if self.robot is None:
            raise TrajectoryError('cable setpoints need the robot geometry')
        return cable_setpoints(self.robot, sample, self.stretching_tensions(sample))

    def stretching_tensions(self, sample: TrajectorySample) -> Optional[np.ndarray]:
        """Return the tensions that stretch the cables at a setpoint; None (rigid) here."""
        return None

    def _from_current(self, waypoints: Waypoints, now: float) -> Waypoints:
        current = self.setpoint(now) if self.start_from_current else None
        return waypoints if current is None else starting_from(waypoints, current.pose)
