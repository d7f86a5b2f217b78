"""
Tests of the node side of the dynamics: parameters of the mass properties and tension bounds.

``cdpr_dq.nodes.dynamics_parameters`` is shared by trajectory_node (``publish_tensions``) and
sim_node (``dynamics: true``); its model must be the one the robot file describes.
"""

import numpy as np
import pytest

from cdpr_dq import dynamics as dyn
from cdpr_dq.nodes.dynamics_parameters import DYNAMICS_PARAMETERS, model_from_values
from cdpr_dq.nodes.params import ParameterError
from cdpr_dq.robot import CableRobot


def values_of(robot):
    """Return node parameter values as a parameter file gives them (unset ones None)."""
    parameters = robot.to_parameters()
    return {spec.name: parameters.get(spec.name) for spec in DYNAMICS_PARAMETERS}


def test_parameters_give_the_model_of_the_robot_file(config_dir):
    for name in ('cogiro', 'lab_frame'):
        robot = CableRobot.from_yaml(config_dir / f'{name}.yaml')
        geometry = CableRobot(robot.cable_names, robot.frame_anchors, robot.platform_anchors)
        model = model_from_values(values_of(robot), geometry)
        expected = dyn.PlatformModel.from_robot(robot)
        assert model.mass == expected.mass
        np.testing.assert_array_equal(model.inertia, expected.inertia)
        np.testing.assert_array_equal(model.com, expected.com)
        assert (model.robot.min_tension, model.robot.max_tension) == (
            robot.min_tension, robot.max_tension)
        if expected.actuator_inertia is not None:
            np.testing.assert_array_equal(model.actuator_inertia, expected.actuator_inertia)


def test_missing_or_bad_parameters_are_named(config_dir):
    robot = CableRobot.from_yaml(config_dir / 'cogiro.yaml')
    values = values_of(robot)
    with pytest.raises(ParameterError, match="parameter 'platform_mass'"):
        model_from_values({**values, 'platform_mass': None}, robot)
    with pytest.raises(ParameterError, match="parameter 'platform_inertia'"):
        model_from_values({**values, 'platform_inertia': [1.0, 2.0, 3.0]}, robot)
    with pytest.raises(ParameterError, match="parameter 'max_tension'"):
        model_from_values({**values, 'max_tension': 50.0}, robot)
