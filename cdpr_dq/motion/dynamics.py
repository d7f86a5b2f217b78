"""
Equations of motion of a cable robot's platform (paper §13, Theorems 1 and 4).

State: pose η (unit dual quaternion, ``(..., 8)``), twist φ = η⁻¹η̇ = ½w + ½εv (eq. 32) and
its rate α = φ̇, both ``(..., 6)`` in the basis (i, j, k, εi, εj, εk), body (platform) frame.
Wrenches τ = 2q + 2εp (eq. 33): torque q (N·m) and force p (N) applied to the platform at the
platform origin, platform frame, so that τ·φ = q·w + p·v is the power (eq. 36).

The equation of motion is τ = μ + Mα (eq. 87) with the effective mass M of eq. (86).  The bias
term μ implemented here is the one proved by Newton–Euler, by the energy balance and by
Theorem 4; it differs from the printed eq. (88) in the sign of one term (see
:func:`bias_wrench`).  Every function broadcasts over leading axes.
"""

from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Tuple

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.algebra.vectors import cross

STANDARD_GRAVITY = (0.0, 0.0, -9.81)

WrenchFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class PlatformModel:
    """
    Mass properties of the platform and, optionally, the cables that drive it.

    Attributes
    ----------
    mass : float
        Platform mass m_e (kg), > 0.
    inertia : numpy.ndarray
        (3, 3) inertia tensor M_e about the centre of mass, platform frame (kg·m²), symmetric
        positive definite.
    com : numpy.ndarray
        (3,) centre of mass r_0 in the platform frame (m).
    gravity : numpy.ndarray
        (3,) gravitational acceleration g in the world frame (m/s²).
    robot : CableRobot or None
        The robot whose cables drive the platform (``jacobian``, ``frame_anchors``,
        ``platform_anchors``); None for a free body.
    actuator_inertia : numpy.ndarray or None
        (n, n) effective no-load mass M_0 of the actuators (eq. 83), kg (a cable-length
        coordinate is in m); None when the actuators are massless.

    """

    mass: float
    inertia: np.ndarray
    com: Any = (0.0, 0.0, 0.0)
    gravity: Any = STANDARD_GRAVITY
    robot: Any = None
    actuator_inertia: Optional[np.ndarray] = None
    platform_matrix: np.ndarray = field(init=False, repr=False)
    com_star: np.ndarray = field(init=False, repr=False)
    velocity_matrix: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Check and normalise the fields: arrays of the right shapes, physical values."""
        mass = float(self.mass)
        if not np.isfinite(mass) or mass <= 0.0:
            raise ValueError(f'platform mass must be a positive number of kg, got {self.mass!r}')
        inertia = _matrix(self.inertia, (3, 3), 'platform inertia')
        if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-12):
            raise ValueError('platform inertia must be a symmetric 3x3 matrix')
        if np.linalg.eigvalsh(inertia).min() <= 0.0:
            raise ValueError('platform inertia must be positive definite')
        com = _matrix(self.com, (3,), 'platform centre of mass')
        gravity = _matrix(self.gravity, (3,), 'gravity')
        object.__setattr__(self, 'mass', mass)
        object.__setattr__(self, 'inertia', inertia)
        object.__setattr__(self, 'com', com)
        object.__setattr__(self, 'gravity', gravity)
        object.__setattr__(self, 'actuator_inertia', self._checked_actuator_inertia())
        object.__setattr__(self, 'platform_matrix', _platform_matrix(mass, inertia, com))
        star = _skew(com)
        object.__setattr__(self, 'com_star', star)
        # (w, v) ↦ (v_c, M_e w) with v_c = v + w × r_0 = v − [r_0]× w
        velocity_matrix = np.block([[-star, np.eye(3)], [inertia, np.zeros((3, 3))]])
        object.__setattr__(self, 'velocity_matrix', velocity_matrix)

    def _checked_actuator_inertia(self) -> Optional[np.ndarray]:
        if self.actuator_inertia is None:
            return None
        if self.robot is None:
            raise ValueError('actuator inertia needs the robot whose cables it drives')
        n = self.robot.n
        value = np.asarray(self.actuator_inertia, dtype=float)
        if value.shape == (n,):
            value = np.diag(value)
        value = _matrix(value, (n, n), 'actuator inertia')
        if not np.allclose(value, value.T, rtol=1e-9, atol=1e-12):
            raise ValueError('actuator inertia must be symmetric')
        if np.linalg.eigvalsh(value).min() < 0.0:
            raise ValueError('actuator inertia must be positive semi-definite')
        return value

    @classmethod
    def from_robot(cls, robot: Any) -> 'PlatformModel':
        """
        Return the model described by the optional dynamics fields of ``robot``.

        Raises
        ------
        ValueError
            If the robot file gives no ``platform_mass`` or ``platform_inertia``.

        """
        mass = getattr(robot, 'platform_mass', None)
        inertia = getattr(robot, 'platform_inertia', None)
        if mass is None or inertia is None:
            raise ValueError('the robot has no platform_mass/platform_inertia: dynamics needs '
                             'both in the robot parameter file')
        com = getattr(robot, 'platform_com', None)
        gravity = getattr(robot, 'gravity', None)
        return cls(mass=mass, inertia=np.reshape(inertia, (3, 3)),
                   com=(0.0, 0.0, 0.0) if com is None else com,
                   gravity=STANDARD_GRAVITY if gravity is None else gravity,
                   robot=robot, actuator_inertia=getattr(robot, 'actuator_inertia', None))


def _matrix(value: Any, shape: Tuple[int, ...], what: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f'{what} must have shape {shape}, got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{what} must be finite')
    return array.copy()


def _skew(r: np.ndarray) -> np.ndarray:
    x, y, z = r
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _platform_matrix(mass: float, inertia: np.ndarray, com: np.ndarray) -> np.ndarray:
    """
    Return the platform part of the effective mass, eq. (86) without Λᵀ M_0 Λ.

    M_p = 4 [[M_e − m r_0⋆², m r_0⋆], [−m r_0⋆, m I]] (6×6, twist basis), so that the kinetic
    energy of the platform is ½ φ·M_p φ = ½ m |v + w × r_0|² + ½ w·M_e w (eq. 85).
    """
    star = _skew(com)
    upper = np.hstack([inertia - mass * star @ star, mass * star])
    lower = np.hstack([-mass * star, mass * np.eye(3)])
    return 4.0 * np.vstack([upper, lower])


def _jacobian(model: PlatformModel, pose: np.ndarray) -> np.ndarray:
    return np.asarray(model.robot.jacobian(pose), dtype=float)


def effective_mass(model: PlatformModel, pose: np.ndarray) -> np.ndarray:
    """
    Return the effective mass M = M_p + Λᵀ M_0 Λ (eq. 86), shape ``(..., 6, 6)``.

    Parameters
    ----------
    model : PlatformModel
        Mass properties (and cables, for the actuator part).
    pose : numpy.ndarray
        (..., 8) unit dual quaternions; the actuator part depends on the pose through Λ.

    """
    pose = np.asarray(pose, dtype=float)
    platform = np.broadcast_to(model.platform_matrix, pose.shape[:-1] + (6, 6))
    if model.actuator_inertia is None:
        return platform.copy()
    jac = _jacobian(model, pose)
    return platform + np.swapaxes(jac, -1, -2) @ model.actuator_inertia @ jac


def length_accelerations(robot: Any, pose: np.ndarray, twist: np.ndarray,
                         acceleration: Optional[np.ndarray] = None,
                         jacobian: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the cable-length accelerations ℓ̈ = (L_φ Λ) φ + Λ α, shape ``(..., n)`` (m/s²).

    With ``acceleration`` None only the velocity term L_φ(Λφ) = (L_φ Λ) φ of eq. (92) is
    returned.  It is the exact second time derivative of ℓ_i = |a_i − t − R b_i| at α = 0:
    with s_i = v + w × b_i (the anchor's velocity, platform frame) and û_i the unit vector
    from the platform anchor to the frame anchor in the platform frame,
    (L_φ Λ φ)_i = (|s_i|² − (û_i·s_i)²) / ℓ_i − û_i·(w × s_i).
    ``jacobian`` is Λ at ``pose`` if the caller has it already.
    """
    pose = np.asarray(pose, dtype=float)
    twist = np.asarray(twist, dtype=float)
    w, v = dq.velocities_from_twist(twist)
    anchors = np.asarray(robot.platform_anchors, dtype=float)
    offset = np.asarray(robot.frame_anchors, dtype=float) - dq.translation(pose)[..., None, :]
    # frame anchors relative to the platform anchors, platform frame: (..., n, 3)
    rot = dq.rotation_matrix_from_quaternion(pose[..., :4])
    d = offset @ rot - anchors  # rows Rᵀ(a_i − t) − b_i
    length = np.sqrt(np.sum(d * d, axis=-1))
    u = d / length[..., None]
    w = w[..., None, :]
    s = v[..., None, :] + cross(w, anchors)
    along = np.sum(u * s, axis=-1)
    bias = (np.sum(s * s, axis=-1) - along ** 2) / length - np.sum(u * cross(w, s), axis=-1)
    if acceleration is None:
        return bias
    jac = robot.jacobian(pose) if jacobian is None else jacobian
    return bias + (jac @ np.asarray(acceleration, dtype=float)[..., None])[..., 0]


def gravity_in_platform(model: PlatformModel, pose: np.ndarray) -> np.ndarray:
    """Return g̃ = Q̄ g Q (eq. 89): gravity in the platform frame, shape ``(..., 3)`` (m/s²)."""
    return dq.rotate(dq.quaternion_conjugate(np.asarray(pose, dtype=float)[..., :4]),
                     model.gravity)


def _platform_bias(model: PlatformModel, pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
    # rigid-body part of μ, written with the velocity of the centre of mass v_c = v + w × r_0:
    # w × v + w × (w × r_0) = w × v_c, and the torque adds m r_0 × (w × v_c − g̃)
    velocities = 2.0 * twist
    pair = (velocities @ model.velocity_matrix.T).reshape(twist.shape[:-1] + (2, 3))
    both = cross(velocities[..., None, :3], pair)  # w × v_c, w × (M_e w)
    linear = model.mass * (both[..., 0, :] - gravity_in_platform(model, pose))
    torque = both[..., 1, :] + linear @ model.com_star.T
    out = np.empty(np.broadcast_shapes(torque.shape, linear.shape)[:-1] + (6,))
    out[..., :3] = torque
    out[..., 3:] = linear
    return 2.0 * out


def bias_wrench(model: PlatformModel, pose: np.ndarray, twist: np.ndarray,
                jacobian: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return μ of the equation of motion τ = μ + Mα (eq. 87), shape ``(..., 6)``.

    μ = 2 w × (M_e w) + 2ε m w × v
        + 2m ((w·r_0)(r_0 × w) + r_0 × (w × v) + ε w × (w × r_0))
        + Λᵀ M_0 (L_φ Λ) φ − 2m (r_0 × g̃ + ε g̃).

    This is eq. (88) with the sign of the term (w·r_0)(w × r_0) reversed: the printed
    +2m (w·r_0)(w × r_0) disagrees with Newton–Euler, whose torque at the origin contains
    m r_0 × (w × (w × r_0)) = m (w·r_0)(r_0 × w).  The term does no work (it is orthogonal to
    w), so the energy balance cannot see it; Theorem 4 and Newton–Euler do (test_dynamics).
    ``jacobian`` is Λ at ``pose`` if the caller has it already.
    """
    pose = np.asarray(pose, dtype=float)
    twist = np.asarray(twist, dtype=float)
    mu = _platform_bias(model, pose, twist)
    if model.actuator_inertia is None:
        return mu
    jac = _jacobian(model, pose) if jacobian is None else jacobian
    return mu + _actuator_wrench(model, jac, length_accelerations(model.robot, pose, twist))


def _actuator_wrench(model: PlatformModel, jac: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    # Λᵀ M_0 ℓ̈: the wrench of the no-load forces (eq. 91)
    return (np.swapaxes(jac, -1, -2) @ (lengths @ model.actuator_inertia.T)[..., None])[..., 0]


def inverse_dynamics(model: PlatformModel, pose: np.ndarray, twist: np.ndarray,
                     acceleration: np.ndarray, jacobian: Optional[np.ndarray] = None,
                     actuators: bool = True) -> np.ndarray:
    """
    Return the wrench τ = μ + Mα (eq. 87) that produces ``acceleration``, ``(..., 6)``.

    With actuator inertia, τ = Λᵀ f is the wrench of the actuator forces f (eq. 68-69), which
    includes the no-load forces of eq. (92); with ``actuators=False`` (or no actuator inertia)
    it is the platform's own part, the wrench the cables must apply to the platform.
    ``jacobian`` is Λ at ``pose`` if the caller has it already.
    """
    pose = np.asarray(pose, dtype=float)
    twist = np.asarray(twist, dtype=float)
    acceleration = np.asarray(acceleration, dtype=float)
    tau = _platform_bias(model, pose, twist) + acceleration @ model.platform_matrix.T
    if model.actuator_inertia is None or not actuators:
        return tau
    jac = _jacobian(model, pose) if jacobian is None else jacobian
    lengths = length_accelerations(model.robot, pose, twist, acceleration, jacobian=jac)
    return tau + _actuator_wrench(model, jac, lengths)


def forward_dynamics(model: PlatformModel, pose: np.ndarray, twist: np.ndarray,
                     wrench: np.ndarray) -> np.ndarray:
    """Return α = M⁻¹ (τ − μ), the twist rate under the applied wrench τ, ``(..., 6)``."""
    rhs = np.asarray(wrench, dtype=float) - bias_wrench(model, pose, twist)
    mass = effective_mass(model, pose)
    mass, rhs = np.broadcast_to(mass, rhs.shape[:-1] + (6, 6)), rhs
    return np.linalg.solve(mass, rhs[..., None])[..., 0]


def no_load_forces(model: PlatformModel, pose: np.ndarray, twist: np.ndarray,
                   acceleration: np.ndarray) -> np.ndarray:
    """
    Return f_0 = M_0 L_φ(Λφ) + M_0 Λ α (eq. 92), ``(..., n)`` (N): the actuators' own share.

    Zero when the model has no actuator inertia.
    """
    lengths = length_accelerations(model.robot, pose, twist, acceleration)
    if model.actuator_inertia is None:
        return np.zeros_like(lengths)
    return lengths @ model.actuator_inertia.T


def kinetic_energy(model: PlatformModel, pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Return e = ½ φ·Mφ (eq. 84, 85) in J, shape ``(...)``."""
    twist = np.asarray(twist, dtype=float)
    mass = effective_mass(model, pose)
    return 0.5 * np.einsum('...i,...ij,...j->...', twist, mass, twist)


def potential_energy(model: PlatformModel, pose: np.ndarray) -> np.ndarray:
    """Return v = −m g·h (eq. 135), h = t + R r_0 the world centre of mass, in J, ``(...)``."""
    centre = dq.transform_points(np.asarray(pose, dtype=float), model.com)
    return -model.mass * (centre @ model.gravity)


def _bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # ab − ba for pure dual quaternions, = 2 a × b of eq. (115)
    return 2.0 * dq.cross(a, b)


def _dexp_inverse(theta: np.ndarray, twist: np.ndarray) -> np.ndarray:
    # θ̇ of η = η_0 exp(θ) with body twist φ = η⁻¹η̇ = θ̇ − ½[θ, θ̇] + … (cf. eq. 124), inverted:
    # θ̇ = φ + ½[θ, φ] + (1/12)[θ, [θ, φ]] + O(θ⁴), as many terms as RK4 needs
    once = _bracket(theta, twist)
    return twist + 0.5 * once + _bracket(theta, once) / 12.0


def integrate(model: PlatformModel, pose: np.ndarray, twist: np.ndarray,
              wrench: WrenchFunction, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (pose, twist) after one Runge–Kutta–Munthe-Kaas step of order 4.

    The pose moves on the unit dual quaternions as η = η_0 exp(θ) (Theorem 2), θ integrated in
    the Lie algebra, so it stays a unit dual quaternion to rounding error; φ̇ = α is the forward
    dynamics under ``wrench(pose, twist) -> (..., 6)``.

    Parameters
    ----------
    model : PlatformModel
        Mass properties, gravity and cables of the platform.
    pose, twist : numpy.ndarray
        (..., 8) and (..., 6) state at the start of the step.
    wrench : callable
        Applied wrench as a function of the state (external forces, cables), N and N·m.
    dt : float
        Step length, s.

    """
    pose = np.asarray(pose, dtype=float)
    twist = np.asarray(twist, dtype=float)

    def slopes(theta: np.ndarray, rate: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        here = dq.multiply(pose, dq.exp(theta))
        return (_dexp_inverse(theta, rate),
                forward_dynamics(model, here, rate, wrench(here, rate)))

    zero = np.zeros_like(twist)
    k1 = slopes(zero, twist)
    k2 = slopes(0.5 * dt * k1[0], twist + 0.5 * dt * k1[1])
    k3 = slopes(0.5 * dt * k2[0], twist + 0.5 * dt * k2[1])
    k4 = slopes(dt * k3[0], twist + dt * k3[1])
    theta = dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    rate = twist + dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    return dq.normalize(dq.multiply(pose, dq.exp(theta))), rate


class Simulator:
    """
    A platform moving by its forward dynamics under cable tensions and gravity.

    Parameters
    ----------
    model : PlatformModel
        Needs ``model.robot`` to turn tensions into a wrench.
    pose : numpy.ndarray
        (8,) initial unit dual quaternion.
    twist : numpy.ndarray, optional
        (6,) initial twist, default at rest.

    """

    def __init__(self, model: PlatformModel, pose: np.ndarray,
                 twist: Optional[np.ndarray] = None) -> None:
        """Start at ``pose`` with ``twist`` (default at rest) at time 0."""
        if model.robot is None:
            raise ValueError('the simulator needs a model with a robot (cables)')
        self.model = model
        self.pose = dq.normalize(np.asarray(pose, dtype=float))
        self.twist = np.zeros(6) if twist is None else np.asarray(twist, dtype=float).copy()
        self.time = 0.0

    def cable_wrench(self, pose: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """Return the wrench −Λᵀ t of pulling forces t ≥ 0 (f = −t of eq. 64-69)."""
        jac = np.asarray(self.model.robot.jacobian(pose), dtype=float)
        return -np.einsum('...nj,...n->...j', jac, tensions)

    def step(self, tensions: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
        """
        Advance by ``dt`` seconds with the pulling forces ``tensions`` (N) held constant.

        They are the actuators' forces with the sign of a tension, −f of eq. (64); with
        actuator inertia the cables' own tensions differ from them by the no-load forces
        (``cdpr_dq.motion.feedforward.actuator_forces``), without it they are the cable tensions.
        Returns the new pose; ``self.twist`` and ``self.time`` are updated too.
        """
        tensions = np.asarray(tensions, dtype=float)
        if tensions.shape != (self.model.robot.n,):
            raise ValueError(f'tensions must have shape ({self.model.robot.n},), '
                             f'got {tensions.shape}')
        if not np.all(np.isfinite(tensions)) or not np.isfinite(dt) or dt <= 0.0:
            raise ValueError('tensions must be finite and dt a positive number of seconds')
        h = dt / substeps
        for _ in range(substeps):
            self.pose, self.twist = integrate(
                self.model, self.pose, self.twist,
                lambda pose, _twist: self.cable_wrench(pose, tensions), h)
        self.time += dt
        return self.pose

    def energy(self) -> float:
        """Return e + v, kinetic plus gravitational potential energy of the state, J."""
        return float(kinetic_energy(self.model, self.pose, self.twist)
                     + potential_energy(self.model, self.pose))
