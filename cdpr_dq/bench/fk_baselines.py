"""
Forward-kinematics baselines for ``cdpr-dq bench fk``, sharing no code with the solver.

- :class:`EulerLM`: a classic Levenberg-Marquardt iteration on (r, 3-2-1 Euler angles),
  vectorized over a batch of measurements, analytic Jacobian, damping lambda starting at 1e-6
  (divided by 10 after a step that lowers the loss, multiplied by 10 and the step retried
  otherwise), stopping when the step norm is below the tolerance or at the iteration cap.
  Every linear solve counts as one iteration.
- :class:`RotationVectorProblem`: residual and analytic Jacobian on (rotation vector,
  translation) for ``scipy.optimize.least_squares(method='lm')``.

Both compute cable lengths as |r + R b_i - a_i| + offset_i from the robot's anchors with
their own rotation formulas.
"""

from dataclasses import dataclass
import math

import numpy as np

from cdpr_dq.bench import fk_protocol

_EYE3 = np.eye(3)


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    """Return [v]x (..., 3, 3), the matrix with [v]x w = v x w."""
    zero = np.zeros(v.shape[:-1])
    return np.stack([np.stack([zero, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], zero, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], zero], -1)], -2)


def rotation_from_rotation_vector(rotvec: np.ndarray) -> np.ndarray:
    """Return R = exp([rho]x) (..., 3, 3) by Rodrigues' formula (Taylor series near 0)."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle2 = np.sum(rotvec * rotvec, axis=-1)[..., None, None]
    angle = np.sqrt(angle2)
    small = angle2 < 1e-8
    safe = np.where(small, 1.0, angle)
    first = np.where(small, 1.0 - angle2 / 6.0, np.sin(safe) / safe)
    second = np.where(small, 0.5 - angle2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    cross = _cross_matrix(rotvec)
    return np.eye(3) + first * cross + second * (cross @ cross)


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """
    Return the left Jacobian J_l(rho) (..., 3, 3) of SO(3).

    d/ds exp([rho + s d]x) = [J_l(rho) d]x exp([rho]x) at s = 0, with
    J_l = I + (1 - cos a)/a^2 [rho]x + (a - sin a)/a^3 [rho]x^2, a = |rho|.
    """
    rotvec = np.asarray(rotvec, dtype=float)
    angle2 = np.sum(rotvec * rotvec, axis=-1)[..., None, None]
    angle = np.sqrt(angle2)
    small = angle2 < 1e-8
    safe = np.where(small, 1.0, angle)
    first = np.where(small, 0.5 - angle2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    second = np.where(small, 1.0 / 6.0 - angle2 / 120.0,
                      (safe - np.sin(safe)) / (safe * safe * safe))
    cross = _cross_matrix(rotvec)
    return np.eye(3) + first * cross + second * (cross @ cross)


def euler_rate_axes(euler: np.ndarray) -> np.ndarray:
    """
    Return the world-frame angular velocity per unit rate of (yaw, pitch, roll).

    For R = Rz(yaw) Ry(pitch) Rx(roll) the axes are e_z, Rz e_y and Rz Ry e_x; returned as
    the rows of a (..., 3, 3) array.
    """
    yaw, pitch = euler[..., 0], euler[..., 1]
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    zero, one = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([zero, zero, one], -1),
                     np.stack([-sy, cy, zero], -1),
                     np.stack([cy * cp, sy * cp, -sp], -1)], -2)


@dataclass(frozen=True)
class CableGeometry:
    """
    Anchors and length offsets of a cable robot, as plain arrays.

    Attributes
    ----------
    frame_anchors : (n, 3) array
        a_i, m, world frame.
    platform_anchors : (n, 3) array
        b_i, m, platform frame.
    length_offsets : (n,) array
        Added to the geometric length, m.

    """

    frame_anchors: np.ndarray
    platform_anchors: np.ndarray
    length_offsets: np.ndarray

    def lengths_and_directions(self, rotation: np.ndarray, position: np.ndarray) -> tuple:
        """Return lengths (..., n), unit vectors u_i (..., n, 3) and arms R b_i (..., n, 3)."""
        arm = np.einsum('...jk,ik->...ij', rotation, self.platform_anchors)
        chord = position[..., None, :] + arm - self.frame_anchors
        geometric = np.linalg.norm(chord, axis=-1)
        return geometric + self.length_offsets, chord / geometric[..., None], arm


class EulerLM:
    """
    Batched classic Levenberg-Marquardt on x = (r, yaw, pitch, roll).

    Parameters
    ----------
    geometry : CableGeometry
        The robot.
    tolerance : float
        Stop when the step norm |dx| (m and rad mixed) is below it.
    max_iterations : int
        Cap on linear solves per measurement.
    damping : float
        Initial lambda of (J^T J + lambda I) dx = -J^T e.

    """

    def __init__(self, geometry: CableGeometry, tolerance: float = 1e-9,
                 max_iterations: int = 30, damping: float = 1e-6) -> None:
        """Store the geometry, the stopping rule and the initial damping."""
        self.geometry = geometry
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.damping = damping

    def residuals(self, state: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Return L(x) - y (..., n), m."""
        rotation = fk_protocol.rotation_from_euler_zyx(state[..., 3:])
        lengths, _, _ = self.geometry.lengths_and_directions(rotation, state[..., :3])
        return lengths - measured

    def jacobian(self, state: np.ndarray) -> np.ndarray:
        """Return dL/dx (..., n, 6): u_i for r, and ((R b_i) x u_i) . axis_k for the angles."""
        rotation = fk_protocol.rotation_from_euler_zyx(state[..., 3:])
        _, direction, arm = self.geometry.lengths_and_directions(rotation, state[..., :3])
        moment = np.cross(arm, direction)
        angular = np.einsum('...nj,...kj->...nk', moment, euler_rate_axes(state[..., 3:]))
        return np.concatenate([direction, angular], axis=-1)

    def solve(self, measured: np.ndarray, initial: np.ndarray) -> dict:
        """
        Run the iteration on measurements (N, n) from starts (N, 6).

        Returns
        -------
        dict
            ``state`` (N, 6), ``iterations`` (N,) int, ``converged`` (N,) bool (step
            below tolerance before the cap), ``cost`` (N,) final ½|e|^2.

        """
        measured = np.asarray(measured, dtype=float)
        state = np.array(initial, dtype=float)
        count = state.shape[0]
        error = self.residuals(state, measured)
        cost = 0.5 * np.sum(error * error, axis=-1)
        damping = np.full(count, self.damping)
        iterations = np.zeros(count, dtype=int)
        converged = np.zeros(count, dtype=bool)
        active = np.arange(count)
        eye = np.eye(6)
        for _ in range(self.max_iterations):
            if active.size == 0:
                break
            jac = self.jacobian(state[active])
            normal = np.einsum('bni,bnj->bij', jac, jac) + damping[active, None, None] * eye
            gradient = np.einsum('bni,bn->bi', jac, error[active])
            step = -np.linalg.solve(normal, gradient[..., None])[..., 0]
            trial = state[active] + step
            trial_error = self.residuals(trial, measured[active])
            trial_cost = 0.5 * np.sum(trial_error * trial_error, axis=-1)
            better = trial_cost < cost[active]
            accepted = active[better]
            state[accepted] = trial[better]
            error[accepted] = trial_error[better]
            cost[accepted] = trial_cost[better]
            damping[active] = np.where(better, damping[active] * 0.1, damping[active] * 10.0)
            iterations[active] += 1
            small = np.linalg.norm(step, axis=-1) < self.tolerance
            converged[active[small]] = True
            active = active[~small]
        return {'state': state, 'iterations': iterations, 'converged': converged, 'cost': cost}


class RotationVectorProblem:
    """
    Residual and Jacobian on x = (rho, t) for ``scipy.optimize.least_squares``.

    rho is the rotation vector of the platform orientation (R = exp([rho]x)), t the platform
    position (m, world frame). e(x) = |t + R b_i - a_i| + offset_i - y_i. With
    u_i = (t + R b_i - a_i) / |...|, de_i/dt = u_i and, because a change d of rho turns the
    platform by J_l(rho) d in the world frame, de_i/drho = ((R b_i) x u_i)^T J_l(rho).
    """

    def __init__(self, geometry: CableGeometry) -> None:
        """Store the geometry; set :attr:`measured` (n,) before each solve."""
        self.geometry = geometry
        self.measured = np.zeros(len(geometry.length_offsets))

    def residuals(self, state: np.ndarray) -> np.ndarray:
        """Return e(x) (n,), m, against :attr:`measured`."""
        chord = self._chords(state)
        return np.sqrt(np.sum(chord * chord, axis=1)) + self._offset_minus_measured()

    def jacobian(self, state: np.ndarray) -> np.ndarray:
        """Return de/dx (n, 6) analytically."""
        rotation, cross = _rodrigues(state[:3])
        arm = self.geometry.platform_anchors @ rotation.T
        chord = arm + (state[3:] - self.geometry.frame_anchors)
        direction = chord / np.sqrt(np.sum(chord * chord, axis=1))[:, None]
        out = np.empty((len(chord), 6))
        moment = (arm[:, [1, 2, 0]] * direction[:, [2, 0, 1]]
                  - arm[:, [2, 0, 1]] * direction[:, [1, 2, 0]])
        out[:, :3] = moment @ _left_jacobian_single(state[:3], cross)
        out[:, 3:] = direction
        return out

    def _chords(self, state: np.ndarray) -> np.ndarray:
        rotation, _ = _rodrigues(state[:3])
        return self.geometry.platform_anchors @ rotation.T + (state[3:]
                                                              - self.geometry.frame_anchors)

    def _offset_minus_measured(self) -> np.ndarray:
        return self.geometry.length_offsets - self.measured


def _rodrigues(rotvec: np.ndarray) -> tuple:
    """Return exp([rho]x) and [rho]x for one rotation vector, with scalar math (fast path)."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    angle2 = x * x + y * y + z * z
    if angle2 < 1e-8:
        first, second = 1.0 - angle2 / 6.0, 0.5 - angle2 / 24.0
    else:
        angle = math.sqrt(angle2)
        first, second = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle2
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return _EYE3 + first * cross + second * (cross @ cross), cross


def _left_jacobian_single(rotvec: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """Return J_l(rho) (3, 3) for one rotation vector (same formula as :func:`left_jacobian`)."""
    angle2 = float(rotvec @ rotvec)
    if angle2 < 1e-8:
        first, second = 0.5 - angle2 / 24.0, 1.0 / 6.0 - angle2 / 120.0
    else:
        angle = math.sqrt(angle2)
        first = (1.0 - math.cos(angle)) / angle2
        second = (angle - math.sin(angle)) / (angle2 * angle)
    return _EYE3 + first * cross + second * (cross @ cross)


def rotation_vector_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Return the rotation vector (..., 3) of unit quaternions (w, x, y, z), angle <= pi."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    vec_norm = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(vec_norm, q[..., 0])
    small = vec_norm < 1e-8
    scale = np.where(small, 2.0 / np.where(small, q[..., 0], 1.0),
                     angle / np.where(small, 1.0, vec_norm))
    return q[..., 1:] * scale[..., None]


def quaternion_from_rotation_vector(rotvec: np.ndarray) -> np.ndarray:
    """Return unit quaternions (..., 4) (w, x, y, z) of rotation vectors (..., 3)."""
    rotvec = np.asarray(rotvec, dtype=float)
    half = 0.5 * np.linalg.norm(rotvec, axis=-1)
    small = half < 1e-8
    sinc = np.where(small, 1.0 - half * half / 6.0, np.sin(half) / np.where(small, 1.0, half))
    return np.concatenate([np.cos(half)[..., None], 0.5 * sinc[..., None] * rotvec], axis=-1)
