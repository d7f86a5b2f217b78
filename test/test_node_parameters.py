"""
Node parameters as a ROS user meets them: start-up errors, and ``ros2 param dump`` round trips.

The dump is made as ros2cli's ``ros2 param dump`` makes it (list_parameters, get_parameters,
``rclpy.parameter.parameter_value_to_python``, dotted names nested, ``yaml.dump`` with
``default_flow_style=False``), then loaded as a ``--params-file`` through rclpy's command-line
arguments, so rcl's YAML parameter parser reads it as ``ros2 run`` would.
"""

import subprocess
import time

import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from cdpr_dq.nodes.fk_node import FkNode
from cdpr_dq.nodes.params import UNSET, ParameterError
from cdpr_dq.nodes.sim_node import SimNode
from cdpr_dq.nodes.trajectory_node import TrajectoryNode
from cdpr_dq.resources import config_path

LAB = config_path('lab_frame.yaml')
GEOMETRY = yaml.safe_load(LAB.read_text())['/**']['ros__parameters']


def _overrides(values: dict) -> list:
    return [Parameter(name, value=value) for name, value in values.items()]


@pytest.mark.parametrize('node_class', [FkNode, SimNode])
@pytest.mark.parametrize('value,problem', [
    ('foo', "must be 7 numbers (x, y, z, qx, qy, qz, qw), got 'foo'"),
    ([0.0, 0.0, 1.0], 'must be 7 finite numbers'),
    ([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], 'the quaternion (qx, qy, qz, qw) is zero'),
])
def test_bad_initial_pose_is_named(ros_context, node_class, value, problem):
    with pytest.raises(ParameterError) as caught:
        node_class(context=ros_context,
                   parameter_overrides=_overrides({**GEOMETRY, 'initial_pose': value}))
    assert caught.value.name == 'initial_pose'
    assert caught.value.problem.startswith(problem)


def test_initial_pose_foo_on_the_command_line_names_initial_pose(
        python_executable, subprocess_env, repo_root):
    completed = subprocess.run(
        [python_executable, '-m', 'cdpr_dq.nodes.fk_node', '--ros-args', '--params-file',
         str(LAB), '-p', 'initial_pose:=foo'],
        cwd=repo_root, env=subprocess_env, capture_output=True, text=True, timeout=60)
    assert completed.returncode == 1
    assert ("cannot start: parameter 'initial_pose': must be 7 numbers "
            "(x, y, z, qx, qy, qz, qw), got 'foo'") in completed.stderr


def _insert(dictionary: dict, key: str, value) -> None:
    # ros2param's DumpVerb.insert_dict: a dotted name becomes nested mappings.
    head, dot, rest = key.partition('.')
    if dot:
        _insert(dictionary.setdefault(head, {}), rest, value)
    else:
        dictionary[key] = value


def _dump(node: Node, context) -> str:
    """Return what ``ros2 param dump`` prints for ``node``, asked from a second node."""
    tester = Node('param_dump_tester', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(tester)
    try:
        client = AsyncParameterClient(tester, node.get_fully_qualified_name())
        deadline = time.monotonic() + 10.0
        while not client.services_are_ready():
            assert time.monotonic() < deadline, 'parameter services not found'
            executor.spin_once(timeout_sec=0.05)
        future = client.list_parameters()
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        names = sorted(future.result().result.names)
        future = client.get_parameters(names)
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        values = [parameter_value_to_python(value) for value in future.result().values]
    finally:
        executor.remove_node(node)
        executor.shutdown()
        tester.destroy_node()
    parameters = {}
    for name, value in zip(names, values):
        _insert(parameters, name, value)
    return yaml.dump({node.get_fully_qualified_name(): {'ros__parameters': parameters}},
                     default_flow_style=False)


def _start_from_file(node_class, path, context):
    """Start ``node_class`` as ``ros2 run ... --ros-args --params-file path`` would."""
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    return node_class(context=context)


@pytest.mark.parametrize('node_class,overrides,unset', [
    (FkNode, GEOMETRY, 'initial_pose'),
    (SimNode, GEOMETRY, 'initial_pose'),
    (TrajectoryNode, {}, 'cable_names'),
])
def test_param_dump_loads_back_as_a_params_file(tmp_path, node_class, overrides, unset):
    """A dump of a running node starts the same node again, and dumps the same text."""
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = node_class(context=context, parameter_overrides=_overrides(overrides))
    try:
        assert node.get_parameter(unset).value == UNSET
        first = _dump(node, context)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert f'{unset}: []' in first and 'null' not in first
    path = tmp_path / 'dump.yaml'
    path.write_text(first)
    context = rclpy.Context()
    try:
        node = _start_from_file(node_class, path, context)
        try:
            second = _dump(node, context)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert second == first


def test_optional_parameter_given_as_empty_list_is_unset(ros_context):
    node = FkNode(context=ros_context,
                  parameter_overrides=_overrides({**GEOMETRY, 'workspace_min': [],
                                                  'workspace_max': []}))
    try:
        assert node.estimator.robot.workspace_min is None
        assert node.get_parameter('workspace_min').value == UNSET
    finally:
        node.destroy_node()
