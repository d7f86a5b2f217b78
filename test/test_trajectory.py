"""Trajectories (paper §6, §14): splines, the ramp of eq. 38-40, twists, cable setpoints."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat
from cdpr_dq.motion import trajectory as tr
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.waypoints import make_waypoints, Waypoints

SPLINE_MODES = ('separate', 'dual_quaternion')
ALL = [(mode, boundary, ramp) for mode in tr.MODES for boundary in tr.BOUNDARIES
       for ramp in (True, False)]


def random_waypoints(seed, count=6, spread=0.6):
    """Return waypoints with random increasing times, rotations and positions."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.5, 2.0, count)) - 0.3
    quaternions = rng.normal(size=(count, 4))
    positions = rng.normal(scale=spread, size=(count, 3))
    return make_waypoints(times, quaternions, positions)


def same_pose(a, b):
    """Return |a - b| up to the sign of the dual quaternion (both represent one pose)."""
    sign = np.where(np.sum(a[..., :4] * b[..., :4], axis=-1) < 0.0, -1.0, 1.0)[..., None]
    return np.abs(a - sign * b).max()


def between_knots(trajectory, rng, count=200, margin=1e-3):
    """Return random times away from the spline knots (where screw twists jump)."""
    knots = np.union1d(trajectory.waypoints.times, tr.ramp_knots(trajectory.waypoints.times))
    t = rng.uniform(trajectory.start, trajectory.end, count)
    return t[np.min(np.abs(t[:, None] - knots[None]), axis=1) > margin]


# -- the cubic spline -------------------------------------------------------------------------

@pytest.mark.parametrize('boundary,bc_type', [('natural', 'natural'),
                                              ('zero_velocity', 'clamped')])
def test_spline_matches_an_independent_implementation(boundary, bc_type):
    scipy_interpolate = pytest.importorskip('scipy.interpolate')
    rng = np.random.default_rng(1)
    knots = np.cumsum(rng.uniform(0.1, 2.0, 9))
    values = rng.normal(size=(9, 5))
    ours = tr.CubicSpline(knots, values, boundary)
    theirs = scipy_interpolate.CubicSpline(knots, values, bc_type=bc_type)
    x = np.concatenate([rng.uniform(knots[0], knots[-1], 500), knots])
    for order, got in enumerate(ours(x, order=2)):
        np.testing.assert_allclose(got.T, theirs(x, order), rtol=1e-10, atol=1e-10)


def test_two_knot_splines():
    knots, values = np.array([0.0, 2.0]), np.array([[1.0], [3.0]])
    value, first, second = tr.CubicSpline(knots, values, 'natural')(np.array([0.5]), order=2)
    assert value[0, 0] == pytest.approx(1.5) and first[0, 0] == pytest.approx(1.0)
    assert second[0, 0] == pytest.approx(0.0)
    value, first = tr.CubicSpline(knots, values, 'zero_velocity')(np.array([0.0, 1.0, 2.0]),
                                                                  order=1)
    np.testing.assert_allclose(value[0], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(first[0, [0, 2]], 0.0, atol=1e-12)


def test_unknown_mode_and_boundary_are_rejected():
    waypoints = random_waypoints(0)
    with pytest.raises(tr.TrajectoryError, match='unknown mode'):
        tr.Trajectory(waypoints, mode='linear')
    with pytest.raises(tr.TrajectoryError, match='unknown boundary'):
        tr.Trajectory(waypoints, boundary='periodic')
    with pytest.raises(tr.TrajectoryError, match='finite'):
        tr.Trajectory(waypoints).sample([0.0, np.nan])


# -- the ramp of eq. 38-40 --------------------------------------------------------------------

def test_ramp_step_has_the_stated_end_values():
    f, df, ddf = tr.ramp_step(np.array([0.0, 1.0]))
    np.testing.assert_allclose(f, [0.5, 1.0])
    np.testing.assert_allclose(df, [0.0, 1.0])
    np.testing.assert_allclose(ddf, [0.0, 0.0])
    u, h = np.linspace(0.05, 0.95, 19), 1e-5
    f, df, ddf = tr.ramp_step(u)
    np.testing.assert_allclose(df, (tr.ramp_step(u + h)[0] - tr.ramp_step(u - h)[0]) / (2 * h),
                               atol=1e-8)
    np.testing.assert_allclose(ddf, (tr.ramp_step(u + h)[1] - tr.ramp_step(u - h)[1]) / (2 * h),
                               atol=1e-8)
    # 0.5 + 0.5 (2 - u) u^3 as printed in eq. 39.
    np.testing.assert_allclose(f, 0.5 + 0.5 * (2.0 - u) * u ** 3)


@pytest.mark.parametrize('times', [[0.0, 1.0, 2.5, 4.0, 4.5], [1.0, 3.0, 3.5]])
def test_ramp_properties(times):
    times = np.array(times)
    s, ds, dds = tr.ramp(times, times)
    np.testing.assert_allclose(s[1:-1], times[1:-1])
    assert s[0] == pytest.approx(0.5 * (times[0] + times[1]))
    assert s[-1] == pytest.approx(0.5 * (times[-2] + times[-1]))
    np.testing.assert_allclose(tr.ramp([times[0] - 5.0, times[-1] + 5.0], times)[0],
                               tr.ramp_knots(times)[[0, -1]])
    # C²: value, slope and curvature agree from both sides of t_0, t_1, t_{n-1}, t_n.
    h = 1e-7
    for knot in times[[0, 1, -2, -1]]:
        left, right = tr.ramp(np.array([knot - h]), times), tr.ramp(np.array([knot + h]), times)
        for a, b in zip(left, right):
            assert abs(a[0] - b[0]) < 1e-5
    # ds/dt and d²s/dt² are the derivatives of s.
    t = np.linspace(times[0] - 0.5, times[-1] + 0.5, 301)
    h = 1e-6
    s, ds, dds = tr.ramp(t, times)
    np.testing.assert_allclose(ds, (tr.ramp(t + h, times)[0] - tr.ramp(t - h, times)[0]) / (2 * h),
                               atol=1e-6)
    np.testing.assert_allclose(dds, (tr.ramp(t + h, times)[1] - tr.ramp(t - h, times)[1])
                               / (2 * h), atol=1e-5)
    assert np.all(np.diff(s) >= 0.0)


# -- trajectories -----------------------------------------------------------------------------

@settings(max_examples=15)
@given(seed=st.integers(0, 2 ** 32 - 1), count=st.integers(2, 7))
def test_passes_through_every_waypoint_with_unit_norm(seed, count):
    waypoints = random_waypoints(seed, count)
    t = np.random.default_rng(seed).uniform(waypoints.times[0] - 1, waypoints.times[-1] + 1, 300)
    for mode, boundary, ramp in ALL:
        trajectory = tr.Trajectory(waypoints, mode, boundary, ramp)
        assert same_pose(trajectory.pose(waypoints.times), waypoints.poses) < 1e-12
        pose = trajectory.pose(t)
        norm = dualquat.norm(pose)
        np.testing.assert_allclose(norm[:, 0], 1.0, atol=1e-12)
        np.testing.assert_allclose(norm[:, 1], 0.0, atol=1e-12)
        np.testing.assert_allclose(trajectory.sample(t).pose, pose, atol=1e-14)


@pytest.mark.parametrize('mode,boundary,ramp', ALL)
def test_twist_and_its_derivative_match_finite_differences(mode, boundary, ramp):
    trajectory = tr.Trajectory(random_waypoints(3), mode, boundary, ramp)
    t = between_knots(trajectory, np.random.default_rng(4))
    h = 1e-6
    sample = trajectory.sample(t)
    eta_dot = (trajectory.pose(t + h) - trajectory.pose(t - h)) / (2 * h)
    # φ = η⁻¹η̇ (eq. 31) with the 8-component product, independent of the sampling code.
    phi = dualquat.multiply(dualquat.conjugate(sample.pose), eta_dot)
    np.testing.assert_allclose(phi[:, [0, 4]], 0.0, atol=1e-7)
    np.testing.assert_allclose(sample.twist, dualquat.to_pure(phi), atol=1e-7)
    alpha = (trajectory.sample(t + h).twist - trajectory.sample(t - h).twist) / (2 * h)
    np.testing.assert_allclose(sample.acceleration, alpha, atol=1e-6)


def test_separate_twist_is_the_body_velocity():
    trajectory = tr.Trajectory(random_waypoints(5))
    t = between_knots(trajectory, np.random.default_rng(6))
    h = 1e-6
    sample = trajectory.sample(t)
    w, v = dualquat.velocities_from_twist(sample.twist)
    velocity = (dualquat.translation(trajectory.pose(t + h))
                - dualquat.translation(trajectory.pose(t - h))) / (2 * h)
    # eq. 29: ṫ = R v with v in the platform frame.
    np.testing.assert_allclose(dualquat.rotate(sample.pose[:, :4], v), velocity, atol=1e-7)


@settings(max_examples=5)
@given(seed=st.integers(0, 2 ** 32 - 1))
@pytest.mark.parametrize('mode', SPLINE_MODES)
@pytest.mark.parametrize('ramp', [True, False])
def test_pose_velocity_and_acceleration_are_continuous_across_knots(mode, ramp, seed):
    waypoints = random_waypoints(seed)
    trajectory = tr.Trajectory(waypoints, mode, ramp=ramp)
    knots = np.union1d(waypoints.times[1:-1], tr.ramp_knots(waypoints.times)[[0, -1]])
    jumps = []
    for h in (1e-5, 1e-6):
        before, after = trajectory.sample(knots - h), trajectory.sample(knots + h)
        jumps.append([np.abs(a - b).max() for a, b in zip(before, after)])
    jumps = np.array(jumps)
    # A continuous quantity changes by O(h) over 2h; a jump would stay the same size.
    assert np.all(jumps[1] < 0.2 * jumps[0] + 1e-9), jumps


def test_screw_twist_jumps_at_waypoints_and_is_constant_between():
    waypoints = random_waypoints(8)
    trajectory = tr.Trajectory(waypoints, 'screw', ramp=False)
    knot, h = waypoints.times[2], 1e-7
    twists = trajectory.sample([knot - h, knot + h]).twist
    assert np.abs(twists[0] - twists[1]).max() > 1e-2
    t = np.linspace(waypoints.times[1], waypoints.times[2], 9)[1:-1]
    sample = trajectory.sample(t)
    np.testing.assert_allclose(sample.twist, np.broadcast_to(sample.twist[0], (7, 6)),
                               atol=1e-12)
    np.testing.assert_allclose(sample.acceleration, 0.0)
    u = (t - waypoints.times[1]) / (waypoints.times[2] - waypoints.times[1])
    expected = dualquat.slerp(waypoints.poses[1], waypoints.poses[2], u)
    assert same_pose(sample.pose, expected) < 1e-12


@pytest.mark.parametrize('mode', tr.MODES)
@pytest.mark.parametrize('count', [2, 3, 6])
def test_ramp_starts_and_ends_at_rest(mode, count):
    waypoints = random_waypoints(9, count)
    trajectory = tr.Trajectory(waypoints, mode)
    t0, tn = waypoints.times[[0, -1]]
    sample = trajectory.sample([t0 - 1.0, t0, tn, tn + 1.0])
    np.testing.assert_array_equal(sample.twist, 0.0)
    np.testing.assert_array_equal(sample.acceleration, 0.0)
    assert same_pose(sample.pose[:2], waypoints.poses[[0, 0]]) < 1e-12
    assert same_pose(sample.pose[2:], waypoints.poses[[-1, -1]]) < 1e-12
    # Near the ends the twist grows like (t - t_0)², the acceleration like (t - t_0).
    near = trajectory.sample([t0 + 1e-3, tn - 1e-3])
    assert np.abs(near.twist).max() < 1e-3
    assert np.abs(near.acceleration).max() < 1e-1


def test_without_ramp_the_trajectory_holds_the_end_poses_with_zero_twist():
    waypoints = random_waypoints(10)
    trajectory = tr.Trajectory(waypoints, ramp=False)
    t0, tn = waypoints.times[[0, -1]]
    sample = trajectory.sample([t0 - 2.0, tn, tn + 2.0])
    assert same_pose(sample.pose, waypoints.poses[[0, -1, -1]]) < 1e-12
    np.testing.assert_array_equal(sample.twist, 0.0)
    assert np.abs(trajectory.sample([t0 + 1e-9]).twist).max() > 1e-3
    clamped = tr.Trajectory(waypoints, boundary='zero_velocity', ramp=False)
    assert np.abs(clamped.sample([t0, tn - 1e-9]).twist).max() < 1e-6


def max_jerk(trajectory, h):
    """Return the largest |Δα|/h over a fine grid spanning the whole trajectory and beyond."""
    t = np.arange(trajectory.start - 0.5, trajectory.end + 0.5, h)
    return np.abs(np.diff(trajectory.sample(t).acceleration, axis=0)).max() / h


@pytest.mark.parametrize('mode', SPLINE_MODES)
def test_jerk_is_bounded_with_the_ramp(mode):
    waypoints = random_waypoints(11, 4)
    ramped = tr.Trajectory(waypoints, mode)
    coarse, fine = max_jerk(ramped, 1e-3), max_jerk(ramped, 1e-4)
    # Bounded: refining the grid does not make the difference quotient grow.
    assert fine < 1.5 * coarse
    # Without the ramp the acceleration jumps at t_0, so the quotient grows like 1/h.
    plain = tr.Trajectory(waypoints, mode, ramp=False)
    assert max_jerk(plain, 1e-4) > 5.0 * max_jerk(plain, 1e-3)


def test_separate_keeps_collinear_positions_on_the_line_while_dual_quaternion_arcs():
    turn = dualquat.quaternion_from_rpy(0.0, 0.0, np.radians([0.0, 60.0, 120.0, 180.0]))
    positions = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    waypoints = make_waypoints([0.0, 1.0, 2.0, 3.0], turn, positions)
    t = np.linspace(-0.5, 3.5, 401)
    for ramp in (True, False):
        line = dualquat.translation(tr.Trajectory(waypoints, 'separate', ramp=ramp).pose(t))
        np.testing.assert_allclose(line[:, 1:], [[0.0, 1.0]] * len(t), atol=1e-12)
        arc = dualquat.translation(tr.Trajectory(waypoints, 'dual_quaternion', ramp=ramp).pose(t))
        assert np.abs(arc[:, 1]).max() > 0.05
        screw = dualquat.translation(tr.Trajectory(waypoints, 'screw', ramp=ramp).pose(t))
        assert np.abs(screw[:, 1]).max() > 0.05


@settings(max_examples=10)
@given(seed=st.integers(0, 2 ** 32 - 1), flips=st.lists(st.booleans(), min_size=5, max_size=5))
def test_sign_flips_in_the_input_change_nothing(seed, flips):
    waypoints = random_waypoints(seed, 5, spread=0.3)
    signs = np.where(flips, -1.0, 1.0)[:, None]
    flipped = make_waypoints(waypoints.times, waypoints.quaternions * signs, waypoints.positions)
    t = np.linspace(waypoints.times[0] - 0.2, waypoints.times[-1] + 0.2, 97)
    for mode in tr.MODES:
        a = tr.Trajectory(waypoints, mode).sample(t)
        b = tr.Trajectory(flipped, mode).sample(t)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-12)


def test_consistent_signs_make_consecutive_dots_non_negative():
    rng = np.random.default_rng(12)
    quaternions = rng.normal(size=(30, 4))
    signed = quaternions * tr.consistent_signs(quaternions)[:, None]
    assert np.all(np.sum(signed[1:] * signed[:-1], axis=1) >= 0.0)
    assert signed[0, 0] > 0.0


def test_sampling_keeps_the_shape_of_the_times():
    trajectory = tr.Trajectory(random_waypoints(13))
    t = np.linspace(trajectory.start, trajectory.end, 24).reshape(2, 3, 4)
    sample = trajectory.sample(t)
    assert sample.pose.shape == (2, 3, 4, 8) and sample.twist.shape == (2, 3, 4, 6)
    assert sample.acceleration.shape == (2, 3, 4, 6)
    assert trajectory.pose(t).shape == (2, 3, 4, 8)
    np.testing.assert_allclose(trajectory.pose(t[1, 2]), sample.pose[1, 2], atol=1e-15)
    assert trajectory.pose(float(trajectory.end)).shape == (8,)
    long = np.linspace(trajectory.start, trajectory.end, 3 * tr.CHUNK + 5)
    np.testing.assert_allclose(trajectory.sample(long).pose[-7:], trajectory.pose(long[-7:]))


# -- cable setpoints --------------------------------------------------------------------------

@pytest.fixture(scope='module')
def lab_robot(config_dir):
    return CableRobot.from_yaml(config_dir / 'lab_frame.yaml')


def lab_waypoints():
    rpy = np.radians([[0, 0, 0], [10, -5, 20], [-5, 10, -15], [0, 0, 0]])
    positions = [[0.0, 0.0, 1.2], [0.5, 0.3, 1.4], [-0.4, -0.2, 1.0], [0.0, 0.0, 1.2]]
    return make_waypoints([0.0, 2.0, 4.0, 6.0], dualquat.quaternion_from_rpy(*rpy.T), positions)


def test_cable_velocities_are_the_rate_of_the_cable_lengths(lab_robot):
    trajectory = tr.Trajectory(lab_waypoints())
    t, h = np.linspace(0.1, 5.9, 50), 1e-6
    lengths, velocities = tr.cable_setpoints(lab_robot, trajectory.sample(t))
    np.testing.assert_allclose(lengths, lab_robot.lengths(trajectory.pose(t)))
    rate = (lab_robot.lengths(trajectory.pose(t + h))
            - lab_robot.lengths(trajectory.pose(t - h))) / (2 * h)
    np.testing.assert_allclose(velocities, rate, atol=1e-7)


def test_cable_length_limits(lab_robot):
    trajectory = tr.Trajectory(lab_waypoints())
    lengths = lab_robot.lengths(trajectory.pose(trajectory.sample_times(2001)))
    tr.check_cable_lengths(lab_robot, trajectory, lengths.min() - 0.01, lengths.max() + 0.01)
    tr.check_cable_lengths(lab_robot, trajectory)
    with pytest.raises(tr.TrajectoryError, match=r'cable c\d length .* above max_cable_length'):
        tr.check_cable_lengths(lab_robot, trajectory, max_length=lengths.max() - 0.05)
    with pytest.raises(tr.TrajectoryError, match=r'below min_cable_length'):
        tr.check_cable_lengths(lab_robot, trajectory, min_length=lengths.min() + 0.05)


# -- the run state the node keeps -------------------------------------------------------------

def test_runner_runs_stops_restarts_and_keeps_the_running_trajectory_on_bad_input():
    waypoints = random_waypoints(14, 4)
    runner = tr.TrajectoryRunner()
    assert runner.setpoint(0.0) is None
    with pytest.raises(tr.TrajectoryError, match='no trajectory loaded'):
        runner.start(0.0)
    reference = tr.Trajectory(waypoints)
    runner.run(waypoints, origin=10.0, now=10.0)
    t = 10.0 + waypoints.times[1]
    np.testing.assert_allclose(runner.setpoint(t).pose, reference.pose(waypoints.times[1]))
    bad = make_waypoints(waypoints.times, waypoints.quaternions, waypoints.positions + 1e3)
    limited = tr.TrajectoryRunner(robot=CableRobot.from_yaml(config_path('lab_frame.yaml')),
                                  max_cable_length=100.0)
    limited.run(waypoints, 0.0, 0.0)
    with pytest.raises(tr.TrajectoryError, match='max_cable_length'):
        limited.run(bad, 0.0, 0.0)
    assert limited.loaded is waypoints and limited.running
    runner.stop(t)
    held = runner.setpoint(t + 5.0)
    np.testing.assert_allclose(held.pose, reference.pose(waypoints.times[1]))
    np.testing.assert_array_equal(held.twist, 0.0)
    runner.start(50.0)
    np.testing.assert_allclose(runner.setpoint(50.0 + waypoints.times[2]).pose,
                               reference.pose(waypoints.times[2]))


def test_runner_start_from_current_begins_at_the_setpoint():
    first, second = random_waypoints(15, 3), random_waypoints(16, 3)
    runner = tr.TrajectoryRunner(start_from_current=True)
    runner.run(first, 0.0, 0.0)
    now = first.times[1]
    current = runner.setpoint(now).pose
    runner.run(second, origin=now, now=now)
    assert same_pose(runner.setpoint(now).pose, current) < 1e-12
    assert same_pose(runner.setpoint(now + second.times[-1]).pose, second.poses[-1]) < 1e-12
    with pytest.raises(tr.TrajectoryError, match='robot geometry'):
        tr.TrajectoryRunner(max_cable_length=3.0)


@pytest.mark.filterwarnings('error')
def test_a_trajectory_that_samples_non_finite_is_refused_and_the_running_one_kept():
    good = make_waypoints([0.0, 1.0, 2.0], np.tile([1.0, 0, 0, 0], (3, 1)),
                          [[0, 0, 1], [0.2, 0, 1], [0.4, 0, 1]])
    runner = tr.TrajectoryRunner()
    runner.run(good, 0.0, 0.0)
    # A Waypoints built directly skips make_waypoints' bounds: 2e308 m steps overflow.
    bad = Waypoints(np.array([0.0, 1.0, 2.0]), np.tile([1.0, 0, 0, 0], (3, 1)),
                    np.array([[0.0, 0, 0], [1e308, 0, 0], [-1e308, 0, 0]]))
    with pytest.raises(tr.TrajectoryError, match='not finite'):
        runner.run(bad, 0.0, 0.5)
    assert runner.loaded is good
    np.testing.assert_allclose(dualquat.translation(runner.setpoint(1.0).pose), [0.2, 0, 1])
