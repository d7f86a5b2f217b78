"""cdpr_dq.parameter_names: the rclpy-free names agree with the nodes' ParameterSpec tables."""

import pytest

from cdpr_dq.parameter_names import KNOWN_PARAMETERS, NODE_PARAMETERS
from cdpr_dq.robot import OPTIONAL_KEYS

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
