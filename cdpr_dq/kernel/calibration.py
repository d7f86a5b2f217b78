"""
Derivatives of the cable-length residuals in the robot's parameters, for calibration.

The measurement model of cable i at the pose η (rotation R, translation t) is

    ℓ_i(q_i, T_i) = s_i q_i (1 + T_i/EA_i) = L_i(η; a_i, b_i) + offset_i,

q_i the recorded JointState position (a length, or a winch reading that the robot's
``position_scales`` s_i turn into one), stretched by the recorded tension T_i (the effort) on
an elastic cable exactly as the estimator stretches it
(:func:`cdpr_dq.kernel.cables.stretched_length`), and L_i the geometric length of
:func:`cdpr_dq.kernel.cables.cable_directions` (|t + R b_i − a_i| for a point anchor, the arc
and free segment over a swivelling pulley). The residual r_i = L_i + offset_i − ℓ_i is
modelled minus measured length (m). Each parameter of cable i moves r_i alone, so its
derivatives are per-cable numbers: one for an offset, a scale or a pulley radius, three for an
anchor.

Anchors: ũ_i, the platform-frame unit vector of the free segment, is ∂L_i/∂p_i of the
attachment point p_i = t + R b_i (world frame: R ũ_i). Moving a_i moves the whole pulley with
it (its axis fixed), which changes L_i as moving p_i the opposite way does, so
∂L_i/∂a_i = −R ũ_i; and ∂L_i/∂b_i = Rᵀ ∂L_i/∂p_i = ũ_i. Both hold for point anchors and
pulleys alike.

The derivative block of one cable has :data:`DERIVATIVE_COLUMNS` numbers, in the order of the
column constants below; :mod:`cdpr_dq.estimation.calibration` maps them to the free parameters (its
``FREE_KINDS`` table). A new kind of parameter is one function here, its columns in this layout
and :func:`calibration_rows`, and one row of that table.
"""

import numpy as np

from . import cables as cable_model
from .batch import jacobian_at
from .jit import jit
from .linalg import runtime

OFFSET_COLUMN = 0
"""∂r_i/∂offset_i."""
FRAME_ANCHOR_COLUMNS = (1, 4)
"""∂r_i/∂a_i, x, y, z (world frame)."""
PLATFORM_ANCHOR_COLUMNS = (4, 7)
"""∂r_i/∂b_i, x, y, z (platform frame)."""
SCALE_COLUMN = 7
"""∂r_i/∂s_i."""
RADIUS_COLUMN = 8
"""∂r_i/∂r_i, the pulley radius."""
DERIVATIVE_COLUMNS = 9
"""Numbers in one cable's derivative block."""


@jit
def measurement_residual(length, offset, measured):
    """Return r_i = L_i + offset_i − ℓ_i, modelled minus measured cable length, m."""
    return length + offset - measured


@jit
def length_offset_derivative():
    """Return ∂r_i/∂offset_i = 1: the offset adds to the modelled length."""
    return 1.0


@jit
def frame_anchor_derivative(rot, u, out):
    """
    Write ∂L_i/∂a_i = −R ũ_i (world frame, m/m).

    For a point anchor L_i = |d_i|, d_i = t + R b_i − a_i, so ∂L_i/∂a_i = −d_i/|d_i|; over a
    pulley by translation invariance (module docstring). ũ_i is the platform-frame free-segment
    direction of :func:`cdpr_dq.kernel.cables.cable_directions`: moving the anchor towards the
    platform shortens the cable.
    """
    for r in range(3):
        out[r] = -(rot[r, 0] * u[0] + rot[r, 1] * u[1] + rot[r, 2] * u[2])


@jit
def platform_anchor_derivative(u, out):
    """
    Write ∂L_i/∂b_i = ũ_i (platform frame, m/m).

    ∂L_i/∂b_i = Rᵀ ∂L_i/∂p_i = ũ_i, b_i being in the platform frame (for a point anchor
    ∂|d_i|/∂b_i = Rᵀ d_i/|d_i|).
    """
    for r in range(3):
        out[r] = u[r]


@jit
def position_scale_derivative(measured, scale):
    """
    Return ∂r_i/∂s_i = −q_i (1 + T_i/EA_i) = −ℓ_i/s_i (m): a larger scale lengthens ℓ_i.

    ℓ_i is linear in s_i (module docstring), so its derivative is ℓ_i over s_i.
    """
    return -measured / scale


@jit
def pulley_radius_derivative(geometry, radius):
    """
    Return ∂L_i/∂r_i of a cable over a swivelling pulley, at a fixed platform point (m/m).

    With :func:`cdpr_dq.kernel.cables.swivel_pulley`'s L = r β + f, β = π − φ, the pulley
    centre a + r u moving with r: d_u = ρ − r, D² = d_u² + d_z², f² = D² − r² give
    ∂f/∂r = −ρ/f and ∂φ/∂r = d_z/D² − (rρ + f²)/(f D²), so that

        ∂L/∂r = β − (f d_u + r d_z)/D²,

    finite also with the anchor on the circle (f = 0) and for r = 0 (a point anchor growing a
    pulley: π/2 − atan2(d_z, ρ) − ρ/D).
    """
    _, free, phi, _, du, dz, _, _, _, _, _, _ = geometry
    # p at the centre itself (D = 0) is no cable: the floor only keeps the number finite.
    return (np.pi - phi) - (free * du + radius * dz) / max(du * du + dz * dz, 1e-300)


@jit
def calibration_rows(packed, poses, positions, tensions, residual, lam, derivatives):
    """
    Write, for N poses (N, 8) and recorded positions q (N, n), the residuals and Jacobians.

    ``tensions`` (N, n): the recorded tensions T_i, N, which stretch the elastic cables' lengths
    (zeros: no stretch; rigid cables ignore them). ``residual`` (N, n): r_i of
    :func:`measurement_residual`, m; ``lam`` (N, n, 6): Λ of eq. 66, ∂r_i/∂θ of the pose
    perturbation η exp(θ) (the solver's rows, :func:`cdpr_dq.kernel.cables.jacobian`);
    ``derivatives`` (N, n, DERIVATIVE_COLUMNS): each cable's parameter derivatives in the
    column layout of this module. Offsets, scales and stiffnesses are the packed robot's.
    """
    model = cable_model.model_from(packed)
    c = model.cables
    n = positions.shape[1]
    rot = np.empty((3, 3))
    t = np.empty(3)
    u = np.empty((n, 3))
    lengths = np.empty(n)
    everything = np.arange(n)
    stretch = runtime(True)
    first, last = FRAME_ANCHOR_COLUMNS
    low, high = PLATFORM_ANCHOR_COLUMNS
    for row in range(poses.shape[0]):
        jacobian_at(model, everything, poses[row], rot, t, u, lengths, lam[row])
        for i in range(n):
            measured = cable_model.stretched_length(model, i, positions[row, i],
                                                    tensions[row, i], stretch)
            residual[row, i] = measurement_residual(lengths[i], c[i, cable_model.OFFSET],
                                                    measured)
            block = derivatives[row, i]
            block[OFFSET_COLUMN] = length_offset_derivative()
            frame_anchor_derivative(rot, u[i], block[first:last])
            platform_anchor_derivative(u[i], block[low:high])
            block[SCALE_COLUMN] = position_scale_derivative(measured, c[i, cable_model.SCALE])
            radius = c[i, cable_model.RADIUS]
            geometry = cable_model.swivel_pulley(
                c[i, cable_model.ANCHOR:cable_model.ANCHOR + 3],
                c[i, cable_model.AXIS:cable_model.AXIS + 3], radius,
                cable_model.attachment_point(model, i, rot, t))
            block[RADIUS_COLUMN] = pulley_radius_derivative(geometry, radius)
