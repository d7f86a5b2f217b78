"""
Fault isolation: a cable whose length jumps is excluded, and only when the geometry says so.

The independent construction is the linearized least-squares fit: Λ by central differences
of the robot's inverse kinematics, and for each candidate cable the χ² left after removing it
(numpy's lstsq on the other rows). It says, before the estimator runs, whether a jump on a
cable can be told apart from one on any other cable at that pose; the tests pick their poses
with it and then check that the kernel's nonlinear search agrees.
"""

import math
from statistics import NormalDist

import numpy as np
import pytest

from cdpr_dq.estimation import chi2
from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.estimator import (CableStateEstimator, Estimate, EstimatorSettings, Event,
                                          fault_bounds, fault_quantile)
from cdpr_dq.kernel import estimation as kernel
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot
from test_estimator import _stream_arrays

LAB = CableRobot.from_yaml(config_path("lab_frame.yaml"))
SIGMA = 1e-4
Z = fault_quantile(EstimatorSettings())


def _jacobian(robot, pose, h=1e-6):
    """Λ (n, 6) by central differences of the lengths along the body twist (eq. 66)."""
    columns = []
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        columns.append((robot.lengths(dq.multiply(pose, dq.exp(step)))
                        - robot.lengths(dq.multiply(pose, dq.exp(-step)))) / (2 * h))
    return np.stack(columns, axis=1)


def _chi2_without(jacobian, misfit, left_out):
    """Return the χ² (in σ units) of the linear fit of ``misfit`` without rows ``left_out``."""
    keep = [i for i in range(len(misfit)) if i not in left_out]
    rows, values = jacobian[keep], misfit[keep]
    solution = np.linalg.lstsq(rows, values, rcond=None)[0]
    rest = values - rows @ solution
    return float(rest @ rest) / SIGMA ** 2


def _gap(robot, pose, faults, jump):
    """Return (best single candidate, χ² gap to the runner-up) of jumps on ``faults``."""
    misfit = np.zeros(robot.n)
    misfit[list(faults)] = jump
    jacobian = _jacobian(robot, pose)
    chi2 = np.array([_chi2_without(jacobian, misfit, (i,)) for i in range(robot.n)])
    order = np.argsort(chi2)
    return int(order[0]), float(chi2[order[1]] - chi2[order[0]])


def _poses(robot, count=40, seed=3):
    rng = np.random.default_rng(seed)
    low, high = np.asarray(robot.workspace_min), np.asarray(robot.workspace_max)
    for _ in range(count):
        rotation = dq.quaternion_from_rpy(*rng.uniform(-0.2, 0.2, 3))
        position = low + rng.uniform(0.2, 0.8, 3) * (high - low)
        yield dq.from_quaternion_translation(rotation, position)


def _estimator(pose, **settings):
    return CableStateEstimator(LAB, EstimatorSettings(cable_length_stddev=SIGMA,
                                                      initial_pose=pose, **settings))


def _noise(seed, n):
    return np.random.default_rng(seed).normal(0.0, SIGMA, n)


def test_fault_test_bounds_are_the_exact_chi2_quantiles():
    bounds = fault_bounds(EstimatorSettings())
    # Two degrees of freedom: χ² is exponential, the 1 − p quantile is −2 ln p.
    assert bounds[1] == pytest.approx(-2.0 * math.log(1e-9), rel=1e-10)
    # One: the square of the two-sided normal quantile.
    assert bounds[0] == pytest.approx(NormalDist().inv_cdf(1 - 0.5e-9) ** 2, rel=1e-7)
    assert Z == pytest.approx(5.9978, abs=1e-4)
    assert fault_quantile(EstimatorSettings(fault_isolation=False)) == 0.0


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 11, 40])
def test_chi2_survival_matches_a_monte_carlo_tail(dof):
    samples = (np.random.default_rng(dof).normal(size=(400_000, dof)) ** 2).sum(axis=1)
    for probability in (0.1, 1e-2, 1e-3):
        x = chi2.quantile(probability, dof)
        assert chi2.survival(x, dof) == pytest.approx(probability, rel=1e-9)
        share = (samples > x).mean()
        assert abs(share - probability) < 5 * math.sqrt(probability / samples.size)


def test_a_jump_on_one_cable_is_excluded_and_the_pose_is_that_of_the_rest():
    cable, jump = 2, 0.005
    pose = max(_poses(LAB), key=lambda p: _gap(LAB, p, (cable,), jump)[1])
    assert _gap(LAB, pose, (cable,), jump)[0] == cable
    assert _gap(LAB, pose, (cable,), jump)[1] > 4 * kernel.ISOLATION_MARGIN
    lengths = LAB.lengths(pose) + _noise(1, LAB.n)
    faulty = lengths.copy()
    faulty[cable] += jump
    estimator = _estimator(pose)
    result = estimator.process(LAB.cable_names, faulty, (), (), 1)
    assert isinstance(result, Estimate)
    assert result.excluded_cables == (cable,) and result.degraded
    assert not result.cables_used[cable] and result.cables_used.sum() == LAB.n - 1
    assert result.residuals[cable] == pytest.approx(-jump, abs=10 * SIGMA)
    assert estimator.counts[Event.FAULT_ISOLATED] == 1
    # The same message with that cable's length unknown is solved from the other seven.
    missing = lengths.copy()
    missing[cable] = np.nan
    reference = _estimator(pose).process(LAB.cable_names, missing, (), (), 1)
    np.testing.assert_allclose(result.position, reference.position, atol=1e-9)
    np.testing.assert_allclose(result.pose_covariance, reference.pose_covariance, rtol=1e-6,
                               atol=1e-18)
    np.testing.assert_allclose(np.delete(result.residuals, cable),
                               np.delete(reference.residuals, cable), atol=1e-9)


def test_without_fault_isolation_the_jump_biases_the_pose():
    cable, jump = 2, 0.005
    pose = max(_poses(LAB), key=lambda p: _gap(LAB, p, (cable,), jump)[1])
    faulty = LAB.lengths(pose) + _noise(1, LAB.n)
    faulty[cable] += jump
    estimator = _estimator(pose, fault_isolation=False)
    result = estimator.process(LAB.cable_names, faulty, (), (), 1)
    assert result.excluded_cables == () and result.cables_used.all()
    assert np.linalg.norm(result.position - dq.to_quaternion_translation(pose)[1]) > 1e-3
    assert Event.FAULT_ISOLATED not in estimator.counts


def test_noise_alone_excludes_nothing():
    poses = list(_poses(LAB, count=200, seed=5))
    estimator = _estimator(poses[0])
    for k, pose in enumerate(poses):
        result = estimator.process(LAB.cable_names, LAB.lengths(pose) + _noise(k, LAB.n), (),
                                   (), k + 1)
        assert isinstance(result, Estimate) and result.excluded_cables == ()
        assert result.suspected_cables == ()
    assert Event.FAULT_ISOLATED not in estimator.counts
    assert Event.FAULT_UNISOLATED not in estimator.counts


def test_two_cables_the_geometry_cannot_tell_apart_are_suspected_not_excluded():
    jump = 0.005
    # At the centre the lab robot's symmetry pairs its cables: a jump on c1 fits as well
    # with c2 left out.
    pose = dq.from_translation(np.array([0.0, 0.0, 1.25]))
    best, gap = _gap(LAB, pose, (0,), jump)
    assert gap < kernel.ISOLATION_MARGIN / 2
    misfit = np.zeros(LAB.n)
    misfit[0] = jump
    jacobian = _jacobian(LAB, pose)
    chi2 = [_chi2_without(jacobian, misfit, (i,)) for i in range(LAB.n)]
    expected = set(np.argsort(chi2)[:2].tolist())
    faulty = LAB.lengths(pose)
    faulty[0] += jump
    estimator = _estimator(pose)
    result = estimator.process(LAB.cable_names, faulty, (), (), 1)
    assert result.excluded_cables == () and result.cables_used.all()
    assert set(result.suspected_cables) == expected and 0 in expected
    assert estimator.counts[Event.FAULT_UNISOLATED] == 1


def test_seven_cables_detect_a_fault_but_cannot_isolate_it():
    pose = next(_poses(LAB))
    faulty = LAB.lengths(pose) + _noise(2, LAB.n)
    faulty[0] += 0.004
    names = LAB.cable_names[:7]
    estimator = _estimator(pose, residual_threshold=1.0)
    result = estimator.process(names, faulty[:7], (), (), 1)
    assert result.excluded_cables == () and result.suspected_cables == ()
    assert estimator.counts[Event.FAULT_UNISOLATED] == 1


def _path(count, cable=None, jump=0.0, start=0, stop=None):
    """Messages of the lab robot moving slowly at 1 kHz, ``jump`` on ``cable`` in [start, stop)."""
    t = np.arange(count) * 1e-3
    positions = np.stack([0.3 + 0.2 * np.sin(t), -0.2 + 0.1 * t, 1.1 + 0.1 * np.cos(t)], axis=1)
    poses = dq.from_translation(positions)
    lengths = LAB.lengths(poses) + np.random.default_rng(9).normal(0.0, SIGMA, (count, LAB.n))
    if cable is not None:
        lengths[start:stop, cable] += jump
    return poses, [(LAB.cable_names, row, (), (), 1_000_000 * (k + 1), 0)
                   for k, row in enumerate(lengths)]


def test_a_persistent_fault_is_held_then_ends_when_the_cable_agrees_again():
    cable = 0
    poses, messages = _path(80, cable, 0.02, start=5, stop=50)
    best, gap = _gap(LAB, poses[5], (cable,), 0.02)
    assert best == cable and gap > 4 * kernel.ISOLATION_MARGIN
    estimator = _estimator(poses[0], fault_hold_s=0.01)
    results = [estimator.process(*message) for message in messages]
    assert all(isinstance(r, Estimate) for r in results)
    excluded = [r.excluded_cables for r in results]
    assert excluded[:5] == [()] * 5 and excluded[50:] == [()] * 30
    assert excluded[5:50] == [(cable,)] * 45
    held = [r.fault_held for r in results]
    # Stamps 1 ms apart: held from 10 ms after the first exclusion (message 5) on.
    assert not any(held[:15]) and all(held[15:50]) and not any(held[50:])
    assert estimator.counts[Event.FAULT_ISOLATED] == 45
    errors = [np.linalg.norm(r.position - dq.to_quaternion_translation(p)[1])
              for r, p in zip(results, poses)]
    assert max(errors) < 20 * SIGMA


def test_the_replay_path_isolates_exactly_as_process_does():
    poses, messages = _path(60, 1, 0.02, start=10)
    single = _estimator(poses[0])
    expected = [single.process(*message) for message in messages]
    stream = _estimator(poses[0]).process_stream(*_stream_arrays(messages))
    assert (stream.status == 0).all()
    used = stream.ints[:, kernel.I_CABLES_USED:kernel.I_CABLES_USED + LAB.n]
    for row, want in enumerate(expected):
        np.testing.assert_array_equal(stream.pose[row], want.pose)
        np.testing.assert_array_equal(stream.pose_covariance[row], want.pose_covariance)
        assert tuple(np.flatnonzero(used[row] == kernel.CABLE_EXCLUDED)) == \
            want.excluded_cables
    assert sum(bool(e.excluded_cables) for e in expected) == 50


def _ten_cables():
    """Return the lab robot with two more cables, from mid-edges of the frame (n = 10)."""
    parameters = LAB.to_parameters()
    parameters["cable_names"] = [*LAB.cable_names, "c9", "c10"]
    parameters["frame_anchors"] = [*parameters["frame_anchors"], 0.0, 1.5, 2.5, 0.0, -1.5, 0.0]
    parameters["platform_anchors"] = [*parameters["platform_anchors"],
                                      0.0, -0.15, 0.15, 0.0, 0.15, -0.15]
    parameters["length_offsets"] = [*parameters["length_offsets"], 0.0, 0.0]
    parameters.pop("actuator_inertia", None)
    return CableRobot.from_parameters(parameters)


def test_two_faults_are_isolated_with_ten_cables():
    robot = _ten_cables()
    faults, jump = (1, 6), 0.02
    pose = next(_poses(robot))
    misfit = np.zeros(robot.n)
    misfit[list(faults)] = jump
    jacobian = _jacobian(robot, pose)
    pairs = {(a, b): _chi2_without(jacobian, misfit, (a, b))
             for a in range(robot.n) for b in range(a + 1, robot.n)}
    order = sorted(pairs, key=pairs.get)
    assert order[0] == faults and pairs[order[1]] - pairs[order[0]] > kernel.ISOLATION_MARGIN
    assert min(_chi2_without(jacobian, misfit, (i,)) for i in range(robot.n)) > 100
    lengths = robot.lengths(pose) + _noise(4, robot.n)
    lengths[list(faults)] += jump
    estimator = CableStateEstimator(robot, EstimatorSettings(cable_length_stddev=SIGMA,
                                                             initial_pose=pose))
    result = estimator.process(robot.cable_names, lengths, (), (), 1)
    assert result.excluded_cables == faults
    assert np.linalg.norm(result.position - dq.to_quaternion_translation(pose)[1]) < 2e-3


@pytest.mark.parametrize("changes, name", [
    ({"fault_false_alarm_probability": 0.0}, "fault_false_alarm_probability"),
    ({"fault_false_alarm_probability": 0.5}, "fault_false_alarm_probability"),
    ({"fault_hold_s": -1.0}, "fault_hold_s"),
    ({"fault_isolation": 1}, "fault_isolation"),
])
def test_bad_fault_settings_name_the_setting(changes, name):
    with pytest.raises(ValueError, match=f"^{name}: "):
        EstimatorSettings(**changes)


def test_a_persistent_fault_the_geometry_hides_is_isolated_by_evidence_over_time():
    # From the centre, where a jump on c1 fits about as well with another cable left out, the
    # platform moves away: the evidence of the failed tests, summed, singles out c1 before
    # any one message can, and never another cable.
    count, jump = 400, 0.005
    t = np.arange(count) * 1e-3
    positions = np.stack([0.4 * t, 0.2 * t, 1.25 + 0.3 * t], axis=1)
    poses = dq.from_translation(positions)
    lengths = LAB.lengths(poses) + np.random.default_rng(11).normal(0.0, SIGMA, (count, LAB.n))
    lengths[:, 0] += jump
    gaps = [_gap(LAB, pose, (0,), jump) for pose in poses[::40]]
    assert gaps[0][1] < kernel.ISOLATION_MARGIN / 2
    estimator = _estimator(poses[0])
    results = [estimator.process(LAB.cable_names, row, (), (), k + 1)
               for k, row in enumerate(lengths)]
    excluded = [r.excluded_cables for r in results]
    first = next(k for k, cables in enumerate(excluded) if cables)
    assert results[0].excluded_cables == () and 0 in results[0].suspected_cables
    assert all(cables in ((), (0,)) for cables in excluded)
    assert excluded[first:] == [(0,)] * (count - first)
    # Sooner than any single message would allow: the one-message gap is still small there.
    assert _gap(LAB, poses[first], (0,), jump)[1] < kernel.ISOLATION_MARGIN
