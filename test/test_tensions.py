"""
Tests of cdpr_dq.motion.tensions: minimum-norm tension distribution and feed-forward tensions.

Independent checks: a static force and moment balance written from the anchor geometry, the
Karush–Kuhn–Tucker conditions of the quadratic programme (sufficient for optimality of a convex
problem), Dykstra's alternating projections as a second solver, and physical impossibilities
(a suspended robot cannot pull its platform down) for infeasibility.
"""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.motion import dynamics as dyn
from cdpr_dq.motion import control, feedforward
from cdpr_dq.motion import tensions as ten
from cdpr_dq.model.robot import CableRobot
from test_dynamics import cogiro_model, random_pose


def _wrench(jacobian, tensions):
    """−Λᵀt (eq. 68-69 with f = −t), written out here as the tests' own construction."""
    return -np.einsum('...nj,...n->...j', np.asarray(jacobian), np.asarray(tensions))


def lab_frame(n=8) -> CableRobot:
    """Return a fully constrained robot: n cables alternating between top and bottom corners."""
    angles = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    frame = np.stack([2.0 * np.cos(angles), 2.0 * np.sin(angles),
                      np.where(np.arange(n) % 2 == 0, 3.0, 0.0)], axis=-1)
    platform = np.stack([0.3 * np.cos(angles + 0.7), 0.3 * np.sin(angles + 0.7),
                         np.where(np.arange(n) % 2 == 0, 0.1, -0.1)], axis=-1)
    return CableRobot(cable_names=tuple(f'c{i}' for i in range(n)), frame_anchors=frame,
                      platform_anchors=platform)


DYKSTRA_BALANCE = 1e-10
"""Dykstra stops once its iterate (inside the bounds) balances the wrench this well, N and N·m."""


def dykstra(jacobian, wrench, low, high, iterations=200_000):
    """
    Return the projection of 0 onto {t : −Λᵀ t = τ} ∩ [low, high] by Dykstra's algorithm.

    Iterated until the iterate balances the wrench within ``DYKSTRA_BALANCE`` or for
    ``iterations``: it converges only asymptotically (10 000 iterations once left 1.2e-6 N of
    imbalance, and a norm 1.1e-6 below the true minimum's), so a caller comparing with it checks
    its balance first.
    """
    a = -jacobian.T
    pinv = np.linalg.pinv(a)
    t = np.zeros(jacobian.shape[0])
    p = np.zeros_like(t)
    q = np.zeros_like(t)
    for k in range(iterations):
        y = t + p - pinv @ (a @ (t + p) - wrench)
        p = t + p - y
        t = np.clip(y + q, low, high)
        q = y + q - t
        if k % 100 == 99 and np.abs(a @ t - wrench).max() <= DYKSTRA_BALANCE:
            break
    return t


def kkt_residual(jacobian, wrench, tensions, low, high, tol):
    """
    Return the largest violation of the KKT conditions of min ½|t|², −Λᵀt = τ, bounds.

    Stationarity: t = Λν + μ_low − μ_high with μ ≥ 0 only on active bounds; the multipliers are
    found by least squares and any negative one counts as a violation.
    """
    at_low = tensions <= low + tol
    at_high = tensions >= high - tol
    columns = [jacobian] + [np.eye(len(tensions))[:, at_low], -np.eye(len(tensions))[:, at_high]]
    basis = np.hstack(columns)
    coefficients = np.linalg.lstsq(basis, tensions, rcond=None)[0]
    stationarity = np.abs(basis @ coefficients - tensions).max()
    multipliers = coefficients[6:]
    sign = -min(0.0, multipliers.min()) if multipliers.size else 0.0
    balance = np.abs(-jacobian.T @ tensions - wrench).max()
    bounds = max(0.0, (low - tensions).max(), (tensions - high).max())
    return max(stationarity, sign, balance, bounds)


def world_balance(robot, pose, tensions, mass, com, gravity):
    """Return the net force and moment about the centre of mass (world frame) at rest."""
    rot = dq.to_matrix(pose)[:3, :3]
    trans = dq.translation(pose)
    attach = trans + robot.platform_anchors @ rot.T
    pull = robot.frame_anchors - attach
    pull /= np.linalg.norm(pull, axis=1, keepdims=True)
    forces = tensions[:, None] * pull
    centre = trans + rot @ com
    net_force = forces.sum(axis=0) + mass * np.asarray(gravity)
    net_moment = np.cross(attach - centre, forces).sum(axis=0)
    return net_force, net_moment


# -- sign convention ---------------------------------------------------------------------------


def test_static_tensions_balance_gravity_with_cables_pulling():
    model = cogiro_model()
    pose = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.05, -0.02, 0.3),
                                          np.array([1.5, -1.0, 2.5]))
    tensions, feasible = feedforward.feedforward_tensions(model, pose)
    assert feasible
    assert np.all(tensions >= 0.0)
    force, moment = world_balance(model.robot, pose, tensions, model.mass, model.com,
                                  model.gravity)
    np.testing.assert_allclose(force, 0.0, atol=1e-9)
    np.testing.assert_allclose(moment, 0.0, atol=1e-9)
    np.testing.assert_allclose(_wrench(model.robot.jacobian(pose), tensions),
                               model.robot.wrench(pose, tensions), rtol=1e-14)


# -- distribution: balance, bounds, optimality ----------------------------------------------------


@settings(max_examples=25)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.sampled_from([6, 7, 8, 9, 10]))
@example(seed=91320606, n=7)  # Dykstra's reference after 10 000 iterations beat the optimum
def test_distribution_is_balanced_bounded_and_optimal(seed, n):
    rng = np.random.default_rng(seed)
    robot = lab_frame(n)
    pose = random_pose(rng, centre=(0.0, 0.0, 1.5), spread=0.3, angle=0.3)
    jac = robot.jacobian(pose)
    low, high = 10.0, rng.uniform(200.0, 2000.0)
    # a wrench made by admissible tensions, so a feasible distribution exists
    wrench = _wrench(jac, rng.uniform(low, high, n))
    result = ten.distribute(jac, wrench, low, high)
    assert result.feasible
    t = result.tensions
    np.testing.assert_allclose(_wrench(jac, t), wrench, atol=1e-9)
    assert result.residual <= 1e-9
    assert np.all(t >= low - 1e-9) and np.all(t <= high + 1e-9)
    assert kkt_residual(jac, wrench, t, low, high, 1e-7) < 1e-6
    reference = dykstra(jac, wrench, low, high)
    assert np.abs(_wrench(jac, reference) - wrench).max() <= DYKSTRA_BALANCE
    assert np.linalg.norm(t) <= np.linalg.norm(reference) + 1e-6
    np.testing.assert_allclose(t, reference, atol=1e-3)


def test_active_bounds_are_used_when_the_least_norm_solution_is_outside():
    model = cogiro_model()
    pose = dq.from_quaternion_translation(dq.IDENTITY[:4], np.array([3.0, 2.0, 1.5]))
    jac = model.robot.jacobian(pose)
    wrench = dyn.inverse_dynamics(model, pose, np.zeros(6), np.zeros(6))
    free = np.linalg.lstsq(-jac.T, wrench, rcond=None)[0]
    low = np.sort(free)[1] + 1.0  # two cables of the free solution are too slack
    result = ten.distribute(jac, wrench, low, 1e4)
    assert result.feasible
    assert np.sum(np.isclose(result.tensions, low, atol=1e-9)) == 2
    assert kkt_residual(jac, wrench, result.tensions, low, 1e4, 1e-7) < 1e-6
    np.testing.assert_allclose(result.tensions, dykstra(jac, wrench, low, 1e4), atol=1e-3)
    # three too slack is more than two degrees of redundancy can fix here: Dykstra's iterates
    # stay away from the affine set, and the sample is reported infeasible
    low = np.sort(free)[2] + 1.0
    assert not ten.distribute(jac, wrench, low, 1e4).feasible
    assert np.abs(_wrench(jac, dykstra(jac, wrench, low, 1e4, 10_000)) - wrench).max() > 1.0


def test_batches_match_single_samples_and_keep_their_shape():
    rng = np.random.default_rng(1)
    robot = lab_frame(8)
    poses = np.stack([random_pose(rng, centre=(0, 0, 1.5), spread=0.3, angle=0.3)
                      for _ in range(12)]).reshape(3, 4, 8)
    jac = robot.jacobian(poses)
    wrench = _wrench(jac, rng.uniform(5.0, 400.0, (3, 4, 8)))
    low = np.full(8, 20.0)
    high = np.linspace(300.0, 600.0, 8)
    batch = ten.distribute(jac, wrench, low, high)
    assert batch.tensions.shape == (3, 4, 8) and batch.feasible.shape == (3, 4)
    for index in np.ndindex(3, 4):
        single = ten.distribute(jac[index], wrench[index], low, high)
        assert single.feasible == batch.feasible[index]
        np.testing.assert_allclose(single.tensions, batch.tensions[index], rtol=1e-9, atol=1e-9)


def test_infinite_upper_bound_is_allowed():
    robot = lab_frame(8)
    jac = robot.jacobian(dq.from_translation([0.0, 0.0, 1.5]))
    wrench = _wrench(jac, np.linspace(100.0, 900.0, 8))
    result = ten.distribute(jac, wrench, 50.0, np.inf)
    assert result.feasible
    assert kkt_residual(jac, wrench, result.tensions, 50.0, np.inf, 1e-7) < 1e-6


# -- infeasibility -------------------------------------------------------------------------------


def test_suspended_robot_cannot_pull_the_platform_down():
    model = cogiro_model()
    pose = dq.from_translation([0.0, 0.0, 2.0])
    jac = model.robot.jacobian(pose)
    # every anchor is above every attachment point, so every cable pulls up: a downward force
    # is impossible whatever the tensions (world z = platform z at this pose)
    assert np.all(model.robot.frame_anchors[:, 2] > 2.0 + model.robot.platform_anchors[:, 2])
    down = dq.wrench_from_torque_force(np.zeros(3), np.array([0.0, 0.0, -10.0]))
    assert not ten.distribute(jac, down, 0.0, 5000.0).feasible
    up = dq.wrench_from_torque_force(np.zeros(3), np.array([0.0, 0.0, 10.0]))
    # ... but a small upward force is possible with slack minimum tensions
    assert ten.distribute(jac, up, 0.0, 5000.0).feasible


def test_overload_beyond_the_maximum_tension_is_reported():
    model = cogiro_model()
    heavy = dyn.PlatformModel(mass=100.0 * model.mass, inertia=model.inertia, com=model.com,
                              robot=model.robot)
    poses = np.stack([dq.from_translation([0.0, 0.0, 2.0]),
                      dq.from_translation([1.0, 0.5, 2.0])])
    wrench = dyn.inverse_dynamics(heavy, poses, np.zeros(6), np.zeros(6))
    result = ten.distribute(model.robot.jacobian(poses), wrench, 100.0, 5000.0)
    # 8 cables of 5000 N lift at most 40 kN < 89 kN of weight
    np.testing.assert_array_equal(result.feasible, [False, False])
    assert np.all(result.tensions >= 100.0) and np.all(result.tensions <= 5000.0)
    light = ten.distribute(model.robot.jacobian(poses),
                           dyn.inverse_dynamics(model, poses, np.zeros(6), np.zeros(6)),
                           100.0, 5000.0)
    np.testing.assert_array_equal(light.feasible, [True, True])


@pytest.mark.parametrize('low, high, message', [
    (10.0, 5.0, 'min_tension <= max_tension'),
    (-np.inf, 5.0, 'finite'),
    (np.nan, 5.0, 'min_tension'),
])
def test_bad_bounds_are_named(low, high, message):
    jac = lab_frame(8).jacobian(dq.from_translation([0.0, 0.0, 1.5]))
    with pytest.raises(ValueError, match=message):
        ten.distribute(jac, np.zeros(6), low, high)


def test_too_few_cables_is_an_error():
    with pytest.raises(ValueError, match='n >= 6'):
        ten.distribute(np.zeros((5, 6)), np.zeros(6))


# -- feed-forward along a motion, length controller ----------------------------------------------


def test_feedforward_tensions_along_a_motion_produce_the_motion():
    rng = np.random.default_rng(8)
    model = cogiro_model()
    poses = np.stack([random_pose(rng, centre=(0.0, 0.0, 2.5), spread=1.0, angle=0.1)
                      for _ in range(20)])
    twists, accelerations = rng.normal(size=(2, 20, 6)) * 0.3
    tensions, feasible = feedforward.feedforward_tensions(model, poses, twists, accelerations)
    assert feasible.all()
    wrench = _wrench(model.robot.jacobian(poses), tensions)
    np.testing.assert_allclose(dyn.forward_dynamics(model, poses, twists, wrench),
                               accelerations, atol=1e-9)


def test_length_controller_pulls_harder_on_cables_that_are_too_long():
    model = cogiro_model()
    robot = model.robot
    pose = dq.from_translation([0.0, 0.0, 2.0])
    lengths = robot.lengths(pose)
    static = control.length_control_tensions(model, pose, np.zeros(6), lengths)
    target = lengths.copy()
    target[0] -= 0.01  # cable 0 should be 1 cm shorter
    command = control.length_control_tensions(model, pose, np.zeros(6), target, stiffness=2e4)
    assert command[0] == pytest.approx(static[0] + 200.0)
    np.testing.assert_allclose(np.delete(command, 0), np.delete(static, 0))


def test_length_controller_brings_the_simulated_platform_to_its_set_point():
    model = cogiro_model()
    robot = model.robot
    start = dq.from_translation([0.0, 0.0, 2.0])
    goal = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.0, 0.0, 0.05),
                                          np.array([0.1, -0.05, 2.05]))
    sim = dyn.Simulator(model, start)
    target = robot.lengths(goal)
    for _ in range(300):
        command = control.length_control_tensions(model, sim.pose, sim.twist, target)
        sim.step(command, 0.01, substeps=2)
    assert np.abs(robot.lengths(sim.pose) - target).max() < 5e-3
    assert np.abs(sim.twist).max() < 1e-2


# -- along a planned trajectory ---------------------------------------------------------------


def planned(duration):
    """Return a CoGiRo trajectory over 1.5 m with a yaw of 0.3 rad taking ``duration`` s."""
    from cdpr_dq.motion.trajectory import Trajectory
    from cdpr_dq.motion.waypoints import make_waypoints
    quaternions = [dq.quaternion_from_rpy(0.0, 0.0, yaw) for yaw in (0.0, 0.15, 0.3)]
    positions = [[0.0, 0.0, 2.0], [0.75, 0.2, 2.3], [1.5, 0.0, 2.0]]
    return Trajectory(make_waypoints([0.0, duration / 2, duration], quaternions, positions))


def test_check_feasible_accepts_slow_motions_and_names_the_time_of_fast_ones():
    model = cogiro_model()
    robot = model.robot
    slow = CableRobot.from_parameters({**robot.to_parameters(), 'platform_mass': model.mass,
                                       'platform_inertia': model.inertia.ravel().tolist(),
                                       'platform_com': model.com.tolist(),
                                       'min_tension': 100.0, 'max_tension': 5000.0})
    feedforward.check_feasible(slow, planned(10.0), samples=201)
    # 1.5 m in 0.3 s needs accelerations beyond what 5000 N per cable can give
    with pytest.raises(feedforward.TensionError, match=r'within \[100, 5000\] N .* at t = \d'):
        feedforward.check_feasible(slow, planned(0.3), samples=201)
    from cdpr_dq.motion.trajectory import TrajectoryError
    assert issubclass(feedforward.TensionError, TrajectoryError)
    sample = planned(10.0).sample(np.linspace(0.0, 10.0, 51))
    tensions, feasible = feedforward.feedforward_tensions(slow, *sample)
    assert feasible.all() and tensions.shape == (51, 8)
    assert tensions.min() >= 100.0 - 1e-9 and tensions.max() <= 5000.0 + 1e-9


def test_bench_dynamics_runs_and_agrees_with_its_baseline():
    import argparse
    from cdpr_dq.bench import dynamics as bench
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    results = bench.run(parser.parse_args(['--samples', '50', '--calls', '5', '--repeat', '1',
                                           '--baseline-samples', '5']))
    case = results['cases']['robot bounds']
    assert case['feasible_fraction'] == 1.0 and case['max_residual_feasible'] < 1e-9
    assert set(results['targets']) == {'single us per sample', 'batched samples/s'}
    baseline = results['baseline']
    if 'skipped' not in baseline:
        # the weighted bounded least squares of scipy lands on the same tensions
        assert baseline['max_tension_difference_N'] < 1e-3


def test_dynamic_follower_drives_the_simulated_robot_to_its_set_point(config_dir):
    from cdpr_dq.motion.simulation import SimulatedRobot
    for name in ('cogiro', 'lab_frame'):
        robot = CableRobot.from_yaml(config_dir / f'{name}.yaml')
        model = dyn.PlatformModel.from_robot(robot)
        start = dq.from_translation(0.5 * (robot.workspace_min + robot.workspace_max))
        goal = dq.multiply(start, dq.from_quaternion_translation(
            dq.quaternion_from_rpy(0.02, 0.0, 0.05), np.array([0.05, -0.03, 0.04])))
        follower = control.DynamicFollower(model)
        simulated = SimulatedRobot(robot, start, follower)
        simulated.set_setpoint(goal)
        for _ in range(60):
            simulated.step(0.02)
        assert np.abs(robot.lengths(simulated.pose) - robot.lengths(goal)).max() < 2e-3, name
        assert np.abs(simulated.twist).max() < 2e-2, name
        lengths, rates, tensions = simulated.measure()
        # The winch rates of the full cable model (CoGiRo: scaled, stretched by the tensions).
        np.testing.assert_array_equal(tensions, follower.tensions)
        np.testing.assert_allclose(rates, robot.winch_rates(simulated.pose, simulated.twist,
                                                            tensions))
        if name == 'lab_frame':
            np.testing.assert_allclose(rates, robot.jacobian(simulated.pose) @ simulated.twist)
        low, high = ten.tension_bounds(robot)
        assert np.all(follower.tensions >= low) and np.all(follower.tensions <= high)


def test_dynamic_follower_rejects_bad_gains():
    with pytest.raises(ValueError, match='bandwidth'):
        control.DynamicFollower(cogiro_model(), bandwidth=0.0)


@pytest.mark.parametrize('smooth', [True, False])
def test_batches_with_active_bounds_match_single_samples(smooth):
    """Large batches reuse active sets between neighbouring samples; the result must not change."""
    rng = np.random.default_rng(31 + smooth)
    robot = lab_frame(8)
    count = 70
    low, high = 140.0, 400.0
    if smooth:
        s = np.linspace(0.0, 1.0, count)[:, None]
        translations = np.array([0.0, 0.0, 1.5]) + 0.3 * np.hstack(
            [np.sin(3 * s), np.cos(2 * s) - 1, 0.5 * s])
        poses = dq.from_quaternion_translation(
            dq.quaternion_from_rpy(0.2 * s[:, 0], -0.1 * s[:, 0], 0.4 * s[:, 0]), translations)
        made_by = 250.0 + 100.0 * np.sin(5.0 * s + np.arange(8))
    else:
        poses = np.stack([random_pose(rng, centre=(0, 0, 1.5), spread=0.3, angle=0.3)
                          for _ in range(count)])
        made_by = rng.uniform(low, high, (count, 8))
    jac = robot.jacobian(poses)
    wrench = _wrench(jac, made_by)
    # some wrenches no tensions within the bounds can make, to mix in infeasible samples
    wrench[::9] *= 50.0
    batch = ten.distribute(jac, wrench, low, high)
    assert 0 < (~batch.feasible).sum() < count // 4
    assert np.any(np.isclose(batch.tensions[batch.feasible], low))
    for k in range(count):
        single = ten.distribute(jac[k], wrench[k], low, high)
        assert single.feasible == batch.feasible[k]
        np.testing.assert_allclose(batch.tensions[k], single.tensions, atol=1e-9)
        if batch.feasible[k]:
            assert kkt_residual(jac[k], wrench[k], batch.tensions[k], low, high, 1e-7) < 1e-6


def test_feedforward_runner_rejects_infeasible_trajectories_and_gives_tensions():
    from cdpr_dq.motion.trajectory import TrajectoryError
    from cdpr_dq.motion.waypoints import make_waypoints
    model = cogiro_model()
    robot = CableRobot.from_parameters({**model.robot.to_parameters(),
                                        'platform_mass': model.mass,
                                        'platform_inertia': model.inertia.ravel().tolist(),
                                        'platform_com': model.com.tolist(),
                                        'min_tension': 100.0, 'max_tension': 5000.0})
    runner = feedforward.FeedforwardRunner(robot, check_samples=101)
    quaternions = [dq.quaternion_from_rpy(0.0, 0.0, yaw) for yaw in (0.0, 0.15, 0.3)]
    positions = [[0.0, 0.0, 2.0], [0.75, 0.2, 2.3], [1.5, 0.0, 2.0]]
    slow = make_waypoints([0.0, 5.0, 10.0], quaternions, positions)
    fast = make_waypoints([0.0, 0.15, 0.3], quaternions, positions)
    trajectory = runner.run(slow, origin=0.0, now=0.0)
    with pytest.raises(TrajectoryError, match='tensions'):
        runner.run(fast, origin=1.0, now=1.0)
    assert runner.trajectory is trajectory  # the running one goes on
    setpoint = runner.setpoint(2.5)
    tensions = runner.tensions(setpoint)
    expected, feasible = feedforward.feedforward_tensions(robot, *setpoint)
    assert feasible
    np.testing.assert_array_equal(tensions, expected)
    wrench = dyn.inverse_dynamics(dyn.PlatformModel.from_robot(robot), *setpoint)
    np.testing.assert_allclose(_wrench(robot.jacobian(setpoint.pose), tensions), wrench,
                               atol=1e-9)


@settings(max_examples=10)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.sampled_from([7, 9, 10]))
def test_batch_enumeration_and_single_active_set_method_agree(seed, n):
    """The batch solver (enumeration) and the single-sample one (dual active set) agree."""
    rng = np.random.default_rng(seed)
    robot = lab_frame(n)
    count = 24
    poses = np.stack([random_pose(rng, centre=(0, 0, 1.5), spread=0.3, angle=0.3)
                      for _ in range(count)])
    jac = robot.jacobian(poses)
    low, high = 45.0, 300.0
    # wrenches of tensions partly outside the bounds: most samples need the search, some have
    # no solution; the first half come from tensions within the bounds, so are feasible
    drawn = rng.uniform(0.0, 380.0, (count, n))
    drawn[:count // 2] = rng.uniform(low, high, (count // 2, n))
    wrench = _wrench(jac, drawn)
    batch = ten.distribute(jac, wrench, low, high)
    assert batch.feasible[:count // 2].all()
    for k in range(count):
        single = ten.distribute(jac[k], wrench[k], low, high)
        assert single.feasible == batch.feasible[k]
        if single.feasible:
            np.testing.assert_allclose(batch.tensions[k], single.tensions, atol=1e-8)


def test_with_actuator_inertia_cables_move_the_platform_and_drives_the_whole_robot(config_dir):
    rng = np.random.default_rng(40)
    robot = CableRobot.from_yaml(config_dir / 'lab_frame.yaml')
    model = dyn.PlatformModel.from_robot(robot)
    assert model.actuator_inertia is not None
    poses = np.stack([random_pose(rng, centre=(0, 0, 1.2), spread=0.2, angle=0.2)
                      for _ in range(6)])
    twists, accelerations = rng.normal(size=(2, 6, 6)) * 0.5
    tensions, feasible = feedforward.feedforward_tensions(model, poses, twists, accelerations)
    assert feasible.all() and tensions.min() >= robot.min_tension - 1e-9
    jac = robot.jacobian(poses)
    platform_only = dyn.PlatformModel(model.mass, model.inertia, model.com, model.gravity, robot)
    np.testing.assert_allclose(_wrench(jac, tensions),
                               dyn.inverse_dynamics(platform_only, poses, twists, accelerations),
                               atol=1e-9)
    forces = feedforward.actuator_forces(model, poses, twists, accelerations, tensions)
    np.testing.assert_allclose(np.einsum('snj,sn->sj', jac, forces),
                               dyn.inverse_dynamics(model, poses, twists, accelerations),
                               atol=1e-9)
    # the winches' own inertia makes the difference
    winch = np.einsum('nk,sk->sn', model.actuator_inertia,
                      dyn.length_accelerations(robot, poses, twists, accelerations))
    np.testing.assert_allclose(forces + tensions, winch, atol=1e-12)
    np.testing.assert_array_equal(feedforward.actuator_forces(platform_only, poses, twists,
                                                              accelerations, tensions),
                                  -tensions)


def test_single_sample_falls_back_to_enumeration_when_the_active_set_method_stalls(
        monkeypatch):
    robot = lab_frame(8)
    jac = robot.jacobian(dq.from_translation([0.1, 0.0, 1.5]))
    wrench = _wrench(jac, 100.0 + 50.0 * np.sin(np.arange(8)))
    expected = ten.distribute(jac, wrench, 70.0, 400.0)  # two bounds active

    def stalled(*args):
        raise ten._Stalled

    monkeypatch.setattr(ten, '_dual_active_set', stalled)
    again = ten.distribute(jac, wrench, 70.0, 400.0)
    assert expected.feasible and again.feasible
    assert np.sum(np.isclose(again.tensions, 70.0)) == 2
    np.testing.assert_allclose(again.tensions, expected.tensions, atol=1e-9)
    assert kkt_residual(jac, wrench, again.tensions, 70.0, 400.0, 1e-7) < 1e-6
