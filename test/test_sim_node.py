"""
sim_node as a ROS user starts it: the shipped parameter file, its start-up line, its outputs.

The node runs in-process on a context initialised with the same ``--ros-args`` a ``ros2 run``
would pass, so rcl reads the parameter files.
"""

import time

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from cdpr_dq.nodes.sim_node import SIM_PARAMETERS, SimNode
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot

LAB = config_path('lab_frame.yaml')
SHIPPED = config_path('sim_node.yaml')
ROBOT = CableRobot.from_yaml(LAB)


@pytest.fixture
def shipped_sim(capfd):
    """Return (SimNode started from lab_frame.yaml + sim_node.yaml, its start-up log)."""
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(LAB), '--params-file', str(SHIPPED)],
               context=context)
    node = SimNode(context=context)
    log = capfd.readouterr().err
    yield node, log
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_shipped_file_lists_every_parameter():
    parameters = yaml.safe_load(SHIPPED.read_text())['cdpr_sim']['ros__parameters']
    assert sorted(parameters) == sorted(spec.name for spec in SIM_PARAMETERS)
    defaults = {spec.name: spec.default for spec in SIM_PARAMETERS}
    for name, value in parameters.items():
        if name not in ('length_noise', 'velocity_noise'):
            assert value == (defaults[name] if defaults[name] is not None else []), name


def test_shipped_file_starts_the_node_and_it_says_so(shipped_sim):
    node, log = shipped_sim
    assert ('[cdpr_sim]: simulating 8 cables (c1, c2, c3, c4, c5, c6, c7, c8) at 100 Hz, '
            'length noise 0.0002 m, velocity noise 0.001 m/s, kinematic, time constant 0 s; '
            'platform at (0.000, 0.000, 1.250) m, following pose_setpoint') in log
    states = []
    helper = rclpy.create_node('sim_file_helper', context=node.context)
    helper.create_subscription(JointState, 'cable_states', states.append, 10)
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.add_node(helper)
    deadline = time.monotonic() + 10.0
    while len(states) < 3:
        assert time.monotonic() < deadline, 'no cable_states from the shipped sim_node'
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()
    helper.destroy_node()
    # 0.2 mm of noise on the lengths of the workspace centre.
    centre = node.simulation.pose
    error = np.asarray(states[-1].position) - ROBOT.lengths(centre)
    assert 0.0 < np.abs(error).max() < 0.002
