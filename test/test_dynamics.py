"""
Tests of cdpr_dq.motion.dynamics: the equation of motion τ = μ + Mα (§13) and its integration.

Each formula is checked against something written independently here: Newton–Euler for a rigid
body with an offset centre of mass, Theorem 4 with Lie derivatives by central differences along
η exp(sθ), the energy balance d/dt(e + v) = τ·φ (eq. 36) along simulated motions, finite
differences of the cable lengths, and conservation laws of a free body.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.motion import dynamics as dyn
from cdpr_dq.algebra import lie
from cdpr_dq.model.robot import CableRobot

COGIRO_FRAME = np.array([
    [-7.1775, -5.4361, 5.3911], [-7.4594, -5.1504, 5.3999], [-7.3911, 5.1940, 5.3976],
    [-7.1026, 5.4753, 5.4094], [7.2398, 5.3759, 5.4093], [7.5208, 5.0851, 5.4200],
    [7.4461, -5.2539, 5.3874], [7.1608, -5.5342, 5.3973]])
COGIRO_PLATFORM = np.array([
    [0.5032, -0.4928, 0.0], [-0.5097, 0.3508, 0.9976], [-0.5032, -0.2700, 0.0],
    [0.4960, 0.3561, 0.9996], [-0.5032, 0.4928, 0.0], [0.4998, -0.3404, 0.9991],
    [0.5021, 0.2750, -0.0007], [-0.5045, -0.3463, 0.9976]])
COGIRO_INERTIA = np.array([[36.598, -0.453, 3.012], [-0.453, 35.982, -1.539],
                           [3.012, -1.539, 25.439]])
COGIRO_COM = np.array([-0.034, -0.013, 0.264])
COGIRO_MASS = 91.058


def cogiro() -> CableRobot:
    """Return the CoGiRo geometry (../shared/robots/cogiro.md), built here, not from a file."""
    return CableRobot(cable_names=tuple(f'cable{i}' for i in range(1, 9)),
                      frame_anchors=COGIRO_FRAME, platform_anchors=COGIRO_PLATFORM)


def cogiro_model(actuator_inertia=None, gravity=dyn.STANDARD_GRAVITY) -> dyn.PlatformModel:
    """Return CoGiRo's published mass properties on its geometry."""
    return dyn.PlatformModel(mass=COGIRO_MASS, inertia=COGIRO_INERTIA, com=COGIRO_COM,
                             gravity=gravity, robot=cogiro(), actuator_inertia=actuator_inertia)


def random_inertia(rng: np.random.Generator) -> np.ndarray:
    """Return a physical inertia tensor: principal moments obeying the triangle inequality."""
    moments = rng.uniform(0.5, 2.0, 3)
    moments[2] = rng.uniform(abs(moments[0] - moments[1]) + 0.1, moments[0] + moments[1])
    rot = dq.rotation_matrix_from_quaternion(dq.normalize(np.r_[rng.normal(size=4), 0, 0, 0, 0]
                                                          )[:4])
    return rot @ np.diag(moments) @ rot.T


def random_pose(rng: np.random.Generator, centre=(0.0, 0.0, 2.0), spread=1.0,
                angle=0.4) -> np.ndarray:
    """Return a unit dual quaternion near ``centre`` with a rotation of up to ``angle`` rad."""
    axis = rng.normal(size=3)
    rotvec = axis / np.linalg.norm(axis) * rng.uniform(0.0, angle)
    q = dq.quaternion_from_rotation_vector(rotvec)
    return dq.from_quaternion_translation(q, np.asarray(centre) + spread * rng.uniform(-1, 1, 3))


def skew(r):
    """Return the matrix of r × (·)."""
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def newton_euler(mass, inertia_com, com, gravity, pose, w, v, dw, dv):
    """
    Return (torque, force) at the platform origin, platform frame, by Newton–Euler.

    Written from first principles, not from the paper: the inertia about the origin by the
    parallel-axis theorem I_o = I_c + m(|r0|² I − r0 r0ᵀ); the acceleration of the centre of
    mass in the moving frame is v̇ + ẇ × r0 + w × v + w × (w × r0); gravity g̃ = Rᵀ g.
    """
    rot = dq.to_matrix(pose)[:3, :3]
    g_body = rot.T @ gravity
    inertia_origin = inertia_com + mass * (com @ com * np.eye(3) - np.outer(com, com))
    force = mass * (dv + np.cross(dw, com) + np.cross(w, v) + np.cross(w, np.cross(w, com))) \
        - mass * g_body
    torque = (inertia_origin @ dw + np.cross(w, inertia_origin @ w)
              + mass * np.cross(com, dv + np.cross(w, v)) - mass * np.cross(com, g_body))
    return torque, force


def printed_eq88(mass, inertia_com, com, g_body, w, v):
    """Return μ exactly as printed in eq. (88) (no actuators)."""
    real = (2 * np.cross(w, inertia_com @ w)
            + 2 * mass * (np.dot(w, com) * np.cross(w, com) + np.cross(com, np.cross(w, v)))
            - 2 * mass * np.cross(com, g_body))
    dual = 2 * mass * np.cross(w, v) + 2 * mass * np.cross(w, np.cross(w, com)) \
        - 2 * mass * g_body
    return np.r_[real, dual]


# -- Newton–Euler ---------------------------------------------------------------------------------


@settings(max_examples=40)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_inverse_dynamics_matches_newton_euler(seed):
    rng = np.random.default_rng(seed)
    mass = rng.uniform(0.5, 100.0)
    inertia = random_inertia(rng)
    com = rng.uniform(-0.5, 0.5, 3)
    gravity = rng.normal(size=3) * 5
    model = dyn.PlatformModel(mass=mass, inertia=inertia, com=com, gravity=gravity)
    pose = random_pose(rng, spread=3.0, angle=np.pi)
    w, v, dw, dv = rng.normal(size=(4, 3)) * 2
    tau = dyn.inverse_dynamics(model, pose, dq.twist_from_velocities(w, v),
                               dq.twist_from_velocities(dw, dv))
    torque, force = newton_euler(mass, inertia, com, gravity, pose, w, v, dw, dv)
    np.testing.assert_allclose(tau, np.r_[2 * torque, 2 * force], rtol=1e-11,
                               atol=1e-11 * np.abs(tau).max())


def test_printed_eq88_differs_from_newton_euler_in_one_sign():
    rng = np.random.default_rng(7)
    mass, inertia, com = 3.0, random_inertia(rng), np.array([0.3, -0.2, 0.5])
    model = dyn.PlatformModel(mass=mass, inertia=inertia, com=com, gravity=(0, 0, -9.81))
    pose = random_pose(rng)
    w, v = rng.normal(size=(2, 3))
    g_body = dq.to_matrix(pose)[:3, :3].T @ model.gravity
    mu = dyn.bias_wrench(model, pose, dq.twist_from_velocities(w, v))
    torque, force = newton_euler(mass, inertia, com, model.gravity, pose, w, v, np.zeros(3),
                                 np.zeros(3))
    np.testing.assert_allclose(mu, np.r_[2 * torque, 2 * force], rtol=1e-12, atol=1e-12)
    printed = printed_eq88(mass, inertia, com, g_body, w, v)
    # the printed real part carries +2m (w·r0)(w × r0); Newton–Euler needs −2m (w·r0)(w × r0)
    gap = printed - mu
    np.testing.assert_allclose(gap[:3], 4 * mass * np.dot(w, com) * np.cross(w, com),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gap[3:], 0.0, atol=1e-12)
    assert np.abs(gap).max() > 1e-2


def test_effective_mass_gives_the_kinetic_energy_of_eq85():
    rng = np.random.default_rng(3)
    model = dyn.PlatformModel(mass=5.0, inertia=random_inertia(rng), com=[0.1, 0.2, -0.3])
    w, v = rng.normal(size=(2, 3))
    e = dyn.kinetic_energy(model, dq.IDENTITY, dq.twist_from_velocities(w, v))
    expected = (0.5 * model.mass * np.sum((v + np.cross(w, model.com)) ** 2)
                + 0.5 * w @ model.inertia @ w)
    assert e == pytest.approx(expected, rel=1e-13)
    mass = dyn.effective_mass(model, dq.IDENTITY)
    np.testing.assert_allclose(mass, mass.T, atol=1e-12)
    assert np.linalg.eigvalsh(mass).min() > 0.0


# -- cable-length accelerations ---------------------------------------------------------------


@settings(max_examples=25)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_length_accelerations_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    robot = cogiro()
    pose = random_pose(rng)
    twist, accel = rng.normal(size=(2, 6)) * 0.5
    h = 1e-4
    # η(s) = η exp(s φ + ½ s² α) has twist φ + s α + O(s²): the bracket terms of dexp start
    # with ½[θ, θ̇] = ½[sφ, φ] + O(s²) = O(s²), so ℓ''(0) = (L_φ Λ) φ + Λ α
    lengths = [robot.lengths(dq.multiply(pose, dq.exp(s * twist + 0.5 * s * s * accel)))
               for s in (-h, 0.0, h)]
    second = (lengths[0] - 2 * lengths[1] + lengths[2]) / h ** 2
    np.testing.assert_allclose(dyn.length_accelerations(robot, pose, twist, accel), second,
                               rtol=1e-5, atol=1e-6)
    # A smaller step for the first derivative: its truncation error h² ℓ‴ / 6 reached 2e-8
    # at h = 1e-4 (seed 116747), against a roundoff ε ℓ / h ~ 3e-11 at 1e-5.
    k = 1e-5
    ends = [robot.lengths(dq.multiply(pose, dq.exp(s * twist + 0.5 * s * s * accel)))
            for s in (-k, k)]
    first = (ends[1] - ends[0]) / (2 * k)
    np.testing.assert_allclose(robot.jacobian(pose) @ twist, first, rtol=1e-6, atol=1e-8)


def test_length_acceleration_bias_is_the_second_lie_derivative():
    rng = np.random.default_rng(11)
    robot = cogiro()
    poses = np.stack([random_pose(rng) for _ in range(4)])
    twists = rng.normal(size=(4, 6))
    bias = dyn.length_accelerations(robot, poses, twists)
    hessians = robot.length_hessians(poses)
    np.testing.assert_allclose(bias, np.einsum('si,snij,sj->sn', twists, hessians, twists),
                               rtol=1e-10, atol=1e-10)


# -- Theorem 4 with numerical Lie derivatives (central differences along η exp(±sθ)) ------


@pytest.mark.parametrize('with_actuators', [False, True])
def test_bias_wrench_matches_theorem_4(with_actuators):
    rng = np.random.default_rng(5 + with_actuators)
    actuator = None
    if with_actuators:
        factor = rng.normal(size=(8, 8))
        actuator = factor @ factor.T * 0.5 + 2.0 * np.eye(8)
    model = cogiro_model(actuator_inertia=actuator)
    for _ in range(3):
        pose = random_pose(rng)
        phi = rng.normal(size=6) * 0.7

        def mass_times_phi(eta):
            return dyn.effective_mass(model, eta) @ phi

        def energy(eta):
            return phi @ dyn.effective_mass(model, eta) @ phi

        def potential(eta):
            return dyn.potential_energy(model, eta)

        mass = dyn.effective_mass(model, pose)
        mu1 = (lie.directional(mass_times_phi, pose, phi) - 0.5 * lie.full_numeric(energy, pose)
               + lie.full_numeric(potential, pose))
        mu2 = 2.0 * dq.ltimes(mass @ phi, phi)
        # eq. (121) as the definition of μ2, independent of the ⋉ implementation
        mu2_by_121 = np.array([2.0 * phi @ mass @ dq.cross(psi, phi) for psi in np.eye(6)])
        np.testing.assert_allclose(mu2, mu2_by_121, rtol=1e-12, atol=1e-9)
        expected = mu1 + mu2
        np.testing.assert_allclose(dyn.bias_wrench(model, pose, phi), expected,
                                   rtol=1e-6, atol=1e-6 * np.abs(expected).max())


# -- actuators: eq. (91), (92) --------------------------------------------------------------------


def test_actuator_part_of_the_wrench_is_the_wrench_of_the_no_load_forces():
    rng = np.random.default_rng(2)
    actuator = np.diag(rng.uniform(0.5, 3.0, 8))
    with_actuators = cogiro_model(actuator_inertia=np.diag(actuator))
    without = cogiro_model()
    pose = random_pose(rng)
    phi, alpha = rng.normal(size=(2, 6))
    f0 = dyn.no_load_forces(with_actuators, pose, phi, alpha)
    ell_ddot = dyn.length_accelerations(with_actuators.robot, pose, phi, alpha)
    np.testing.assert_allclose(f0, actuator @ ell_ddot, rtol=1e-13)
    gap = (dyn.inverse_dynamics(with_actuators, pose, phi, alpha)
           - dyn.inverse_dynamics(without, pose, phi, alpha))
    np.testing.assert_allclose(gap, with_actuators.robot.jacobian(pose).T @ f0, rtol=1e-10,
                               atol=1e-10)
    np.testing.assert_array_equal(dyn.no_load_forces(without, pose, phi, alpha), 0.0)


# -- forward dynamics and integration -------------------------------------------------------------


def test_forward_dynamics_inverts_inverse_dynamics_in_batches():
    rng = np.random.default_rng(4)
    model = cogiro_model(actuator_inertia=np.full(8, 1.5))
    poses = np.stack([random_pose(rng) for _ in range(6)]).reshape(2, 3, 8)
    phi, alpha = rng.normal(size=(2, 2, 3, 6))
    tau = dyn.inverse_dynamics(model, poses, phi, alpha)
    assert tau.shape == (2, 3, 6)
    np.testing.assert_allclose(dyn.forward_dynamics(model, poses, phi, tau), alpha, rtol=1e-9,
                               atol=1e-9)
    single = dyn.inverse_dynamics(model, poses[1, 2], phi[1, 2], alpha[1, 2])
    np.testing.assert_allclose(tau[1, 2], single, rtol=1e-13)


def simulate(model, pose, twist, wrench, dt, steps):
    """Return the poses and twists of ``steps`` RKMK4 steps (steps + 1 states)."""
    poses, twists = [pose], [twist]
    for _ in range(steps):
        pose, twist = dyn.integrate(model, pose, twist, wrench, dt)
        poses.append(pose)
        twists.append(twist)
    return np.array(poses), np.array(twists)


def no_wrench(pose, twist):
    """Return a zero wrench."""
    return np.zeros(6)


def test_free_body_conserves_energy_and_momenta():
    model = dyn.PlatformModel(mass=4.0, inertia=np.diag([1.0, 2.0, 2.7]), com=[0.2, -0.1, 0.3],
                              gravity=(0.0, 0.0, 0.0))
    # tumbling close to the unstable middle axis, with a drift
    twist = dq.twist_from_velocities(np.array([0.3, 3.0, 0.3]), np.array([0.4, -0.2, 0.1]))
    poses, twists = simulate(model, dq.IDENTITY, twist, no_wrench, 2e-3, 1000)
    energy = dyn.kinetic_energy(model, poses, twists)
    assert np.ptp(energy) / energy[0] < 1e-8
    np.testing.assert_allclose(dq.norm(poses), np.broadcast_to([1.0, 0.0], (1001, 2)),
                               atol=1e-12)
    # world-frame linear momentum m R (v + w × r0) and angular momentum about the world
    # origin h × m ḣ + R I_c w are constants of a free motion
    rot = dq.rotation_matrix_from_quaternion(dq.rotation(poses))
    w, v = dq.velocities_from_twist(twists)
    com_velocity = np.einsum('sij,sj->si', rot, v + np.cross(w, model.com))
    momentum = model.mass * com_velocity
    centre = dq.transform_points(poses, model.com)
    angular = (np.cross(centre, momentum)
               + np.einsum('sij,jk,sk->si', rot, model.inertia, w))
    np.testing.assert_allclose(momentum, np.broadcast_to(momentum[0], momentum.shape),
                               atol=1e-9)
    np.testing.assert_allclose(angular, np.broadcast_to(angular[0], angular.shape), atol=1e-8)
    assert np.ptp(w[:, 1]) > 0.2  # it does tumble: the body rate is far from constant


def test_energy_balance_along_a_driven_motion_with_actuators():
    """d/dt(e + v) = τ·φ (eq. 36): the change of energy equals the work of the wrench."""
    rng = np.random.default_rng(12)
    model = cogiro_model(actuator_inertia=np.diag(rng.uniform(0.5, 2.0, 8)))
    world_force = np.array([30.0, -20.0, 900.0])
    point = np.array([0.2, 0.1, 0.4])

    def wrench(pose, twist):
        # a force fixed in the world applied at ``point`` plus a twist-dependent damping
        force = dq.to_matrix(pose)[:3, :3].T @ world_force
        tau = np.r_[2.0 * np.cross(point, force), 2.0 * force]
        return tau - 40.0 * twist

    pose = random_pose(rng)
    twist = rng.normal(size=6) * 0.3
    dt, steps = 2e-3, 500
    poses, twists = simulate(model, pose, twist, wrench, dt, steps)
    total = dyn.kinetic_energy(model, poses, twists) + dyn.potential_energy(model, poses)
    power = np.array([wrench(p, t) @ t for p, t in zip(poses, twists)])
    # Simpson's rule over pairs of steps
    work = np.cumsum(np.r_[0.0, dt / 3 * (power[0:-1:2] + 4 * power[1::2] + power[2::2])])
    change = total[::2] - total[0]
    assert np.ptp(total) > 10.0  # the energy does change a lot
    np.testing.assert_allclose(change, work, atol=1e-6 * np.abs(total).max())


def test_elastic_cable_pendulum_conserves_energy():
    """The CoGiRo platform on elastic cables swings under gravity with constant energy."""
    model = cogiro_model()
    robot = model.robot
    rest = dq.from_quaternion_translation(dq.IDENTITY[:4], np.array([0.0, 0.0, 2.0]))
    stiffness = 5.0e3
    # natural lengths that make ``rest`` an equilibrium: least-norm tensions against gravity
    weight = dyn.inverse_dynamics(model, rest, np.zeros(6), np.zeros(6))
    hold = np.linalg.lstsq(-robot.jacobian(rest).T, weight, rcond=None)[0]
    assert hold.min() > 100.0
    natural = robot.lengths(rest) - hold / stiffness

    def tensions(pose):
        return stiffness * (robot.lengths(pose) - natural)

    def wrench(pose, twist):
        return -robot.jacobian(pose).T @ tensions(pose)

    def total(pose, twist):
        stretch = robot.lengths(pose) - natural
        return (dyn.kinetic_energy(model, pose, twist) + dyn.potential_energy(model, pose)
                + 0.5 * stiffness * stretch @ stretch)

    start = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.004, -0.003, 0.006),
                                           np.array([0.012, -0.008, 2.01]))
    poses, twists = simulate(model, start, np.zeros(6), wrench, 2e-3, 750)
    energies = np.array([total(p, t) for p, t in zip(poses, twists)])
    stretches = np.array([robot.lengths(p) - natural for p in poses])
    assert stretches.min() > 0.0  # the cables stay taut, so the springs are smooth
    kinetic = dyn.kinetic_energy(model, poses, twists)
    assert kinetic.max() > 0.5  # it really swings
    assert np.ptp(energies) < 1e-6 * kinetic.max()


def test_simulator_holds_the_platform_with_static_tensions():
    from cdpr_dq.motion.feedforward import feedforward_tensions
    model = cogiro_model()
    pose = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.02, 0.0, 0.1),
                                          np.array([1.0, -0.5, 2.5]))
    tensions, feasible = feedforward_tensions(model, pose)
    assert feasible
    sim = dyn.Simulator(model, pose)
    for _ in range(50):
        sim.step(tensions, 0.01)
    assert sim.time == pytest.approx(0.5)
    np.testing.assert_allclose(sim.pose, pose, atol=1e-9)
    np.testing.assert_allclose(sim.twist, 0.0, atol=1e-9)
    # 1 % less tension everywhere: the platform sinks
    sim.step(0.99 * tensions, 0.5, substeps=50)
    assert dq.translation(sim.pose)[2] < 2.5 - 1e-3


# -- validation ----------------------------------------------------------------------------------


@pytest.mark.parametrize('kwargs, message', [
    (dict(mass=-1.0), 'mass'),
    (dict(inertia=np.diag([1.0, 1.0, -1.0])), 'positive definite'),
    (dict(inertia=[[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), 'symmetric'),
    (dict(inertia=np.eye(2)), 'shape'),
    (dict(com=[0.0, np.nan, 0.0]), 'finite'),
    (dict(actuator_inertia=np.ones(8)), 'needs the robot'),
])
def test_bad_mass_properties_are_named(kwargs, message):
    arguments = dict(mass=1.0, inertia=np.eye(3))
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        dyn.PlatformModel(**arguments)


def test_actuator_inertia_shape_is_checked():
    with pytest.raises(ValueError, match='actuator inertia'):
        cogiro_model(actuator_inertia=np.ones(7))
    assert cogiro_model(actuator_inertia=np.ones(8)).actuator_inertia.shape == (8, 8)


def test_model_from_robot_without_dynamics_fields_says_what_is_missing():
    with pytest.raises(ValueError, match='platform_mass'):
        dyn.PlatformModel.from_robot(cogiro())


# -- robot parameter files: the dynamics fields ---------------------------------------------------


def test_shipped_cogiro_file_has_the_published_mass_properties(config_dir):
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    model = dyn.PlatformModel.from_robot(robot)
    assert model.mass == COGIRO_MASS
    np.testing.assert_array_equal(model.inertia, COGIRO_INERTIA)
    np.testing.assert_array_equal(model.com, COGIRO_COM)
    np.testing.assert_array_equal(model.gravity, [0.0, 0.0, -9.81])
    assert (robot.min_tension, robot.max_tension) == (100.0, 5000.0)
    assert model.actuator_inertia is None


def test_shipped_lab_frame_file_loads_with_actuators(config_dir):
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    model = dyn.PlatformModel.from_robot(robot)
    assert model.actuator_inertia.shape == (8, 8)
    assert robot.min_tension < robot.max_tension
    again = CableRobot.from_parameters(robot.to_parameters())
    np.testing.assert_array_equal(again.actuator_inertia, robot.actuator_inertia)
    smaller = robot.subset(np.arange(8) != 2)
    np.testing.assert_array_equal(smaller.actuator_inertia,
                                  np.delete(np.delete(robot.actuator_inertia, 2, 0), 2, 1))


def base_parameters():
    """Return the parameters of a valid 8-cable robot without dynamics fields."""
    robot = cogiro()
    return {'cable_names': list(robot.cable_names),
            'frame_anchors': robot.frame_anchors.ravel().tolist(),
            'platform_anchors': robot.platform_anchors.ravel().tolist()}


@pytest.mark.parametrize('extra, key', [
    ({'platform_mass': -3.0, 'platform_inertia': [1, 0, 0, 0, 1, 0, 0, 0, 1]}, 'platform_mass'),
    ({'platform_mass': 3.0}, 'platform_inertia'),
    ({'platform_inertia': [1, 0, 0, 0, 1, 0, 0, 0, 1]}, 'platform_mass'),
    ({'platform_mass': 3.0, 'platform_inertia': [1, 2, 0, 0, 1, 0, 0, 0, 1]}, 'platform_inertia'),
    ({'platform_mass': 3.0, 'platform_inertia': [1, 0, 0, 0, 1, 0, 0, 0, -1]},
     'platform_inertia'),
    ({'platform_mass': 3.0, 'platform_inertia': [1, 0, 0]}, 'platform_inertia'),
    ({'platform_com': [0.0, 1.0]}, 'platform_com'),
    ({'actuator_inertia': [1.0] * 7}, 'actuator_inertia'),
    ({'actuator_inertia': [-1.0] * 8}, 'actuator_inertia'),
    ({'gravity': [0.0, 0.0, 'down']}, 'gravity'),
    ({'min_tension': -1.0}, 'min_tension'),
    ({'max_tension': 0.0}, 'max_tension'),
    ({'min_tension': 100.0, 'max_tension': 50.0}, 'max_tension'),
])
def test_bad_dynamics_fields_name_their_key(extra, key):
    from cdpr_dq.model.robot import RobotConfigError
    with pytest.raises(RobotConfigError, match=f'^{key}:'):
        CableRobot.from_parameters({**base_parameters(), **extra})


def test_actuator_inertia_accepts_a_full_matrix():
    matrix = np.eye(8) * 2.0
    matrix[0, 1] = matrix[1, 0] = 0.5
    robot = CableRobot.from_parameters({**base_parameters(),
                                        'actuator_inertia': matrix.ravel().tolist()})
    np.testing.assert_array_equal(robot.actuator_inertia, matrix)


def test_printed_eq90_drops_the_centre_of_mass_terms_of_eq86():
    """Eq. (90) as printed omits 2m r0 × (ẇ × r0) and 2εm ẇ × r0, which eq. (86) contains."""
    rng = np.random.default_rng(21)
    mass, inertia, com = 2.0, random_inertia(rng), np.array([0.2, 0.4, -0.1])
    model = dyn.PlatformModel(mass=mass, inertia=inertia, com=com)
    dw, dv = rng.normal(size=(2, 3))
    alpha = dq.twist_from_velocities(dw, dv)
    m_alpha = dyn.effective_mass(model, dq.IDENTITY) @ alpha
    printed = np.r_[2 * inertia @ dw + 2 * mass * np.cross(com, dv), 2 * mass * dv]
    missing = np.r_[2 * mass * np.cross(com, np.cross(dw, com)), 2 * mass * np.cross(dw, com)]
    np.testing.assert_allclose(m_alpha, printed + missing, rtol=1e-12, atol=1e-12)
    assert np.abs(missing).max() > 0.1
