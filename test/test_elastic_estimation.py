"""
The estimator on elastic cables: measured tensions, and the elasto-geometric solve without them.

Truths are built independently of the estimator: static tensions by the tension distribution
(cdpr_dq.motion.tensions), the readings a winch would report for them (L = ℓ₀(1 + T/EA), over the
pulleys, in motor units), and the equilibrium checked by a direct balance of the weight
against the wrench the estimate reports.
"""

import numpy as np
import pytest

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.estimator import (CableStateEstimator, Drop, DropReason, Estimate,
                                          EstimatorSettings)
from cdpr_dq.estimation.estimator import Event
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.feedforward import feedforward_tensions

COGIRO = CableRobot.from_yaml(config_path("cogiro.yaml"))
POSES = [
    dq.from_quaternion_translation(dq.quaternion_from_rpy(0.1, -0.05, 0.2),
                                   np.array([1.0, -0.5, 2.0])),
    dq.from_quaternion_translation(dq.quaternion_from_rpy(-0.2, 0.1, -0.3),
                                   np.array([-3.0, 2.0, 1.0])),
    # Near the anchors' plane: the rigid fit of the unstretched lengths lies above z = 5 m.
    dq.from_quaternion_translation(dq.quaternion_normalize(
        np.array([0.9495, -0.1406, -0.1699, 0.2233])), np.array([2.43, 2.71, 4.47])),
]


def _static(pose):
    tensions, feasible = feedforward_tensions(COGIRO, pose)
    assert feasible
    return tensions, COGIRO.winch_readings(pose, tensions)


def _near(pose):
    """Return a start 1 cm and about 0.6° off ``pose``."""
    return dq.multiply(pose, dq.exp(np.array([0.005, 0.0, 0.0, 0.005, 0.0, 0.0])))


def _position(pose):
    return dq.to_quaternion_translation(pose)[1]


@pytest.mark.parametrize("pose", POSES)
def test_measured_tensions_stretch_the_readings_back_to_the_pose(pose):
    tensions, readings = _static(pose)
    estimator = CableStateEstimator(COGIRO, EstimatorSettings(initial_pose=_near(pose)))
    result = estimator.process(COGIRO.cable_names, readings, (), tensions, 1)
    assert isinstance(result, Estimate) and not result.tensions_estimated
    np.testing.assert_allclose(result.position, _position(pose), atol=1e-10)
    np.testing.assert_array_equal(result.tensions, tensions)


@pytest.mark.parametrize("pose", POSES)
def test_without_tensions_the_elastic_solve_finds_pose_and_tensions(pose):
    tensions, readings = _static(pose)
    estimator = CableStateEstimator(COGIRO, EstimatorSettings(initial_pose=_near(pose)))
    result = estimator.process(COGIRO.cable_names, readings, (), (), 1)
    assert isinstance(result, Estimate) and result.tensions_estimated
    np.testing.assert_allclose(result.position, _position(pose), atol=1e-9)
    np.testing.assert_allclose(result.tensions, tensions, rtol=1e-6, atol=1e-4)
    # The tensions' wrench holds the weight: force + Rᵀ m g = 0 and torque + c × Rᵀ m g = 0.
    rotation = dq.rotation_matrix_from_quaternion(result.orientation)
    weight = rotation.T @ (COGIRO.platform_mass * np.asarray(COGIRO.gravity))
    np.testing.assert_allclose(result.force + weight, 0.0, atol=1e-5)
    np.testing.assert_allclose(result.torque + np.cross(COGIRO.platform_com, weight), 0.0,
                               atol=1e-5)


def test_the_elastic_covariance_is_the_scatter_of_noisy_solves():
    pose, sigma, count = POSES[0], 1e-3, 400
    _, readings = _static(pose)
    rng = np.random.default_rng(5)
    positions, covariances = [], []
    for k in range(count):
        noisy = readings + rng.normal(0.0, sigma, COGIRO.n) / COGIRO.position_scales
        estimator = CableStateEstimator(COGIRO, EstimatorSettings(
            initial_pose=pose, cable_length_stddev=sigma))
        result = estimator.process(COGIRO.cable_names, noisy, (), (), 1)
        assert isinstance(result, Estimate) and result.tensions_estimated
        positions.append(result.position)
        covariances.append(result.pose_covariance[:3, :3])
    scatter = np.cov(np.array(positions).T)
    claimed = np.mean(covariances, axis=0)
    # 400 samples: the variances agree within about 3 × √(2/400) ≈ 21 %.
    np.testing.assert_allclose(np.diag(scatter), np.diag(claimed), rtol=0.25)


def test_a_slack_reading_is_dropped_as_infeasible_tensions():
    pose = POSES[0]
    _, readings = _static(pose)
    slack = readings.copy()
    # 5 cm of extra cable on one winch: the others must push to explain it.
    slack[0] += 0.05 / COGIRO.position_scales[0]
    estimator = CableStateEstimator(COGIRO, EstimatorSettings(initial_pose=pose,
                                                              residual_threshold=1.0))
    result = estimator.process(COGIRO.cable_names, slack, (), (), 1)
    assert isinstance(result, Drop) and result.reason is DropReason.INFEASIBLE_TENSIONS
    assert "negative tension" in result.detail
    assert estimator.counts[DropReason.INFEASIBLE_TENSIONS] == 1


# Near the top of CoGiRo's workspace, where `cdpr-dq bench models` (seed 2025) found a second
# equilibrium of the same readings from a cold start.
TWO_EQUILIBRIA = np.array([0.9597937474354092, 0.1236629898898068, -0.10817668657383991,
                           -0.22759883962206984, 0.04442027421354844, 2.783637925642668,
                           -1.0940788152711989, 2.219787728402998])


def test_a_cold_start_keeps_the_equilibrium_whose_tensions_the_robot_allows():
    tensions, readings = _static(TWO_EQUILIBRIA)
    # The other equilibrium, reached from a start turned 90° about z at the workspace centre:
    # it balances the weight too, 0.49 m away, but needs more than max_tension.
    turned = dq.from_quaternion_translation(dq.quaternion_from_rpy(0.0, 0.0, np.pi / 2),
                                            np.array([0.0, 0.0, 2.5]))
    other = CableStateEstimator(COGIRO, EstimatorSettings(initial_pose=turned)).process(
        COGIRO.cable_names, readings, (), (), 1)
    assert isinstance(other, Estimate) and not other.cold_start
    assert np.linalg.norm(other.position - _position(TWO_EQUILIBRIA)) > 0.4
    assert other.tensions.max() > COGIRO.max_tension
    estimator = CableStateEstimator(COGIRO, EstimatorSettings())
    result = estimator.process(COGIRO.cable_names, readings, (), (), 1)
    assert isinstance(result, Estimate) and result.cold_start
    np.testing.assert_allclose(result.position, _position(TWO_EQUILIBRIA), atol=1e-9)
    np.testing.assert_allclose(result.tensions, tensions, rtol=1e-6, atol=1e-4)
    assert np.all((result.tensions >= 0.0) & (result.tensions <= COGIRO.max_tension))


def test_a_cold_start_on_a_slack_reading_is_still_dropped():
    _, readings = _static(POSES[0])
    slack = readings.copy()
    slack[0] += 0.05 / COGIRO.position_scales[0]
    estimator = CableStateEstimator(COGIRO, EstimatorSettings(residual_threshold=1.0))
    result = estimator.process(COGIRO.cable_names, slack, (), (), 1)
    assert isinstance(result, Drop) and result.reason is DropReason.INFEASIBLE_TENSIONS


def test_a_negative_measured_tension_leaves_its_cable_out():
    pose = POSES[0]
    tensions, readings = _static(pose)
    tensions = tensions.copy()
    tensions[3] = -10.0
    estimator = CableStateEstimator(COGIRO, EstimatorSettings(initial_pose=pose))
    result = estimator.process(COGIRO.cable_names, readings, (), tensions, 1)
    assert isinstance(result, Estimate) and not result.cables_used[3] and result.degraded
    np.testing.assert_allclose(result.position, _position(pose), atol=1e-9)
    assert estimator.counts[Event.INVALID_TENSION] == 1
