"""Tests of cdpr_dq.estimation.fk: Newton-Raphson forward kinematics on unit dual quaternions."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.kernel import batch as kernel_batch
from cdpr_dq.kernel import cables as kernel_cables
from cdpr_dq.kernel import linalg as kernel_linalg
from cdpr_dq.kernel import solver as kernel_solver
from cdpr_dq.estimation.fk import ForwardKinematics
from cdpr_dq.model.robot import CableRobot

ROBOTS = ('lab_frame', 'cogiro')


@pytest.fixture(scope='module', params=ROBOTS)
def robot(request, config_dir):
    return CableRobot.from_yaml(config_dir / f'{request.param}.yaml')


@pytest.fixture(scope='module')
def lab(config_dir):
    return CableRobot.from_yaml(config_dir / 'lab_frame.yaml')


def workspace_poses(robot, rng, count, max_angle=0.35, margin=0.1):
    """Poses inside the workspace bounds, rotations up to max_angle rad per Euler angle."""
    lo = robot.workspace_min + margin
    hi = robot.workspace_max - margin
    t = rng.uniform(lo, hi, (count, 3))
    q = dq.quaternion_from_euler_zyx(*rng.uniform(-max_angle, max_angle, (3, count)))
    return dq.from_quaternion_translation(q, t)


def pose_errors(estimate, truth):
    """Return (position error m, rotation angle rad) between poses (..., 8)."""
    position = np.linalg.norm(dq.translation(estimate) - dq.translation(truth), axis=-1)
    relative = dq.quaternion_multiply(dq.quaternion_conjugate(dq.rotation(truth)),
                                      dq.rotation(estimate))
    angle = 2.0 * np.arctan2(np.linalg.norm(relative[..., 1:], axis=-1),
                             np.abs(relative[..., 0]))
    return position, angle


def perturb(pose, rng, translation, rotation):
    """Right-perturb poses by random translations (m) and rotations (rad) of the given size."""
    shape = pose.shape[:-1] + (3,)
    axis = rng.normal(size=shape)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    step = rng.normal(size=shape)
    step *= translation / np.linalg.norm(step, axis=-1, keepdims=True)
    return dq.multiply(pose, dq.from_quaternion_translation(
        dq.quaternion_from_rotation_vector(rotation * axis), step))


# -- round trips ----------------------------------------------------------------------------------


def test_round_trip_warm_start_single(robot):
    rng = np.random.default_rng(10)
    truth = workspace_poses(robot, rng, 25)
    start = perturb(truth, rng, 0.05, 0.05)
    solver = ForwardKinematics(robot)
    for k in range(len(truth)):
        result = solver.solve(robot.lengths(truth[k]), initial=start[k])
        position, angle = pose_errors(result.pose, truth[k])
        assert result.converged and not result.cold_start and not result.degraded
        assert position <= 1e-9 and angle <= 1e-9
        assert result.residual_rms <= 1e-9
        assert np.linalg.norm(result.pose[:4]) == pytest.approx(1.0, abs=1e-12)
        assert abs(np.dot(result.pose[:4], result.pose[4:])) <= 1e-12


def test_round_trip_over_workspace_batch(robot):
    rng = np.random.default_rng(11)
    truth = workspace_poses(robot, rng, 400)
    start = perturb(truth, rng, 0.1, 0.1)
    result = ForwardKinematics(robot).solve_batch(robot.lengths(truth), start)
    position, angle = pose_errors(result.pose, truth)
    assert result.converged.all()
    assert position.max() <= 1e-9 and angle.max() <= 1e-9


def test_newton_converges_quadratically_from_close(robot):
    """From 1 mm / 1 mrad the Newton iteration of eq. 82 needs only a few steps."""
    rng = np.random.default_rng(12)
    truth = workspace_poses(robot, rng, 50)
    start = perturb(truth, rng, 1e-3, 1e-3)
    result = ForwardKinematics(robot).solve_batch(robot.lengths(truth), start)
    assert result.converged.all()
    assert np.median(result.iterations) <= 4 and result.iterations.max() <= 6


def test_cold_start(robot):
    rng = np.random.default_rng(13)
    truth = workspace_poses(robot, rng, 40)
    solver = ForwardKinematics(robot)
    batch = solver.solve_batch(robot.lengths(truth))
    position, angle = pose_errors(batch.pose, truth)
    assert batch.cold_start.all() and batch.converged.all()
    assert position.max() <= 1e-9 and angle.max() <= 1e-9
    assert robot.in_workspace(batch.pose).all()
    for k in range(5):
        single = solver.solve(robot.lengths(truth[k]))
        assert single.cold_start
        np.testing.assert_allclose(single.pose, batch.pose[k], atol=1e-9)


def test_far_warm_start_falls_back_to_cold_start(robot):
    """A start far away (2 m and 120° off) ends on the truth thanks to the cold start."""
    rng = np.random.default_rng(14)
    truth = workspace_poses(robot, rng, 10)
    start = perturb(truth, rng, 2.0, np.radians(120))
    solver = ForwardKinematics(robot)
    for k in range(len(truth)):
        result = solver.solve(robot.lengths(truth[k]), initial=start[k])
        position, angle = pose_errors(result.pose, truth[k])
        assert position <= 1e-9 and angle <= 1e-9


def test_solutions_stay_in_workspace_bounds(config_dir):
    """The bounds of CoGiRo exclude the mirror image above its nearly planar anchors."""
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    rng = np.random.default_rng(15)
    truth = workspace_poses(robot, rng, 30)
    above = dq.from_quaternion_translation(dq.rotation(truth), dq.translation(truth)
                                           + [0.0, 0.0, 8.0])
    result = ForwardKinematics(robot).solve_batch(robot.lengths(truth), above)
    assert robot.in_workspace(result.pose).all()
    position, angle = pose_errors(result.pose, truth)
    assert position.max() <= 1e-9 and angle.max() <= 1e-9


def starts_above_the_bound(robot, rng, count):
    """Return CoGiRo poses 0.3-2 m below its z bound and starts 0.05-0.6 m above it."""
    lo, hi = robot.workspace_min, robot.workspace_max
    t = rng.uniform([0.7 * lo[0], 0.7 * lo[1], hi[2] - 2.0],
                    [0.7 * hi[0], 0.7 * hi[1], hi[2] - 0.3], (count, 3))
    q = dq.quaternion_from_euler_zyx(*rng.uniform(-0.3, 0.3, (3, count)))
    start_t = t + rng.uniform(-0.5, 0.5, (count, 3))
    start_t[:, 2] = rng.uniform(hi[2] + 0.05, hi[2] + 0.6, count)
    return (dq.from_quaternion_translation(q, t),
            dq.from_quaternion_translation(q, start_t))


def test_warm_start_above_the_bound_does_not_stall_on_it(config_dir):
    """
    Starts above CoGiRo's z bound are clipped onto it, where the loss falls outward.

    Plain clipping stalled there with a tiny clipped step reported as converged; the bounded
    steps slide along the bound, and a solve still held on it is retried from inside.
    """
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    truth, start = starts_above_the_bound(robot, np.random.default_rng(7), 40)
    lengths = robot.lengths(truth)
    solver = ForwardKinematics(robot, tolerance=1e-9, fallback=False)
    batch = solver.solve_batch(lengths, start)
    for k in range(len(truth)):
        result = solver.solve(lengths[k], initial=start[k])
        assert not result.cold_start
        np.testing.assert_allclose(result.pose, batch.pose[k], atol=1e-9)
        assert result.converged == batch.converged[k]
        position, angle = pose_errors(result.pose, truth[k])
        assert result.converged and position <= 1e-9 and angle <= 1e-9


def test_solve_held_on_a_bound_is_not_converged(config_dir):
    """
    The local iteration alone, held on a bound by a minimum outside it, reports no convergence.

    With the retry from inside left out, starts above the z bound end on it; none of those
    may claim convergence (the loss still falls through the bound), every one inside may.
    """
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    truth, start = starts_above_the_bound(robot, np.random.default_rng(8), 40)
    lengths = robot.lengths(truth)
    solver = ForwardKinematics(robot, tolerance=1e-9, fallback=False)
    model = kernel_cables.model_from(robot.kernel_model)
    settings = kernel_solver.settings_from(solver.kernel_settings)
    ws = kernel_solver.workspace(np.empty(kernel_solver.workspace_size(robot.n)), robot.n,
                                 model.inv_l2)
    cables = np.arange(robot.n)
    held = 0
    for k in range(len(truth)):
        q, t = dq.to_quaternion_translation(start[k])
        target = lengths[k] - robot.length_offsets
        converged, loss, _ = kernel_solver.local(model, settings, cables, target, ws.weights,
                                                 False, q, t, ws)
        on_bound = abs(ws.t[2] - robot.workspace_max[2]) < 1e-6
        held += on_bound
        assert not (on_bound and converged)
        if converged:
            assert loss < 1e-18
    assert held > 0


# -- subsets --------------------------------------------------------------------------------------


def test_subset_solves_are_flagged_degraded(robot):
    rng = np.random.default_rng(16)
    truth = workspace_poses(robot, rng, 6)
    start = perturb(truth, rng, 0.02, 0.02)
    lengths = robot.lengths(truth)
    solver = ForwardKinematics(robot)
    mask = np.ones(robot.n, dtype=bool)
    mask[[2, 5]] = False
    for k in range(len(truth)):
        measured = lengths[k].copy()
        measured[2] = 1e6  # ignored: masked out
        measured[5] = np.nan
        result = solver.solve(measured, initial=start[k], mask=mask)
        position, angle = pose_errors(result.pose, truth[k])
        assert result.degraded and np.array_equal(result.cables_used, mask)
        assert position <= 1e-9 and angle <= 1e-9
        gram = robot.subset(mask).jacobian(result.pose)
        np.testing.assert_allclose(result.gram, gram.T @ gram, rtol=1e-6, atol=1e-9)
    missing = lengths[0].copy()
    missing[[0, 1, 3]] = np.nan
    with pytest.raises(ValueError, match='at least 6'):
        solver.solve(missing, initial=start[0])


def test_batch_equals_single(robot):
    """
    Rows of solve_batch equal solve within 1e-9: warm, cold, masked and noisy rows mixed.

    (With only 6 cables a far start may end on another exact solution, assembly modes of a
    6-cable robot, and rounding may then pick a different one: rows keep at least 7 cables.)
    """
    rng = np.random.default_rng(17)
    count = 24
    truth = workspace_poses(robot, rng, count)
    lengths = robot.lengths(truth) + rng.normal(scale=1e-3, size=(count, robot.n))
    start = perturb(truth, rng, 0.3, 0.3)
    start[::5] = perturb(truth[::5], rng, 2.0, 2.0)
    mask = np.ones((count, robot.n), dtype=bool)
    mask[1::4, 0] = False
    mask[2::4, 6] = False
    solver = ForwardKinematics(robot)
    batch = solver.solve_batch(lengths, start, mask=mask, stddev=1e-3)
    assert len(batch) == count
    for k in range(count):
        single = solver.solve(lengths[k], start[k], mask=mask[k], stddev=1e-3)
        row = batch[k]
        np.testing.assert_allclose(row.pose, single.pose, atol=1e-9)
        # Summation order differs (BLAS over rows vs per-row products): a stopping test that
        # is within rounding of its threshold may end one or two iterations earlier or later.
        assert abs(row.iterations - single.iterations) <= 2
        assert row.converged == single.converged
        assert row.cold_start == single.cold_start and row.degraded == single.degraded
        assert row.residual_rms == pytest.approx(single.residual_rms, abs=1e-9)
        np.testing.assert_allclose(row.covariance, single.covariance, rtol=1e-6)
        assert row.condition == pytest.approx(single.condition, rel=1e-6)
    cold = solver.solve_batch(lengths[:4])
    for k in range(4):
        np.testing.assert_allclose(cold.pose[k], solver.solve(lengths[k]).pose, atol=1e-9)


def test_batch_equals_single_when_every_cold_start_orientation_runs(config_dir):
    """
    Batch and single solves pick the same minimum when cold-start candidates tie.

    5 mm noise on CoGiRo: residuals above ``residual_limit``, so every cold-start orientation
    runs and several reach the same minimum (also as −η); ties within rounding must resolve
    alike. Half of the starts lie above the z bound (bounded steps in single and batch).

    """
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    rng = np.random.default_rng(21)
    truth, start = starts_above_the_bound(robot, rng, 16)
    start[::2] = perturb(truth[::2], rng, 1.0, 0.5)
    lengths = robot.lengths(truth) + rng.normal(scale=5e-3, size=(16, robot.n))
    solver = ForwardKinematics(robot, tolerance=1e-9)
    batch = solver.solve_batch(lengths, start)
    assert batch.cold_start.any()
    for k in range(len(truth)):
        single = solver.solve(lengths[k], initial=start[k])
        np.testing.assert_allclose(batch.pose[k], single.pose, atol=1e-9)
        assert batch.converged[k] == single.converged
        assert batch.cold_start[k] == single.cold_start


# -- derivatives used by the solver ---------------------------------------------------------------


@settings(max_examples=15)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(ROBOTS),
       noise=st.sampled_from([0.0, 0.01, 0.2]))
def test_gauss_newton_hessian_is_the_gram_of_the_jacobian(config_dir, seed, name, noise):
    """Far from a solution the solver's H (eq. 81 without curvature) is ΛᵀΛ of eq. 66."""
    robot = CableRobot.from_yaml(config_dir / f'{name}.yaml')
    rng = np.random.default_rng(seed)
    pose = workspace_poses(robot, rng, 1, max_angle=1.0)[0]
    measured = robot.lengths(pose) + rng.normal(scale=noise, size=robot.n)
    model = kernel_cables.model_from(robot.kernel_model)
    n = robot.n
    q, t = dq.to_quaternion_translation(pose)
    rot = dq.rotation_matrix_from_quaternion(q)
    u, lengths, residual = np.empty((n, 3)), np.empty(n), np.empty(n)
    cables = np.arange(n)
    weights = np.ones(n)
    loss = kernel_cables.evaluate(model, cables, measured - robot.length_offsets, weights, rot,
                                  t, u, lengths, residual)
    lam, grad, hess = np.empty((n, 6)), np.empty(6), np.empty((6, 6))
    kernel_cables.loss_gradient(model, cables, weights, u, residual, lam, grad)
    np.testing.assert_allclose(loss, robot.loss(pose, measured), rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(lam, robot.jacobian(pose), atol=1e-12)
    kernel_cables.loss_hessian(model, cables, weights, rot, t, u, lengths, residual, lam,
                               False, hess, np.empty((3, 3)))
    np.testing.assert_allclose(hess, lam.T @ lam, atol=1e-12)
    kernel_cables.loss_hessian(model, cables, weights, rot, t, u, lengths, residual, lam,
                               True, hess, np.empty((3, 3)))
    np.testing.assert_allclose(hess, robot.loss_hessian(pose, measured), atol=1e-12)


def test_ldl_solve_flags_indefinite_matrices():
    """The kernel's 6×6 L D Lᵀ: L D Lᵀ = a and numpy's Cholesky factor where definite."""
    rng = np.random.default_rng(18)
    a = rng.normal(size=(5, 6, 6))
    h = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(6)
    h[3] -= 50 * np.eye(6)
    g = rng.normal(size=(5, 6))
    factor, x, inverse = np.zeros((6, 6)), np.empty(6), np.empty((6, 6))
    flags = []
    for k in range(5):
        shift = np.full(6, -1.0)
        lower_only = np.tril(h[k] + np.eye(6))  # the upper triangle is not read
        ok = kernel_linalg.ldl(lower_only, shift, factor)
        flags.append(ok)
        if ok:
            unit = np.tril(factor, -1) + np.eye(6)
            d = 1.0 / np.diag(factor)
            np.testing.assert_allclose(unit @ np.diag(d) @ unit.T, h[k], atol=1e-12)
            np.testing.assert_allclose(unit * np.sqrt(d), np.linalg.cholesky(h[k]), atol=1e-12)
            kernel_linalg.ldl_solve(factor, g[k], x)
            np.testing.assert_allclose(h[k] @ x, g[k], atol=1e-9)
            kernel_linalg.ldl_inverse(factor, inverse)
            np.testing.assert_allclose(inverse @ h[k], np.eye(6), atol=1e-9)
            np.testing.assert_array_equal(inverse, inverse.T)
    assert flags == [True, True, True, False, True]


def test_ldl_of_every_size_up_to_six_inverts_its_matrix():
    """Sizes 1-6 (the bounded step factors 1-3): L D Lᵀ = a, solve and inverse against numpy."""
    rng = np.random.default_rng(41)
    for trial in range(60):
        k = 1 + trial % 6
        a = rng.normal(size=(k + 3, k))
        h = a.T @ a * 10.0 ** rng.uniform(-4, 4)
        factor, x, inverse = np.full((k, k), np.nan), np.empty(k), np.empty((k, k))
        assert kernel_linalg.ldl(np.tril(h), np.zeros(k), factor)
        unit = np.tril(factor, -1) + np.eye(k)
        np.testing.assert_allclose(unit @ np.diag(1.0 / np.diag(factor)) @ unit.T, h,
                                   rtol=1e-12, atol=1e-12 * np.abs(h).max())
        b = rng.normal(size=k)
        kernel_linalg.ldl_solve(factor, b, x)
        np.testing.assert_allclose(x, np.linalg.solve(h, b), rtol=1e-8)
        kernel_linalg.ldl_inverse(factor, inverse)
        np.testing.assert_allclose(inverse, np.linalg.inv(h), rtol=1e-8,
                                   atol=1e-10 * np.abs(np.linalg.inv(h)).max())


def test_symmetric_eigenvalues_match_lapack_and_their_definition():
    """Householder + QL eigenvalues: LAPACK's to rounding, ascending, det(a − λI) = 0."""
    rng = np.random.default_rng(29)
    for trial in range(400):
        k = 1 + trial % 7
        scales = 10.0 ** rng.uniform(-3, 3, size=k)
        a = rng.normal(size=(k + 2, k)) * scales
        matrix = np.ascontiguousarray(a.T @ a)
        if trial % 9 == 0:
            matrix = np.diag(rng.normal(size=k))          # already diagonal, unsorted
        if trial % 13 == 0:
            matrix = np.ones((k, k))                      # rank one, repeated zeros
        values = np.empty(k)
        kernel_linalg.symmetric_eigenvalues(matrix, values, np.empty((k + 1, k)))
        size = max(np.abs(matrix).max(), 1e-300)
        np.testing.assert_allclose(values, np.linalg.eigvalsh(matrix), rtol=0,
                                   atol=1e-13 * size * k)
        assert np.all(np.diff(values) >= 0.0)
        # Each is a root of the characteristic polynomial: a − λI is singular.
        for value in values:
            smallest = np.linalg.svd(matrix - value * np.eye(k), compute_uv=False).min()
            assert smallest <= 1e-12 * size * k


def test_spd_inverse_rows():
    rng = np.random.default_rng(23)
    a = rng.normal(size=(7, 8, 6))
    h = np.einsum('kni,knj->kij', a, a)
    h[4] = -np.eye(6)
    inverse = np.empty_like(h)
    kernel_batch.inverse_rows(h, inverse)
    good = np.arange(7) != 4
    np.testing.assert_allclose(inverse[good], np.linalg.inv(h[good]), rtol=1e-9, atol=1e-12)
    assert np.isnan(inverse[4]).all()


# -- uncertainty ----------------------------------------------------------------------------------


def test_error_matches_cramer_rao_bound(robot):
    """With Gaussian length noise the error covariance is σ²(ΛᵀΛ)⁻¹ (within 10 %)."""
    rng = np.random.default_rng(19)
    truth = workspace_poses(robot, rng, 1, margin=0.5)[0]
    sigma = 1e-3
    trials = 4000
    noisy = robot.lengths(truth) + rng.normal(scale=sigma, size=(trials, robot.n))
    result = ForwardKinematics(robot).solve_batch(noisy, np.broadcast_to(truth, (trials, 8)),
                                                  stddev=sigma)
    assert result.converged.all() and not result.cold_start.any()
    error = dq.lie_difference(result.pose, truth)
    empirical = np.cov(error, rowvar=False)
    jac = robot.jacobian(truth)
    bound = sigma ** 2 * np.linalg.inv(jac.T @ jac)
    assert np.trace(empirical) == pytest.approx(np.trace(bound), rel=0.1)
    np.testing.assert_allclose(np.diag(empirical), np.diag(bound), rtol=0.1)
    np.testing.assert_allclose(result.covariance.mean(axis=0), bound, rtol=1e-3,
                               atol=1e-3 * np.abs(bound).max())
    assert np.sqrt(np.mean(result.residual_rms ** 2)) == pytest.approx(
        sigma * np.sqrt((robot.n - 6) / robot.n), rel=0.1)


def test_condition_and_covariance_fields(lab):
    rng = np.random.default_rng(20)
    truth = workspace_poses(lab, rng, 1)[0]
    solver = ForwardKinematics(lab)
    result = solver.solve(lab.lengths(truth), initial=truth, stddev=0.002)
    jac = lab.jacobian(truth)
    assert result.condition == pytest.approx(np.linalg.cond(jac), rel=1e-6)
    np.testing.assert_allclose(result.covariance, 4e-6 * np.linalg.inv(jac.T @ jac),
                               rtol=1e-6)
    assert solver.solve(lab.lengths(truth), initial=truth).covariance is None


def test_noisy_warm_start_with_stddev_is_not_restarted(lab):
    """Residuals that the stated noise explains do not trigger a cold start."""
    rng = np.random.default_rng(21)
    truth = workspace_poses(lab, rng, 20)
    noisy = lab.lengths(truth) + rng.normal(scale=0.004, size=(20, lab.n))
    result = ForwardKinematics(lab).solve_batch(noisy, truth, stddev=0.004)
    assert result.converged.all() and not result.cold_start.any()
    position, angle = pose_errors(result.pose, truth)
    assert position.max() < 0.05 and angle.max() < 0.2


# -- bad input ------------------------------------------------------------------------------------


def test_bad_input(lab):
    solver = ForwardKinematics(lab)
    lengths = lab.lengths(dq.from_translation([0.0, 0.0, 1.2]))
    with pytest.raises(ValueError, match=r'lengths must have shape \(8,\)'):
        solver.solve(lengths[:7])
    with pytest.raises(ValueError, match=r'shape \(N, 8\)'):
        solver.solve_batch(lengths)
    with pytest.raises(ValueError, match='initial must have shape'):
        solver.solve(lengths, initial=np.zeros(7))
    with pytest.raises(ValueError, match='not finite'):
        solver.solve(lengths, initial=np.full(8, np.nan))
    with pytest.raises(ValueError, match='zero rotation'):
        solver.solve(lengths, initial=np.zeros(8))
    with pytest.raises(ValueError, match='mask must be booleans'):
        solver.solve(lengths, mask=np.ones(8))
    with pytest.raises(ValueError, match='stddev'):
        solver.solve(lengths, stddev=-1.0)
    for option in ({'tolerance': 0.0}, {'max_step': np.inf}, {'max_iterations': 0},
                   {'residual_limit': -1.0}, {'far_residual': 'x'}, {'rotations': []}):
        with pytest.raises(ValueError):
            ForwardKinematics(lab, **option)


@pytest.mark.parametrize('length', [1e150, 1e154, 1e155, 1e200, 1e300, 1.7e308])
def test_huge_lengths_never_converge_with_a_non_finite_residual(lab, length):
    """
    Issue 15 item 7: lengths of 1e154 m square to an infinite loss.

    The solver's steps still ended below the tolerance, and solve() reported converged with
    residual_rms = inf. Converged now always means a finite residual, warm or cold, single or
    batch.
    """
    solver = ForwardKinematics(lab)
    lengths = np.full(8, length)
    start = dq.from_translation([0.0, 0.0, 1.2])
    results = [solver.solve(lengths), solver.solve(lengths, start)]
    batch = solver.solve_batch(np.tile(lengths, (2, 1)), np.stack([start, start]))
    results += [batch[0], batch[1]]
    for result in results:
        assert np.all(np.isfinite(result.pose))
        assert not result.converged or np.isfinite(result.residual_rms)


HUGE_STARTS = {'all_1e300': np.full(8, 1e300), 'rotation_1e300': np.eye(8)[0] * 1e300,
               'translation_1e300': np.array([1, 0, 0, 0, 0, 1e300, 0, 0.0]),
               'both_1e200': np.array([1e200, 1e200, 0, 0, 1e200, 0, 1e200, 0])}


@pytest.mark.filterwarnings('error')
@pytest.mark.parametrize('bounded', [True, False], ids=['bounded', 'unbounded'])
@pytest.mark.parametrize('start', HUGE_STARTS.values(), ids=HUGE_STARTS.keys())
def test_huge_initial_poses_reach_the_truth_without_warnings(lab, start, bounded):
    """
    Issue 15 items 7 and 11: an initial pose of 1e300 raised ZeroDivisionError.

    On the compiled solver it then hung: |Q|² overflowed, Q/|Q| was zero, and the damping
    loop never found a factorable H (NaN entries). Q is now normalized by scaling first, a
    Hessian no damping can factor ends the solve (not converged, so the cold start runs),
    and the zero-rotation check does not overflow (no RuntimeWarning).
    """
    from cdpr_dq.estimation.estimator import CableStateEstimator, Estimate, EstimatorSettings
    params = lab.to_parameters()
    if not bounded:
        params.pop('workspace_min')
        params.pop('workspace_max')
    robot = CableRobot.from_parameters(params)
    truth = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.1, 0.0, -0.2),
                                           np.array([0.1, -0.2, 1.2]))
    lengths = robot.lengths(truth)
    solver = ForwardKinematics(robot)
    results = [solver.solve(lengths, start), solver.solve_batch(lengths[None], start[None])[0]]
    for result in results:
        assert result.converged
        position, angle = pose_errors(result.pose, truth)
        assert position <= 1e-9 and angle <= 1e-9
    estimate = CableStateEstimator(robot, EstimatorSettings(initial_pose=start)).process(
        robot.cable_names, lengths, stamp_ns=1)
    assert isinstance(estimate, Estimate)
    np.testing.assert_allclose(estimate.position, dq.translation(truth), atol=1e-9)


def test_length_offsets_round_trip(lab):
    rng = np.random.default_rng(22)
    robot = CableRobot.from_parameters(dict(lab.to_parameters(),
                                            length_offsets=rng.uniform(0, 0.5, 8).tolist()))
    truth = workspace_poses(robot, rng, 10)
    solver = ForwardKinematics(robot)
    warm = solver.solve_batch(robot.lengths(truth), perturb(truth, rng, 0.05, 0.05))
    cold = solver.solve_batch(robot.lengths(truth))
    for result in (warm, cold, solver.solve(robot.lengths(truth[3]), truth[3])):
        position, angle = pose_errors(result.pose, truth[3] if result.pose.ndim == 1 else truth)
        assert np.max(position) <= 1e-9 and np.max(angle) <= 1e-9


@settings(max_examples=25)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(ROBOTS),
       offset=st.floats(0.0, 0.3), angle=st.floats(0.0, 0.5))
def test_round_trip_property(config_dir, seed, name, offset, angle):
    """From any pose of the workspace and any start within 0.3 m / 0.5 rad: back to the pose."""
    robot = CableRobot.from_yaml(config_dir / f'{name}.yaml')
    rng = np.random.default_rng(seed)
    truth = workspace_poses(robot, rng, 1)[0]
    start = perturb(truth, rng, max(offset, 1e-12), max(angle, 1e-12))
    result = ForwardKinematics(robot).solve(robot.lengths(truth), initial=start)
    position, rotation = pose_errors(result.pose, truth)
    assert result.converged and position <= 1e-9 and rotation <= 1e-9


def test_robot_without_bounds_and_six_cables(lab):
    """No workspace bounds (nothing clipped) and exactly 6 cables (n = 6, eq. 82 still)."""
    params = lab.to_parameters()
    params.pop('workspace_min')
    params.pop('workspace_max')
    six = CableRobot.from_parameters(params).subset(np.arange(8) < 6)
    assert six.workspace_min is None and six.n == 6
    rng = np.random.default_rng(24)
    truth = workspace_poses(lab, rng, 10)
    start = perturb(truth, rng, 0.05, 0.05)
    solver = ForwardKinematics(six)
    batch = solver.solve_batch(six.lengths(truth), start)
    for k in range(len(truth)):
        single = solver.solve(six.lengths(truth[k]), start[k])
        position, angle = pose_errors(single.pose, truth[k])
        assert single.converged and not single.degraded
        assert position <= 1e-9 and angle <= 1e-9
        np.testing.assert_allclose(batch.pose[k], single.pose, atol=1e-9)
