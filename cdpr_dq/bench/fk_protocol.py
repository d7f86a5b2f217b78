"""
Data of the forward-kinematics robustness protocol, independent of the solver under test.

The protocol (H. Mahnke and R. J. Caverly, CableCon 2025, doi 10.1007/978-3-031-94608-0_1) on
CoGiRo:

- poses drawn uniformly with r in [-6.75, 6.75] x [-4.75, 4.75] x [0, 4.75] m (world frame)
  and 3-2-1 (yaw-pitch-roll) Euler angles within +-30 deg each, keeping only statically
  feasible ones: 100 kg at the platform origin, gravity -z, some tension vector within
  [10, 6000] N in equilibrium with gravity;
- initial guesses: truth plus dr uniform in +-1 m per axis and d(Euler) uniform in
  +-theta_max per angle;
- noisy case: y_i = |l_i| / (1 + T_i / (E A0)) plus 5 mm Gaussian noise, with E = 35 GPa,
  A0 = 8.205e-6 m^2 and T the minimum-norm tension distribution within the bounds;
- success: final pose within 0.1 m and 1 deg of the truth.

Everything here is plain numpy on the robot's anchors (the Euler-angle quaternion comes from
the algebra module), so that the baselines and the feasibility test share no code with the
solver being measured.
"""

from dataclasses import dataclass

import numpy as np

from cdpr_dq.algebra import dualquat

GRAVITY = 9.81
"""Gravitational acceleration, m/s^2, along -z of the world frame."""

PAYLOAD_MASS = 100.0
"""Mass at the platform origin, kg."""

TENSION_MIN = 10.0
"""Lowest admissible cable tension, N."""

TENSION_MAX = 6000.0
"""Highest admissible cable tension, N."""

YOUNG_MODULUS = 35e9
"""Young's modulus of the cables for the stretch model, Pa."""

CABLE_SECTION = 8.205e-6
"""Cable cross-section for the stretch model, m^2."""

POSITION_LOW = np.array([-6.75, -4.75, 0.0])
"""Lower corner of the sampled position box, m, world frame."""

POSITION_HIGH = np.array([6.75, 4.75, 4.75])
"""Upper corner of the sampled position box, m, world frame."""

EULER_LIMIT = np.radians(30.0)
"""Largest magnitude of each sampled Euler angle, rad."""

POSITION_PERTURBATION = 1.0
"""Half-width of the uniform initial position error per axis, m."""

NOISE_STDDEV = 0.005
"""Standard deviation of the cable-length noise, m."""

SUCCESS_POSITION = 0.1
"""Largest position error counted as a success, m."""

SUCCESS_ANGLE = np.radians(1.0)
"""Largest orientation error counted as a success, rad."""

THETA_MAX_DEG = (2, 5, 10, 15, 20, 25, 30, 35, 40)
"""Half-widths of the uniform initial Euler-angle errors, degrees."""


def rotation_from_euler_zyx(euler: np.ndarray) -> np.ndarray:
    """
    Return R = Rz(yaw) Ry(pitch) Rx(roll) for 3-2-1 Euler angles.

    Parameters
    ----------
    euler : (..., 3) array
        (yaw, pitch, roll), rad.

    Returns
    -------
    (..., 3, 3) array
        Rotation matrix from platform to world frame.

    """
    euler = np.asarray(euler, dtype=float)
    cy, cp, cr = np.cos(euler[..., 0]), np.cos(euler[..., 1]), np.cos(euler[..., 2])
    sy, sp, sr = np.sin(euler[..., 0]), np.sin(euler[..., 1]), np.sin(euler[..., 2])
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def quaternion_from_euler_zyx(euler: np.ndarray) -> np.ndarray:
    """
    Return the unit quaternion (w, x, y, z) of qz(yaw) qy(pitch) qx(roll).

    Parameters
    ----------
    euler : (..., 3) array
        (yaw, pitch, roll), rad.

    Returns
    -------
    (..., 4) array
        Scalar-first unit quaternion with w >= 0 for angles within +-90 deg.

    """
    yaw, pitch, roll = np.moveaxis(np.asarray(euler, dtype=float), -1, 0)
    return dualquat.quaternion_from_euler_zyx(yaw, pitch, roll)


def quaternion_angle(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """
    Return the angle of the rotation between two unit quaternions, rad in [0, pi].

    Uses 2 atan2(|vec(q_a* q_b)|, |w(q_a* q_b)|), accurate at small angles and
    insensitive to the sign of either quaternion.
    """
    q_a = np.asarray(q_a, dtype=float)
    q_b = np.asarray(q_b, dtype=float)
    w = np.sum(q_a * q_b, axis=-1)
    vec = (q_a[..., :1] * q_b[..., 1:] - q_b[..., :1] * q_a[..., 1:]
           - np.cross(q_a[..., 1:], q_b[..., 1:]))
    return 2.0 * np.arctan2(np.linalg.norm(vec, axis=-1), np.abs(w))


def cable_vectors(frame_anchors: np.ndarray, platform_anchors: np.ndarray,
                  rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    """
    Return the world-frame vectors from each frame anchor to its platform anchor, m.

    Parameters
    ----------
    frame_anchors, platform_anchors : (n, 3) arrays
        a_i in the world frame and b_i in the platform frame, m.
    rotation : (..., 3, 3) array
        Platform-to-world rotation.
    position : (..., 3) array
        Platform origin in the world frame, m.

    Returns
    -------
    (..., n, 3) array
        r + R b_i - a_i.

    """
    arm = np.einsum('...jk,ik->...ij', rotation, platform_anchors)
    return position[..., None, :] + arm - frame_anchors


def equilibrium_matrix(frame_anchors: np.ndarray, platform_anchors: np.ndarray,
                       rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    """
    Return W with W T = wrench of the cable tensions T on the platform, world frame.

    Rows 0-2: force, rows 3-5: torque about the platform origin. Cable i pulls the
    platform toward its frame anchor, along -u_i with u_i = (r + R b_i - a_i)/l_i.

    Returns
    -------
    (..., 6, n) array

    """
    vectors = cable_vectors(frame_anchors, platform_anchors, rotation, position)
    pull = -vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
    arm = np.einsum('...jk,ik->...ij', rotation, platform_anchors)
    return np.concatenate([pull, np.cross(arm, pull)], axis=-1).swapaxes(-1, -2)


def gravity_wrench(mass: float = PAYLOAD_MASS) -> np.ndarray:
    """Return the world-frame wrench (force, torque about the origin) of gravity, N and N m."""
    return np.array([0.0, 0.0, -mass * GRAVITY, 0.0, 0.0, 0.0])


def minimum_norm_tensions(matrix: np.ndarray, wrench: np.ndarray,
                          low: float = TENSION_MIN, high: float = TENSION_MAX,
                          slack: float = 1e-7) -> tuple:
    """
    Return the minimum-norm tensions within bounds that balance a wrench, and feasibility.

    Solves min |T|^2 subject to W T + w = 0 and low <= T <= high for n = 8 cables.
    With T = T_p + N lam (T_p the pseudo-inverse solution, N an orthonormal basis of
    the null space of W), |T|^2 = |T_p|^2 + |lam|^2, so the problem is the point of a
    convex polygon in the plane closest to the origin: the origin itself, the
    projection of the origin on an edge line, or a vertex (intersection of two edge
    lines), whichever is feasible and smallest. The polygon is non-empty exactly when
    one of these candidates is feasible.

    Parameters
    ----------
    matrix : (..., 6, 8) array
        Equilibrium matrix W of :func:`equilibrium_matrix`.
    wrench : (6,) or (..., 6) array
        External wrench w to balance (e.g. gravity), N and N m.
    low, high : float
        Tension bounds, N.
    slack : float
        Admissible violation of the bounds, relative to ``high``.

    Returns
    -------
    tensions : (..., 8) array
        NaN where infeasible.
    feasible : (...) bool array

    """
    matrix = np.asarray(matrix, dtype=float)
    if matrix.shape[-2:] != (6, 8):
        raise ValueError(f'equilibrium matrix must be (..., 6, 8), got {matrix.shape}')
    batch = matrix.shape[:-2]
    matrix = matrix.reshape(-1, 6, 8)
    target = -np.broadcast_to(wrench, batch + (6,)).reshape(-1, 6)
    u, s, vt = np.linalg.svd(matrix)
    full_rank = s[:, -1] > 1e-9 * s[:, 0]
    inv_s = np.where(full_rank[:, None], 1.0 / np.where(s > 0, s, 1.0), 0.0)
    particular = np.einsum('bji,bj,bkj,bk->bi', vt[:, :6, :], inv_s, u, target)
    null = vt[:, 6:, :].swapaxes(1, 2)
    normals = np.concatenate([null, -null], axis=1)
    offsets = np.concatenate([low - particular, particular - high], axis=1)
    candidates = _polygon_candidates(normals, offsets)
    margin = np.einsum('bkj,bcj->bck', normals, candidates) - offsets[:, None, :]
    ok = np.all(margin >= -slack * high, axis=-1)
    size = np.where(ok, np.sum(candidates ** 2, axis=-1), np.inf)
    best = np.argmin(size, axis=1)
    lam = candidates[np.arange(len(best)), best]
    feasible = full_rank & np.isfinite(size[np.arange(len(best)), best])
    tensions = particular + np.einsum('bij,bj->bi', null, lam)
    tensions = np.where(feasible[:, None], np.clip(tensions, low, high), np.nan)
    return tensions.reshape(batch + (8,)), feasible.reshape(batch)


def _polygon_candidates(normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Return the origin, its projections on the lines g.lam = h and their intersections."""
    count = normals.shape[0]
    norm2 = np.sum(normals ** 2, axis=-1)
    safe = np.where(norm2 > 1e-24, norm2, 1.0)
    projections = np.where((norm2 > 1e-24)[..., None],
                           normals * (offsets / safe)[..., None], np.nan)
    first, second = np.triu_indices(normals.shape[1], k=1)
    g1, g2 = normals[:, first], normals[:, second]
    h1, h2 = offsets[:, first], offsets[:, second]
    det = g1[..., 0] * g2[..., 1] - g1[..., 1] * g2[..., 0]
    good = np.abs(det) > 1e-12
    det = np.where(good, det, 1.0)
    vertices = np.stack([(h1 * g2[..., 1] - h2 * g1[..., 1]) / det,
                         (g1[..., 0] * h2 - g2[..., 0] * h1) / det], axis=-1)
    vertices = np.where(good[..., None], vertices, np.nan)
    return np.concatenate([np.zeros((count, 1, 2)), projections, vertices], axis=1)


@dataclass(frozen=True)
class PoseSample:
    """
    Statically feasible poses of the protocol with their ideal cable lengths.

    Attributes
    ----------
    position : (N, 3) array
        Platform origin, m, world frame.
    euler : (N, 3) array
        3-2-1 Euler angles (yaw, pitch, roll), rad.
    quaternion : (N, 4) array
        Orientation as unit quaternions (w, x, y, z).
    tensions : (N, n) array
        Minimum-norm tension distribution balancing the payload, N.
    lengths : (N, n) array
        Rigid straight-cable lengths |r + R b_i - a_i| plus the length offsets, m.
    drawn : int
        How many poses were drawn to keep N feasible ones.

    """

    position: np.ndarray
    euler: np.ndarray
    quaternion: np.ndarray
    tensions: np.ndarray
    lengths: np.ndarray
    drawn: int


def sample_feasible_poses(frame_anchors: np.ndarray, platform_anchors: np.ndarray,
                          length_offsets: np.ndarray, count: int,
                          rng: np.random.Generator, chunk: int = 4000) -> PoseSample:
    """Draw ``count`` statically feasible poses of the protocol by rejection sampling."""
    if count < 1:
        raise ValueError(f'count must be at least 1, got {count}')
    if np.shape(frame_anchors) != (8, 3):
        raise ValueError('the robustness protocol needs an 8-cable robot')
    kept = {'position': [], 'euler': [], 'tensions': []}
    total = kept_count = 0
    while kept_count < count:
        position = rng.uniform(POSITION_LOW, POSITION_HIGH, size=(chunk, 3))
        euler = rng.uniform(-EULER_LIMIT, EULER_LIMIT, size=(chunk, 3))
        rotation = rotation_from_euler_zyx(euler)
        matrix = equilibrium_matrix(frame_anchors, platform_anchors, rotation, position)
        tensions, feasible = minimum_norm_tensions(matrix, gravity_wrench())
        found = np.flatnonzero(feasible)
        needed = count - kept_count
        # drawn counts the draws up to the last pose kept, not the rest of the last chunk.
        drawn = total + (int(found[needed - 1]) + 1 if found.size >= needed else chunk)
        total += chunk
        if kept_count + found.size == 0 and total >= 50 * chunk:
            raise RuntimeError(f'no statically feasible pose among {total} drawn in the '
                               'protocol box (is this the CoGiRo geometry?)')
        kept['position'].append(position[feasible])
        kept['euler'].append(euler[feasible])
        kept['tensions'].append(tensions[feasible])
        kept_count += found.size
    position, euler, tensions = (np.concatenate(kept[key])[:count]
                                 for key in ('position', 'euler', 'tensions'))
    lengths = rigid_lengths(frame_anchors, platform_anchors, length_offsets,
                            rotation_from_euler_zyx(euler), position)
    return PoseSample(position=position, euler=euler,
                      quaternion=quaternion_from_euler_zyx(euler),
                      tensions=tensions, lengths=lengths, drawn=drawn)


def rigid_lengths(frame_anchors: np.ndarray, platform_anchors: np.ndarray,
                  length_offsets: np.ndarray, rotation: np.ndarray,
                  position: np.ndarray) -> np.ndarray:
    """Return straight rigid cable lengths |r + R b_i - a_i| + offset_i, m."""
    vectors = cable_vectors(frame_anchors, platform_anchors, rotation, position)
    return np.linalg.norm(vectors, axis=-1) + length_offsets


def noisy_lengths(sample: PoseSample, length_offsets: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """
    Return stretched, noisy cable lengths of the protocol's noisy case, m.

    y_i = |l_i| / (1 + T_i / (E A0)) + offset_i + n_i with n_i ~ N(0, (5 mm)^2).
    """
    geometric = sample.lengths - length_offsets
    stretched = geometric / (1.0 + sample.tensions / (YOUNG_MODULUS * CABLE_SECTION))
    noise = rng.normal(0.0, NOISE_STDDEV, size=geometric.shape)
    return stretched + length_offsets + noise


def unit_perturbations(count: int, rng: np.random.Generator) -> tuple:
    """
    Return uniform draws in [-1, 1] for the position and Euler-angle start errors.

    The same draws are scaled by every theta_max (common random numbers), so the
    success-rate curve against theta_max is not blurred by resampling.
    """
    return (rng.uniform(-1.0, 1.0, size=(count, 3)), rng.uniform(-1.0, 1.0, size=(count, 3)))


def pose_errors(position: np.ndarray, quaternion: np.ndarray,
                true_position: np.ndarray, true_quaternion: np.ndarray) -> tuple:
    """Return position error (m) and orientation error (rad) against the truth."""
    return (np.linalg.norm(position - true_position, axis=-1),
            quaternion_angle(quaternion, true_quaternion))


def successes(position_error: np.ndarray, angle_error: np.ndarray) -> np.ndarray:
    """Return the protocol's success mask: within 0.1 m and 1 deg of the truth (NaN fails)."""
    return (position_error <= SUCCESS_POSITION) & (angle_error <= SUCCESS_ANGLE)
