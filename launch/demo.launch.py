"""
The demo, as ``cdpr-dq demo`` wires it: ``ros2 launch cdpr_dq demo.launch.py [rviz:=true]``.

trajectory_node plays config/waypoints/demo.yaml as pose_setpoint, sim_node follows it and
publishes noisy cable_states and the truth, fk_node estimates the pose from the cable states;
all on the lab robot (config/lab_frame.yaml) with the shipped node files.  ``rviz:=true`` also
opens RViz with config/cdpr.rviz (markers, pose, planned path).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def shipped(name: str) -> str:
    """Return the path of the package's config/``name``."""
    return os.path.join(get_package_share_directory('cdpr_dq'), 'config', name)


def generate_launch_description() -> LaunchDescription:
    """Launch trajectory_node, sim_node and fk_node, and RViz with ``rviz:=true``."""
    return LaunchDescription([
        DeclareLaunchArgument('rviz', default_value='false',
                              description='open RViz with config/cdpr.rviz'),
        Node(package='cdpr_dq', executable='trajectory_node', name='cdpr_trajectory',
             parameters=[shipped('lab_frame.yaml'), shipped('trajectory_node.yaml')],
             output='screen'),
        Node(package='cdpr_dq', executable='sim_node', name='cdpr_sim',
             parameters=[shipped('lab_frame.yaml'), shipped('sim_node.yaml')],
             output='screen'),
        Node(package='cdpr_dq', executable='fk_node', name='cdpr_fk',
             parameters=[shipped('lab_frame.yaml')], output='screen'),
        Node(package='rviz2', executable='rviz2', name='rviz2',
             arguments=['-d', shipped('cdpr.rviz')],
             condition=IfCondition(LaunchConfiguration('rviz'))),
    ])
