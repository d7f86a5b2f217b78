"""The nodes' parameter tables: names as in cdpr_dq.parameter_names, ranges, unknown keys."""

import pytest

from cdpr_dq.parameter_names import KNOWN_PARAMETERS, NODE_PARAMETERS
from cdpr_dq.model.robot import OPTIONAL_KEYS

rclpy = pytest.importorskip('rclpy', reason='the node modules need rclpy')


def test_names_are_the_nodes_parameter_tables():
    from cdpr_dq.nodes import fk_node, sim_node, trajectory_node
    tables = {fk_node.NODE_NAME: fk_node.ALL_PARAMETERS,
              sim_node.NODE_NAME: sim_node.ALL_PARAMETERS,
              trajectory_node.NODE_NAME: trajectory_node.PARAMETERS}
    assert {name: tuple(spec.name for spec in specs) for name, specs in tables.items()} \
        == NODE_PARAMETERS


def test_every_robot_file_key_and_rclpy_parameter_is_known(ros_context):
    robot_keys = {'cable_names', 'frame_anchors', 'platform_anchors'} | {
        key.name for key in OPTIONAL_KEYS}
    assert robot_keys <= KNOWN_PARAMETERS
    node = rclpy.create_node('parameter_names_probe', context=ros_context)
    try:
        assert set(node.list_parameters([], 0).names) <= KNOWN_PARAMETERS
    finally:
        node.destroy_node()


def test_nodes_warn_about_parameters_no_node_reads(ros_context, capfd, config_dir):
    from rclpy.parameter import Parameter

    from cdpr_dq.nodes.sim_node import SimNode
    from cdpr_dq.model.robot import CableRobot
    geometry = CableRobot.from_yaml(config_dir / 'lab_frame.yaml').to_parameters()
    given = {**geometry, 'workspace_mins': [0.0, 0.0, 0.0], 'pulley_radius': [0.05] * 8,
             'tolerance': 1e-9, 'waypoints_file': '', 'qos_overrides./pose.publisher.depth': 5}
    node = SimNode(context=ros_context, parameter_overrides=[
        Parameter(name, value=value) for name, value in given.items()])
    node.destroy_node()
    logged = [line for line in capfd.readouterr().err.splitlines() if 'unknown' in line]
    assert len(logged) == 1 and logged[0].endswith(
        "ignoring unknown parameters 'pulley_radius', 'workspace_mins' (no cdpr_dq node reads "
        'them)')


def test_every_numeric_node_parameter_has_a_range(ros_context):
    from rclpy.parameter import Parameter

    from cdpr_dq.nodes import fk_node, sim_node, trajectory_node
    from cdpr_dq.nodes.params import ParameterError
    for specs in (fk_node.ALL_PARAMETERS, sim_node.ALL_PARAMETERS, trajectory_node.PARAMETERS):
        for spec in specs:
            if isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool):
                assert spec.low is not None and spec.high is not None, spec.name
    with pytest.raises(ParameterError, match="parameter 'seed'"):
        sim_node.SimNode(context=ros_context, parameter_overrides=[Parameter('seed', value=-2)])


def test_parameter_problems_quote_a_bounded_part_of_the_value():
    from cdpr_dq.nodes.fk_node import SOLVER_PARAMETERS
    twist_source = next(spec for spec in SOLVER_PARAMETERS if spec.name == 'twist_source')
    assert len(twist_source.problem('v' * 10_000_000)) < 200
