"""
Tests of cdpr_dq.estimation.estimator: the JointState-level estimation of fk_node and replay.

Truths are built independently of the estimator: lengths from known poses by inverse
kinematics, length rates by central differences of the lengths along a known motion, twists
by finite differences of 4×4 matrices (eq. 29), wrenches by a direct force balance, and
covariances by propagating σ through finite-difference Jacobians of the estimator itself.
"""

import contextlib
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.bags import cdr
from cdpr_dq.estimation import estimator as estimator_module
from cdpr_dq.estimation.estimator import (
    TWIST_SOURCES, CableStateEstimator, Drop, DropReason, Estimate, EstimatorSettings, Event,
    StreamEstimates, estimate_batch, twist_from_poses)
from cdpr_dq.kernel import aot
from cdpr_dq.kernel import estimation as kernel_estimation
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot

STAMP0 = 1_700_000_000_000_000_000
TENSION = 40.0
ROBOT = CableRobot.from_yaml(config_path("lab_frame.yaml"))
NAMES = ROBOT.cable_names


def _pose(x=0.1, y=-0.2, z=1.3, roll=0.1, pitch=-0.05, yaw=0.3) -> np.ndarray:
    return dq.from_quaternion_translation(dq.quaternion_from_rpy(roll, pitch, yaw),
                                          np.array([x, y, z]))


def _settings(**changes) -> EstimatorSettings:
    return EstimatorSettings(**{"tolerance": 1e-12, **changes})


def _rotation_vector_world(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vector of R Rrefᵀ (world axes), from 3×3 matrices."""
    delta = dq.rotation_matrix_from_quaternion(q) @ dq.rotation_matrix_from_quaternion(q_ref).T
    angle = math.acos(max(-1.0, min(1.0, (np.trace(delta) - 1.0) / 2.0)))
    axis = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0],
                     delta[1, 0] - delta[0, 1]])
    if angle < 1e-12:
        return axis / 2.0
    return axis * angle / (2.0 * math.sin(angle))


poses = st.builds(_pose, x=st.floats(-0.8, 0.8), y=st.floats(-0.6, 0.6), z=st.floats(0.8, 1.7),
                  roll=st.floats(-0.4, 0.4), pitch=st.floats(-0.4, 0.4),
                  yaw=st.floats(-0.6, 0.6))


@settings(max_examples=25)
@given(pose=poses, seed=st.integers(0, 2**32 - 1))
def test_pose_from_shuffled_names_with_unknown_cable(pose, seed):
    """IK lengths in any name order, plus an unknown name, give the pose back."""
    rng = np.random.default_rng(seed)
    lengths = ROBOT.lengths(pose)
    order = rng.permutation(8)
    names = [NAMES[i] for i in order] + ["spare"]
    positions = list(lengths[order]) + [float("nan")]
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(names, positions, stamp_ns=STAMP0)
    assert isinstance(result, Estimate), result
    q_true, t_true = dq.to_quaternion_translation(pose)
    np.testing.assert_allclose(result.position, t_true, atol=1e-9)
    assert np.linalg.norm(_rotation_vector_world(q_true, result.orientation)) < 1e-9
    assert not result.degraded and result.cables_used.all()
    assert result.twist is None and result.force is None
    assert result.stamp_ns == STAMP0


def test_twist_from_velocities_matches_matrix_derivative():
    """φ by least squares through Λ (eq. 67) equals the twist of d/dt T = T [w×, v] (eq. 29)."""
    w_true, v_true = np.array([0.2, -0.3, 0.5]), np.array([0.4, 0.1, -0.2])
    phi = dq.twist_from_velocities(w_true, v_true)
    start = _pose()

    def pose_at(t):
        return dq.multiply(start, dq.exp(t * phi))

    h = 1e-6
    matrix_rate = (dq.to_matrix(pose_at(h)) - dq.to_matrix(pose_at(-h))) / (2 * h)
    body = np.linalg.inv(dq.to_matrix(start)) @ matrix_rate
    w_matrix = np.array([body[2, 1], body[0, 2], body[1, 0]])
    np.testing.assert_allclose(w_matrix, w_true, atol=1e-7)
    np.testing.assert_allclose(body[:3, 3], v_true, atol=1e-7)
    rates = (ROBOT.lengths(pose_at(h)) - ROBOT.lengths(pose_at(-h))) / (2 * h)
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES[::-1], ROBOT.lengths(start)[::-1], rates[::-1],
                               stamp_ns=STAMP0)
    assert isinstance(result, Estimate)
    assert result.twist_source == "velocity"
    np.testing.assert_allclose(result.angular_velocity, w_true, atol=1e-6)
    np.testing.assert_allclose(result.linear_velocity, v_true, atol=1e-6)


@pytest.mark.parametrize("source", ["auto", "poses"])
def test_twist_from_consecutive_poses_for_constant_twist(source):
    """For η(t) = η0 exp(tφ) the pose-difference twist equals φ (log of Theorem 3)."""
    w_true, v_true = np.array([-0.4, 0.2, 0.7]), np.array([0.3, -0.5, 0.1])
    phi = dq.twist_from_velocities(w_true, v_true)
    start = _pose()
    estimator = CableStateEstimator(ROBOT, _settings(twist_source=source))
    dt_ns = 1_000_000
    results = []
    for k in range(5):
        pose = dq.multiply(start, dq.exp(k * dt_ns * 1e-9 * phi))
        # velocities given only to show that "poses" ignores them (wrong on purpose)
        velocities = np.zeros(8) if source == "poses" else ()
        results.append(estimator.process(NAMES, ROBOT.lengths(pose), velocities,
                                         stamp_ns=STAMP0 + k * dt_ns))
    assert results[0].twist is None
    assert results[0].twist_covariance[0, 0] > 1e3
    for result in results[1:]:
        assert result.twist_source == "poses"
        np.testing.assert_allclose(result.angular_velocity, w_true, atol=1e-5)
        np.testing.assert_allclose(result.linear_velocity, v_true, atol=1e-5)


def test_twist_from_poses_inverts_exp():
    """twist_from_poses(η, η exp(Δt φ), Δt) = φ for a large rotation."""
    phi = dq.twist_from_velocities(np.array([1.5, -2.0, 0.5]), np.array([0.3, 0.2, -1.0]))
    start = _pose()
    np.testing.assert_allclose(
        twist_from_poses(start, dq.multiply(start, dq.exp(0.5 * phi)), 0.5), phi, atol=1e-12)


def test_velocity_source_without_velocities_has_no_twist():
    estimator = CableStateEstimator(ROBOT, _settings(twist_source="velocity"))
    estimator.process(NAMES, ROBOT.lengths(_pose()), stamp_ns=STAMP0)
    result = estimator.process(NAMES, ROBOT.lengths(_pose(x=0.11)), stamp_ns=STAMP0 + 1000)
    assert isinstance(result, Estimate) and result.twist is None


def test_wrench_matches_force_balance():
    """Force and torque at the platform origin (platform frame) from Σ t_i u_i."""
    pose = _pose()
    tensions = np.linspace(20.0, 90.0, 8)
    order = np.array([3, 1, 7, 0, 5, 2, 6, 4])
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process([NAMES[i] for i in order], ROBOT.lengths(pose)[order],
                               (), tensions[order], stamp_ns=STAMP0)
    q, t = dq.to_quaternion_translation(pose)
    rotation = dq.rotation_matrix_from_quaternion(q)
    attach = t + ROBOT.platform_anchors @ rotation.T
    pull = ROBOT.frame_anchors - attach
    pull /= np.linalg.norm(pull, axis=1, keepdims=True)
    body_forces = (tensions[:, None] * pull) @ rotation
    np.testing.assert_allclose(result.force, body_forces.sum(axis=0), atol=1e-9)
    np.testing.assert_allclose(
        result.torque, np.cross(ROBOT.platform_anchors, body_forces).sum(axis=0), atol=1e-9)


def test_degraded_solve_twist_over_used_cables_and_wrench_over_all():
    """One cable without a length: φ fits ℓ̇ over the other seven, the wrench uses all eight."""
    pose = _pose()
    w, v = np.array([0.05, -0.1, 0.2]), np.array([0.3, 0.1, -0.2])
    rates = ROBOT.jacobian(pose) @ dq.twist_from_velocities(w, v)
    rates[5] += 7.0  # the dropped cable's rate must not enter the fit
    tensions = np.linspace(20.0, 90.0, 8)
    lengths = ROBOT.lengths(pose)
    lengths[5] = float("nan")
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES, lengths, rates, tensions, stamp_ns=STAMP0)
    assert isinstance(result, Estimate) and result.degraded
    assert result.cables_used.tolist() == [k != 5 for k in range(8)]
    np.testing.assert_allclose(result.angular_velocity, w, atol=1e-8)
    np.testing.assert_allclose(result.linear_velocity, v, atol=1e-8)
    q, t = dq.to_quaternion_translation(pose)
    rotation = dq.rotation_matrix_from_quaternion(q)
    pull = ROBOT.frame_anchors - (t + ROBOT.platform_anchors @ rotation.T)
    pull /= np.linalg.norm(pull, axis=1, keepdims=True)
    body_forces = (tensions[:, None] * pull) @ rotation
    np.testing.assert_allclose(result.force, body_forces.sum(axis=0), atol=1e-8)
    np.testing.assert_allclose(
        result.torque, np.cross(ROBOT.platform_anchors, body_forces).sum(axis=0), atol=1e-8)


def test_pose_covariance_matches_propagated_length_noise():
    """σ² G Gᵀ, G = d(position, world rotation vector)/dℓ by central differences."""
    sigma = 0.002
    pose = _pose()
    lengths = ROBOT.lengths(pose)
    estimator = CableStateEstimator(ROBOT, _settings(cable_length_stddev=sigma))
    reference = estimator.process(NAMES, lengths, stamp_ns=STAMP0)
    h = 1e-6
    columns = []
    for i in range(8):
        outputs = []
        for sign in (1, -1):
            bumped = lengths.copy()
            bumped[i] += sign * h
            fresh = CableStateEstimator(ROBOT, _settings(initial_pose=pose))
            result = fresh.process(NAMES, bumped, stamp_ns=STAMP0)
            outputs.append(np.concatenate([
                result.position,
                _rotation_vector_world(reference.orientation, result.orientation)]))
        columns.append((outputs[0] - outputs[1]) / (2 * h))
    jacobian = np.array(columns).T
    expected = sigma ** 2 * jacobian @ jacobian.T
    np.testing.assert_allclose(reference.pose_covariance, expected,
                               atol=1e-6 * np.abs(expected).max())


def test_twist_covariance_matches_propagated_rate_noise():
    """σ_v² G Gᵀ in the order (vx, vy, vz, wx, wy, wz), G = d(v, w)/dℓ̇."""
    sigma = 0.01
    pose = _pose(yaw=0.8)
    lengths = ROBOT.lengths(pose)
    estimator = CableStateEstimator(ROBOT, _settings(cable_velocity_stddev=sigma))
    result = estimator.process(NAMES, lengths, np.zeros(8), stamp_ns=STAMP0)
    columns = []
    for i in range(8):
        rates = np.zeros(8)
        rates[i] = 1.0
        bumped = CableStateEstimator(ROBOT, _settings(initial_pose=pose)).process(
            NAMES, lengths, rates, stamp_ns=STAMP0)
        columns.append(np.concatenate([bumped.linear_velocity, bumped.angular_velocity]))
    jacobian = np.array(columns).T
    expected = sigma ** 2 * jacobian @ jacobian.T
    np.testing.assert_allclose(result.twist_covariance, expected,
                               atol=1e-9 * np.abs(expected).max())


def test_length_mismatch_and_duplicate_names_are_dropped():
    estimator = CableStateEstimator(ROBOT, _settings())
    lengths = ROBOT.lengths(_pose())
    result = estimator.process(NAMES, lengths[:7], stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.LENGTH_MISMATCH
    names = list(NAMES)
    names[3] = names[5]
    result = estimator.process(names, lengths, stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.DUPLICATE_NAMES
    assert names[5] in result.detail
    assert estimator.counts[DropReason.LENGTH_MISMATCH] == 1
    assert estimator.counts[DropReason.DUPLICATE_NAMES] == 1
    assert isinstance(estimator.process(NAMES, lengths, stamp_ns=STAMP0), Estimate)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0, 0.0])
def test_invalid_length_drops_that_cable(bad):
    pose = _pose()
    lengths = ROBOT.lengths(pose)
    lengths[2] = bad
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES, lengths, stamp_ns=STAMP0)
    assert isinstance(result, Estimate) and result.degraded
    assert not result.cables_used[2] and result.cables_used.sum() == 7
    np.testing.assert_allclose(result.position, dq.translation(pose), atol=1e-9)
    assert estimator.counts[Event.INVALID_LENGTH] == 1
    assert estimator.counts[Event.DEGRADED] == 1


def test_fewer_than_six_cables_is_dropped():
    lengths = ROBOT.lengths(_pose())
    lengths[[0, 4]] = np.nan
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES[:7], lengths[:7], stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.TOO_FEW_CABLES
    assert estimator.counts[Event.MISSING_CABLE] == 1
    assert estimator.counts[Event.INVALID_LENGTH] == 2


def test_residual_above_threshold_is_dropped_and_warm_start_kept():
    pose = _pose()
    estimator = CableStateEstimator(ROBOT, _settings(residual_threshold=1e-3))
    first = estimator.process(NAMES, ROBOT.lengths(pose), stamp_ns=STAMP0)
    assert isinstance(first, Estimate) and first.cold_start
    inconsistent = ROBOT.lengths(pose) + np.array([0.06, -0.06, 0.06, -0.06, 0, 0, 0, 0.03])
    result = estimator.process(NAMES, inconsistent, stamp_ns=STAMP0 + 1000)
    assert isinstance(result, Drop) and result.reason is DropReason.RESIDUAL_TOO_HIGH
    moved = _pose(x=0.12)
    after = estimator.process(NAMES, ROBOT.lengths(moved), stamp_ns=STAMP0 + 2000)
    assert isinstance(after, Estimate) and not after.cold_start
    assert after.twist_source == "poses"
    np.testing.assert_allclose(after.position, dq.translation(moved), atol=1e-9)


def test_solver_failure_after_one_cold_start_is_dropped():
    estimator = CableStateEstimator(ROBOT, _settings())
    assert isinstance(estimator.process(NAMES, ROBOT.lengths(_pose()), stamp_ns=STAMP0),
                      Estimate)
    estimator.update_settings(_settings(max_iterations=1))
    cold = estimator.counts[Event.COLD_START]
    far = _pose(x=-0.7, y=0.5, z=0.9, roll=-0.3, yaw=-0.5)
    result = estimator.process(NAMES, ROBOT.lengths(far), stamp_ns=STAMP0 + 1000)
    assert isinstance(result, Drop) and result.reason is DropReason.SOLVER_FAILED
    assert estimator.counts[Event.COLD_START] == cold + 1
    assert estimator.counts[DropReason.SOLVER_FAILED] == 1


def test_stamps_zero_duplicate_and_backwards():
    estimator = CableStateEstimator(ROBOT, _settings())
    lengths = ROBOT.lengths(_pose())
    result = estimator.process(NAMES, lengths, stamp_ns=0, fallback_stamp_ns=STAMP0)
    assert isinstance(result, Estimate) and result.stamp_ns == STAMP0
    assert estimator.counts[Event.ZERO_STAMP] == 1
    result = estimator.process(NAMES, lengths, stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.DUPLICATE_STAMP
    moving = estimator.process(NAMES, ROBOT.lengths(_pose(x=0.1001)), stamp_ns=STAMP0 + 1000)
    assert moving.twist is not None
    looped = estimator.process(NAMES, lengths, stamp_ns=STAMP0 - 5000)
    assert isinstance(looped, Estimate)
    assert estimator.counts[Event.STAMP_BACKWARDS] == 1
    assert looped.twist is None and looped.cold_start


def test_non_finite_velocity_or_effort_is_ignored_not_published():
    lengths = ROBOT.lengths(_pose())
    rates = np.zeros(8)
    rates[1] = np.nan
    efforts = np.full(8, 50.0)
    efforts[4] = np.inf
    estimator = CableStateEstimator(ROBOT, _settings(twist_source="velocity"))
    result = estimator.process(NAMES, lengths, rates, efforts, stamp_ns=STAMP0)
    assert isinstance(result, Estimate)
    assert result.twist is None and result.force is None
    assert estimator.counts[Event.VELOCITY_IGNORED] == 1
    assert estimator.counts[Event.EFFORT_IGNORED] == 1


def _replay_messages(count=150):
    """Messages along a path at 1 kHz with gaps, bad rows, a loop back and mixed fields."""
    rng = np.random.default_rng(7)
    messages = []
    for k in range(count):
        pose = _pose(x=0.002 * k, y=0.1 * math.sin(0.01 * k), yaw=0.003 * k)
        lengths = ROBOT.lengths(pose) + rng.normal(0, 1e-4, 8)
        if k % 17 == 3:
            lengths[k % 8] = np.nan
        if k == 20:
            lengths[:] = -1
        if k == 45:
            lengths += np.array([0.06, -0.06, 0.06, -0.06, 0, 0, 0, 0])
        stamp = STAMP0 + 1_000_000 * (k if k < 90 else k - 60)
        if k == 60:
            stamp = 0
        if k == 100:
            stamp -= 1_000_000
        names = NAMES if k % 5 else NAMES[::-1]
        messages.append((names if k != 110 else names[:7], lengths if k % 5 else lengths[::-1],
                         rng.normal(0, 0.01, 8) if k % 3 == 0 else (),
                         np.full(8, TENSION) if k % 4 else (), stamp, STAMP0 + 1_000_000 * k))
    return messages


def _assert_same(results, expected):
    """Equal bit for bit: the same compiled kernel produced both."""
    assert len(results) == len(expected)
    for got, want in zip(results, expected):
        assert type(got) is type(want)
        if isinstance(want, Drop):
            assert got.reason == want.reason
            continue
        assert got.stamp_ns == want.stamp_ns and got.twist_source == want.twist_source
        assert got.iterations == want.iterations and got.cold_start == want.cold_start
        for field in ("pose", "twist", "pose_covariance", "twist_covariance", "force",
                      "torque", "cables_used", "residuals"):
            a, b = getattr(got, field), getattr(want, field)
            assert (a is None) == (b is None), field
            if a is not None:
                np.testing.assert_array_equal(a, b, err_msg=field)


@pytest.mark.parametrize("source", TWIST_SOURCES)
def test_batch_equals_per_message_path(source):
    """estimate_batch gives the node's outputs, also when called in chunks."""
    messages = _replay_messages()
    single = CableStateEstimator(ROBOT, _settings(twist_source=source))
    expected = [single.process(*message) for message in messages]
    estimator = CableStateEstimator(ROBOT, _settings(twist_source=source))
    results = []
    for chunk in (messages[:70], messages[70:]):
        part, counts = estimate_batch(ROBOT, None, *zip(*chunk), estimator=estimator)
        results += part
    _assert_same(results, expected)
    assert counts == single.counts
    assert sum(isinstance(r, Drop) for r in results) >= 4


def _stream_arrays(messages):
    """Lay messages out as the arrays of a decoded bag (cdpr_dq.bags.reader.JointStates)."""
    names = sorted({tuple(m[0]) for m in messages})
    width = max(max(len(m[1]), len(m[2]), len(m[3])) for m in messages)

    def table(k):
        values = np.full((len(messages), width), np.nan)
        for row, message in enumerate(messages):
            values[row, :len(message[k])] = message[k]
        return values, np.array([len(m[k]) for m in messages])

    return (names, np.array([names.index(tuple(m[0])) for m in messages]), *table(1),
            *table(2), *table(3), np.array([m[4] for m in messages]),
            np.array([m[5] for m in messages]))


@pytest.mark.parametrize("source", TWIST_SOURCES)
def test_stream_equals_per_message_path_bit_for_bit(source):
    """process_stream (one kernel call for a whole replay block) is process() N times."""
    messages = _replay_messages()
    single = CableStateEstimator(ROBOT, _settings(twist_source=source))
    expected = [single.process(*message) for message in messages]
    streamed = CableStateEstimator(ROBOT, _settings(twist_source=source))
    arrays = _stream_arrays(messages)
    first = streamed.process_stream(*(a[:70] if k else a for k, a in enumerate(arrays)))
    rest = streamed.process_stream(*(a[70:] if k else a for k, a in enumerate(arrays)))
    status = np.concatenate([first.status, rest.status])
    published = [k for k, e in enumerate(expected) if isinstance(e, Estimate)]
    assert np.flatnonzero(status == 0).tolist() == published
    for k, want in enumerate(expected):
        if isinstance(want, Drop):
            assert StreamEstimates.drop_reason(status[k]) == want.reason
    for block, offset in ((first, 0), (rest, 70)):
        for row, k in enumerate(block.rows):
            want = expected[k + offset]
            np.testing.assert_array_equal(block.pose[row], want.pose)
            np.testing.assert_array_equal(block.pose_covariance[row], want.pose_covariance)
            np.testing.assert_array_equal(block.twist_covariance[row], want.twist_covariance)
            assert block.stamps[row] == want.stamp_ns
            assert block.has_twist[row] == (want.twist is not None)
            if want.twist is not None:
                np.testing.assert_array_equal(block.twist[row], want.twist)
            if want.force is not None:
                np.testing.assert_array_equal(block.force[row], want.force)
    assert streamed.counts == single.counts


def test_singular_jacobian_is_dropped_not_published():
    """Collinear platform anchors leave the roll about them unobservable: ΛᵀΛ is singular."""
    line = np.array([[x, 0.0, 0.0] for x in (-0.15, -0.1, -0.05, 0.05, 0.1, 0.15, 0.12, -0.12)])
    robot = CableRobot(cable_names=NAMES, frame_anchors=ROBOT.frame_anchors,
                       platform_anchors=line)
    assert np.linalg.matrix_rank(robot.jacobian(_pose(roll=0, pitch=0, yaw=0))) == 5
    lengths = robot.lengths(_pose(roll=0, pitch=0, yaw=0))
    results, counts = estimate_batch(robot, _settings(), [NAMES] * 3, [lengths] * 3,
                                     stamps_ns=[STAMP0, STAMP0 + 1, STAMP0 + 2])
    assert [r.reason for r in results] == [DropReason.NON_FINITE_OUTPUT] * 3
    assert all("singular" in r.detail for r in results)
    assert counts[DropReason.NON_FINITE_OUTPUT] == 3


@pytest.mark.parametrize("field,value", [
    ("tolerance", 0.0), ("tolerance", float("nan")), ("max_iterations", 0),
    ("max_iterations", 2.5), ("residual_threshold", -1.0), ("cable_length_stddev", 0.0),
    ("cable_velocity_stddev", float("inf")), ("twist_source", "magic"),
    ("initial_pose", np.zeros(3)),
])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EstimatorSettings(**{field: value})


def test_initial_pose_from_ros_order():
    pose = EstimatorSettings.pose_from_xyz_quaternion([0.1, 0.2, 1.0, 0.0, 0.0, 0.0, 2.0])
    np.testing.assert_allclose(pose, dq.from_quaternion_translation(
        np.array([1.0, 0, 0, 0]), np.array([0.1, 0.2, 1.0])))
    with pytest.raises(ValueError, match="initial_pose"):
        EstimatorSettings.pose_from_xyz_quaternion([0, 0, 0, 0, 0, 0, 0])


@pytest.mark.parametrize("length", [1e154, 1e200, 1.7e308])
def test_huge_lengths_are_never_published_non_finite(length):
    """
    Issue 15 item 7: lengths that square to infinity are unusable, like infinite ones.

    All of them leave no cable (dropped as too_few_cables); one costs its own cable only.
    """
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES, np.full(8, length), stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.TOO_FEW_CABLES
    lengths = ROBOT.lengths(_pose())
    lengths[3] = length
    result = estimator.process(NAMES, lengths, stamp_ns=STAMP0 + 1)
    assert isinstance(result, Estimate)
    _assert_finite(result)
    assert not result.cables_used[3] and result.residual_rms <= 1e-9
    good = estimator.process(NAMES, ROBOT.lengths(_pose()), stamp_ns=STAMP0 + 2)
    assert isinstance(good, Estimate)
    np.testing.assert_allclose(good.position, dq.translation(_pose()), atol=1e-9)


def test_none_velocities_and_efforts_are_empty_and_bad_arguments_change_nothing():
    """
    Issue 15 item 9: None is an empty field; a bad argument raises before the stamp is used.

    Before, ``velocities=None`` raised TypeError after the stamp was taken, so the retry of
    the same message was dropped as a duplicate stamp.
    """
    lengths = ROBOT.lengths(_pose())
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES, lengths, None, None, stamp_ns=STAMP0)
    assert isinstance(result, Estimate) and result.force is None
    for bad in (dict(velocities=["fast"] * 8), dict(efforts=[[1.0, 2.0]] * 8),
                dict(positions="eight")):
        arguments = {"positions": lengths, "stamp_ns": STAMP0 + 1, **bad}
        with pytest.raises((TypeError, ValueError)):
            estimator.process(NAMES, **arguments)
    retry = estimator.process(NAMES, lengths, None, None, stamp_ns=STAMP0 + 1)
    assert isinstance(retry, Estimate) and retry.stamp_ns == STAMP0 + 1
    assert DropReason.DUPLICATE_STAMP not in estimator.counts


class _CountedName(str):
    """A cable name that counts the comparisons made with it (list.count makes n per call)."""

    comparisons = 0

    def __eq__(self, other):
        _CountedName.comparisons += 1
        return str.__eq__(self, other)

    __hash__ = str.__hash__


def test_duplicate_names_are_found_in_linear_time():
    """
    Issue 15 item 3: 10,000 names with one duplicate, each compared a bounded number of times.

    ``names.count(name)`` per name (the bug: 4.9 s for 10,000 names) makes 10⁸ comparisons;
    a dictionary pass makes about one per hash collision.
    """
    from cdpr_dq.estimation.estimator import _layout
    count = 10_000
    names = [_CountedName(f"joint_{k}") for k in range(count)]
    names[7_777] = _CountedName("joint_1234")
    names[3] = _CountedName("c4")
    _CountedName.comparisons = 0
    layout = _layout(NAMES, tuple(names))
    assert _CountedName.comparisons <= 2 * count
    assert layout.repeated == ("joint_1234",) and layout.count == count
    assert layout.columns.tolist() == [-1, -1, -1, 3, -1, -1, -1, -1]


def test_too_many_names_are_dropped_before_any_work():
    """Issue 15 item 3: more than 16 names per robot cable drop first, then nothing changes."""
    from cdpr_dq.estimation.estimator import MAX_NAMES_PER_CABLE
    limit = MAX_NAMES_PER_CABLE * ROBOT.n
    lengths = ROBOT.lengths(_pose())
    extra = [f"unknown_{k}" for k in range(10_000)]
    estimator = CableStateEstimator(ROBOT, _settings())
    # Positions that would not even parse: the count is checked before them.
    result = estimator.process([*NAMES, *extra], "not numbers", stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.TOO_MANY_NAMES
    assert "10008 names" in result.detail
    result = estimator.process([*NAMES, *extra[:limit - 7]],
                               np.concatenate([lengths, np.ones(limit - 7)]), stamp_ns=STAMP0)
    assert isinstance(result, Drop) and result.reason is DropReason.TOO_MANY_NAMES
    # At the limit the message is processed, with the same stamp (not consumed above).
    result = estimator.process([*NAMES, *extra[:limit - 8]],
                               np.concatenate([lengths, np.ones(limit - 8)]), stamp_ns=STAMP0)
    assert isinstance(result, Estimate) and result.stamp_ns == STAMP0
    np.testing.assert_allclose(result.position, dq.translation(_pose()), atol=1e-9)
    assert estimator.counts[DropReason.TOO_MANY_NAMES] == 2
    assert DropReason.DUPLICATE_STAMP not in estimator.counts


def _assert_finite(result: Estimate) -> None:
    """Assert that every number of a published estimate is finite."""
    for field in ("pose", "position", "orientation", "twist", "angular_velocity",
                  "linear_velocity", "pose_covariance", "twist_covariance", "force", "torque",
                  "residual_rms", "condition", "residuals", "tensions", "solve_time_s"):
        value = getattr(result, field)
        if value is not None:
            assert np.all(np.isfinite(value)), (field, value)


LAST_STAMP = (2**31 - 1) * 1_000_000_000 + 999_999_999
"""The latest builtin_interfaces/Time (int32 seconds, nanoseconds below 1e9), ns."""

_FUZZ_NAMES = [*NAMES, "c9", "", "c1 ", "C1", "cable_1", "\u00e9", "c1\x00"]
_FUZZ_FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e-3, 1e-3), st.sampled_from([0.0, -0.0, 1e-300, 1e154, 1.7e308, 5e-324]))


@st.composite
def _fuzzed_message(draw):
    """One JointState as a hostile or broken publisher sends it, often nearly valid."""
    pose = _pose(**draw(st.fixed_dictionaries({
        "x": st.floats(-0.8, 0.8), "y": st.floats(-0.6, 0.6), "z": st.floats(0.8, 1.7),
        "yaw": st.floats(-0.6, 0.6)})))
    lengths = dict(zip(NAMES, ROBOT.lengths(pose)))
    kind = draw(st.sampled_from(["robot"] * 4 + ["shuffled", "random", "random", "many"]))
    if kind == "many":
        names = [*NAMES, *(f"x{k}" for k in range(draw(st.integers(121, 200))))]
    elif kind == "random":
        names = draw(st.lists(st.sampled_from(_FUZZ_NAMES), max_size=14))
    else:
        names = list(NAMES) if kind == "robot" else draw(st.permutations(_FUZZ_NAMES))
    positions = [lengths.get(name, 1.0) for name in names]
    for _ in range(draw(st.integers(0, 3))):
        if positions:
            k = draw(st.integers(0, len(positions) - 1))
            positions[k] = draw(_FUZZ_FLOATS) + (positions[k] if draw(st.booleans()) else 0.0)
    shape = draw(st.sampled_from(["same"] * 6 + ["short", "long"]))
    if shape == "short":
        positions = positions[:-1]
    elif shape == "long":
        positions = [*positions, 1.0]
    if draw(st.booleans()):
        positions = None if not positions and draw(st.booleans()) else positions

    def field(width):
        choice = draw(st.sampled_from(["none", "empty", "zeros", "random", "wrong"]))
        if choice == "none":
            return None
        if choice == "empty":
            return []
        if choice == "zeros":
            return [0.0] * width
        if choice == "wrong":
            return [1.0] * draw(st.integers(0, width + 2))
        return draw(st.lists(_FUZZ_FLOATS, min_size=width, max_size=width))

    width = len(names)
    stamp = draw(st.sampled_from(["next", "same", "zero", "back", "huge"]))
    return names, positions, field(width), field(width), stamp


@pytest.mark.filterwarnings('error')
@settings(max_examples=100, derandomize=True, deadline=None)
@given(messages=st.lists(_fuzzed_message(), min_size=1, max_size=12),
       fault_isolation=st.booleans(), twist_source=st.sampled_from(TWIST_SOURCES))
def test_fuzzed_messages_never_raise_never_publish_non_finite_or_above_the_bound(
        messages, fault_isolation, twist_source):
    """
    The issue 15 campaign, seeded and bounded: hostile JointState fields through process().

    No exception and no numpy RuntimeWarning; every published estimate finite, within
    residual_threshold, on at least six cables (excluded ones among the unused); every drop
    counted once under its reason.
    """
    settings_ = _settings(fault_isolation=fault_isolation, twist_source=twist_source)
    estimator = CableStateEstimator(ROBOT, settings_)
    stamp_ns, drops = STAMP0, []
    for names, positions, velocities, efforts, stamp in messages:
        stamp_ns = {"next": stamp_ns + 10_000_000, "same": stamp_ns, "zero": 0,
                    "back": max(1, stamp_ns - 10_000_000), "huge": LAST_STAMP}[stamp]
        result = estimator.process(names, positions, velocities, efforts, stamp_ns,
                                   fallback_stamp_ns=STAMP0)
        if isinstance(result, Drop):
            assert result.reason in DropReason and result.detail
            assert "\n" not in result.detail
            drops.append(result.reason)
            continue
        _assert_finite(result)
        assert result.residual_rms <= settings_.residual_threshold
        assert result.cables_used.sum() >= 6
        assert result.degraded == (result.cables_used.sum() < ROBOT.n)
        assert not any(result.cables_used[k] for k in result.excluded_cables)
        assert fault_isolation or not result.excluded_cables
        assert abs(np.sum(result.orientation ** 2) - 1.0) < 1e-9
        if stamp != "zero":
            stamp_ns = result.stamp_ns
    counts = estimator.counts
    for reason in DropReason:
        assert counts[reason] == drops.count(reason), reason


def test_a_failed_sensor_costs_its_cable_only_and_the_stream_path_agrees():
    """
    Issue 15 item 2: NaN length and NaN velocity on one cable, 200 messages.

    The old vectorized replay dropped half of them as non_finite_output (NaN × 0 in the
    velocity twist). Every message is published, degraded, with the velocity twist of the
    other seven cables, and process_stream (replay) gives the same, bit for bit.
    """
    messages = []
    for k in range(200):
        pose = _pose(x=0.001 * k, yaw=0.002 * k)
        lengths = ROBOT.lengths(pose)
        rates = (ROBOT.lengths(_pose(x=0.001 * k + 1e-6, yaw=0.002 * k + 2e-6))
                 - ROBOT.lengths(_pose(x=0.001 * k - 1e-6, yaw=0.002 * k - 2e-6))) / 2e-6
        lengths[5] = rates[5] = np.nan
        messages.append((NAMES, lengths, rates, (), STAMP0 + 1_000_000 * k, 0))
    node = CableStateEstimator(ROBOT, _settings())
    expected = [node.process(*message) for message in messages]
    assert all(isinstance(e, Estimate) and e.degraded and not e.cables_used[5]
               and e.twist_source == "velocity" for e in expected)
    # ℓ̇ = Λφ (eq. 67): the twist reproduces the seven healthy cables' rates.
    rows = np.arange(8) != 5
    rates = ROBOT.jacobian(_pose(x=0.1, yaw=0.2))[rows] @ expected[100].twist
    np.testing.assert_allclose(rates, messages[100][2][rows], atol=1e-7)
    assert node.counts[Event.VELOCITY_IGNORED] == 0
    replay = CableStateEstimator(ROBOT, _settings()).process_stream(*_stream_arrays(messages))
    assert replay.rows.tolist() == list(range(200))
    for row, want in enumerate(expected):
        np.testing.assert_array_equal(replay.pose[row], want.pose)
        np.testing.assert_array_equal(replay.twist[row], want.twist)
        np.testing.assert_array_equal(replay.twist_covariance[row], want.twist_covariance)


@pytest.mark.parametrize("value", [1e300, 1.7e308])
def test_huge_rates_and_efforts_cost_the_twist_and_wrench_not_the_pose(value):
    lengths = ROBOT.lengths(dq.from_translation(np.array([0.1, -0.2, 1.3])))
    rates = np.zeros(ROBOT.n)
    rates[3] = value
    estimator = CableStateEstimator(ROBOT, EstimatorSettings(twist_source="velocity"))
    result = estimator.process(ROBOT.cable_names, lengths, rates, (), 1)
    assert isinstance(result, Estimate) and result.twist is None
    assert np.all(np.isfinite(result.twist_covariance))
    assert estimator.counts[Event.VELOCITY_IGNORED] == 1
    efforts = np.full(ROBOT.n, 40.0)
    efforts[3] = value
    estimator = CableStateEstimator(ROBOT)
    result = estimator.process(ROBOT.cable_names, lengths, (), efforts, 1)
    assert isinstance(result, Estimate) and result.force is None and result.tensions is None
    assert estimator.counts[Event.EFFORT_IGNORED] == 1


def test_an_absurd_length_costs_its_cable_only():
    pose = dq.from_translation(np.array([0.1, -0.2, 1.3]))
    lengths = ROBOT.lengths(pose)
    lengths[5] = 1e155
    estimator = CableStateEstimator(ROBOT, EstimatorSettings(initial_pose=pose))
    result = estimator.process(ROBOT.cable_names, lengths, (), (), 1)
    assert isinstance(result, Estimate) and result.degraded and not result.cables_used[5]
    np.testing.assert_allclose(result.position, [0.1, -0.2, 1.3], atol=1e-9)
    assert estimator.counts[Event.INVALID_LENGTH] == 1


def test_estimate_fields_are_read_once_and_cannot_be_changed():
    """An Estimate's lazily read fields: stable across reads, consistent, immutable."""
    import dataclasses
    pose = _pose()
    lengths = ROBOT.lengths(pose)
    rates = np.full(len(NAMES), 0.01)
    estimator = CableStateEstimator(ROBOT, _settings())
    result = estimator.process(NAMES, lengths, rates, np.full(len(NAMES), TENSION), STAMP0)
    assert isinstance(result, Estimate)
    for name in Estimate.FIELDS:
        first = getattr(result, name)
        assert getattr(result, name) is first          # read once, then kept
    np.testing.assert_array_equal(result.pose[:4], result.orientation)
    np.testing.assert_array_equal(2.0 * result.twist[:3], result.angular_velocity)
    np.testing.assert_array_equal(2.0 * result.twist[3:], result.linear_velocity)
    np.testing.assert_array_equal(result.tensions, np.full(len(NAMES), TENSION))
    assert result.twist_source == "velocity" and result.stamp_ns == STAMP0
    assert result.cables_used.all() and result.excluded_cables == () == result.suspected_cables
    for name in ("pose", "residual_rms", "anything"):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(result, name, 0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        del result.pose
    assert repr(result).startswith("Estimate(stamp_ns=1700000000000000000, pose=array(")


def _serialized(names, positions, velocities, efforts, stamp_ns) -> bytes:
    """Return the little-endian CDR bytes of one JointState (rosbags' serializer, via cdr)."""
    def row(values):
        return None if values is None or len(values) == 0 else np.array([values], dtype=float)

    positions = np.zeros((1, 0)) if positions is None else np.array([positions], dtype=float)
    return bytes(cdr.serialize_joint_states(names, np.array([stamp_ns]), positions,
                                            row(velocities), row(efforts))[0])


def _assert_same_result(expected, result) -> None:
    """Assert two results of one message are the same, bit for bit (but the solve time)."""
    assert type(result) is type(expected)
    if isinstance(expected, Drop):
        assert (result.reason, result.stamp_ns, result.detail) == \
            (expected.reason, expected.stamp_ns, expected.detail)
        return
    for name in Estimate.FIELDS:
        if name != "solve_time_s":
            value, wanted = getattr(result, name), getattr(expected, name)
            assert (value is None) == (wanted is None), name
            assert wanted is None or np.array_equal(value, wanted), name


def _replay_serialization(estimate: Estimate) -> tuple:
    """Return fk_node's four outputs of ``estimate`` as the replay serializes them."""
    stamp = np.array([estimate.stamp_ns])
    twist = np.zeros(6) if estimate.twist is None else cdr.twist_values(estimate.twist)
    pose = cdr.pose_values(estimate.position, estimate.orientation)
    values = (pose, twist, cdr.odometry_values(pose, estimate.pose_covariance, twist,
                                               estimate.twist_covariance),
              cdr.wrench_values(np.zeros(3) if estimate.force is None else estimate.force,
                                np.zeros(3) if estimate.torque is None else estimate.torque))
    frames = (["world"], ["platform"], ["world", "platform"], ["platform"])
    return tuple(bytes(cdr.serialize_fixed(cdr.fixed_layout(strings, len(value)), stamp,
                                           value[None])[0])
                 for strings, value in zip(frames, values))


def _serializable_stamp(stamp_ns: int, kind: str) -> int:
    """Return the stamp after ``stamp_ns`` of a fuzzed message's ``kind``, at most LAST_STAMP."""
    # Capped: a JointState cannot carry a stamp beyond LAST_STAMP.
    return {"next": min(stamp_ns + 10_000_000, LAST_STAMP), "same": stamp_ns, "zero": 0,
            "back": max(1, stamp_ns - 10_000_000), "huge": LAST_STAMP}[kind]


@settings(max_examples=60, derandomize=True, deadline=None)
@given(messages=st.lists(_fuzzed_message(), min_size=1, max_size=12),
       fault_isolation=st.booleans(), twist_source=st.sampled_from(TWIST_SOURCES))
def test_serialized_path_equals_process_and_writes_the_replays_bytes(
        messages, fault_isolation, twist_source):
    """
    process_serialized on the CDR bytes of the fuzzed messages: what process() gives.

    The same results bit for bit, the same counts, and a published estimate's four outputs
    byte for byte those the replay's bulk serializer (checked against rosbags in
    test_bag.py) writes of its fields. Names and array lengths change between messages, so
    the decoder learns new layouts on the way.
    """
    settings_ = _settings(fault_isolation=fault_isolation, twist_source=twist_source)
    plain = CableStateEstimator(ROBOT, settings_)
    serialized = CableStateEstimator(ROBOT, settings_)
    decoder, outputs = cdr.JointStateDecoder(), cdr.EstimateMessages("world", "platform")
    stamp_ns = STAMP0
    for names, positions, velocities, efforts, stamp in messages:
        stamp_ns = _serializable_stamp(stamp_ns, stamp)
        expected = plain.process(names, positions, velocities, efforts, stamp_ns,
                                 fallback_stamp_ns=STAMP0)
        raw = _serialized(names, positions, velocities, efforts, stamp_ns)
        result = serialized.process_serialized(raw, decoder, STAMP0, outputs)
        _assert_same_result(expected, result)
        if isinstance(result, Estimate):
            sent = outputs.serialized()
            wanted = _replay_serialization(expected)
            assert sent[0] == wanted[0] and sent[2] == wanted[2]
            assert sent[1] == (wanted[1] if expected.twist is not None else None)
            assert sent[3] == (wanted[3] if expected.force is not None else None)
        if stamp != "zero" and isinstance(expected, Estimate):
            stamp_ns = expected.stamp_ns
    assert serialized.counts == plain.counts


def test_bytes_the_kernel_cannot_read_raise_before_anything_changes():
    """Big-endian CDR and garbage raise for the caller's fallback; the state stays as it was."""
    estimator, reference = CableStateEstimator(ROBOT), CableStateEstimator(ROBOT)
    decoder = cdr.JointStateDecoder()
    lengths = ROBOT.lengths(_pose())
    first = _serialized(NAMES, lengths, None, None, STAMP0)
    _assert_same_result(reference.process(NAMES, lengths, (), (), STAMP0),
                        estimator.process_serialized(first, decoder))
    big_endian = b"\x00\x00" + first[2:]
    for raw in (big_endian, b"", b"\x00\x01\x00\x00", first[:40], bytes(range(200))):
        with pytest.raises((ValueError, struct.error, UnicodeDecodeError)):
            estimator.process_serialized(raw, decoder)
    assert estimator.counts == reference.counts
    later = ROBOT.lengths(_pose(x=0.12))
    _assert_same_result(reference.process(NAMES, later, (), (), STAMP0 + 1_000_000),
                        estimator.process_serialized(
                            _serialized(NAMES, later, None, None, STAMP0 + 1_000_000), decoder))


def _kernel_entries() -> tuple:
    """Return the per-message kernel compiled ahead of time and the JIT one, or skip."""
    status, module = aot.compiled_status()
    if module is None:
        pytest.skip(f"no kernel compiled ahead of time ({status}); test_aot.py says why")
    return module.estimate_message, kernel_estimation.estimate_message


@contextlib.contextmanager
def _kernel(entry):
    """Run the estimators of the block on the per-message kernel ``entry``."""
    used = estimator_module._estimate_message
    estimator_module._estimate_message = entry
    try:
        yield
    finally:
        estimator_module._estimate_message = used


@settings(max_examples=60, derandomize=True, deadline=None)
@given(messages=st.lists(_fuzzed_message(), min_size=1, max_size=12),
       fault_isolation=st.booleans(), twist_source=st.sampled_from(TWIST_SOURCES))
def test_the_kernel_compiled_ahead_of_time_equals_the_jit_bit_for_bit(
        messages, fault_isolation, twist_source):
    """
    The fuzzed messages through both builds of the per-message kernel: the same results.

    Every other message through process() and the rest as CDR bytes, so both entry paths
    run; results, counts and every serialized output byte for byte.
    """
    settings_ = _settings(fault_isolation=fault_isolation, twist_source=twist_source)
    runs = [(entry, CableStateEstimator(ROBOT, settings_), cdr.JointStateDecoder(),
             cdr.EstimateMessages("world", "platform")) for entry in _kernel_entries()]
    stamp_ns = STAMP0
    for k, (names, positions, velocities, efforts, stamp) in enumerate(messages):
        stamp_ns = _serializable_stamp(stamp_ns, stamp)
        outcomes = []
        for entry, estimator, decoder, outputs in runs:
            with _kernel(entry):
                if k % 2:
                    result = estimator.process_serialized(
                        _serialized(names, positions, velocities, efforts, stamp_ns), decoder,
                        STAMP0, outputs)
                else:
                    result = estimator.process(names, positions, velocities, efforts, stamp_ns,
                                               STAMP0, outputs)
            outcomes.append((result, bytes(outputs.bytes)))
        _assert_same_result(outcomes[0][0], outcomes[1][0])
        assert outcomes[0][1] == outcomes[1][1]
        if stamp != "zero" and isinstance(outcomes[0][0], Estimate):
            stamp_ns = outcomes[0][0].stamp_ns
    assert runs[0][1].counts == runs[1][1].counts


@pytest.mark.parametrize("tensions", [False, True], ids=["elasto-geometric", "tensions"])
def test_the_compiled_kernel_equals_the_jit_on_cogiros_full_cable_model(tensions):
    """Pulleys, winch scales and elastic cables (CoGiRo): 150 noisy readings, both builds."""
    robot = CableRobot.from_yaml(config_path("cogiro.yaml"))
    rng = np.random.default_rng(7)
    steps = np.linspace(0.0, 1.0, 150)
    poses = dq.from_quaternion_translation(
        dq.quaternion_from_rpy(0.1 * steps, -0.05 * steps, 0.3 * steps),
        np.stack([0.5 * steps - 0.2, 0.3 * steps, 1.5 + 0.5 * steps], axis=-1))
    load = np.full((len(steps), robot.n), 600.0)
    readings = robot.winch_readings(poses, load) + rng.normal(0.0, 1e-3, (len(steps), robot.n))
    results = []
    for entry in _kernel_entries():
        estimator = CableStateEstimator(robot, _settings(initial_pose=poses[0]))
        with _kernel(entry):
            results.append([estimator.process(robot.cable_names, readings[k], (),
                                              load[k] if tensions else (), STAMP0 + k * 10**6)
                            for k in range(len(steps))])
        results[-1].append(estimator.counts)
    assert results[0][-1] == results[1][-1]
    assert sum(isinstance(result, Estimate) for result in results[0][:-1]) > 100
    for compiled, jitted in zip(results[0][:-1], results[1][:-1]):
        _assert_same_result(compiled, jitted)
