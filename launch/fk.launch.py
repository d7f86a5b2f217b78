"""
fk_node on a robot: ``ros2 launch cdpr_dq fk.launch.py robot:=cogiro.yaml [params:=FILE]``.

``robot`` is a robot parameter file (docs/robot_file.md): a path, or the name of a
file in the package's config/ (lab_frame.yaml, the default, or cogiro.yaml). ``params`` is an
optional parameter file of fk_node settings, applied after it.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def shipped(name: str) -> str:
    """Return ``name`` if it is a file, else the package's config/``name``."""
    if os.path.isfile(name):
        return os.path.abspath(name)
    path = os.path.join(get_package_share_directory('cdpr_dq'), 'config', name)
    if not os.path.isfile(path):
        raise RuntimeError(f'{name}: no such file, nor in {os.path.dirname(path)}')
    return path


def fk_node(context) -> list:
    """Return the fk_node action with the files the arguments name."""
    files = [shipped(LaunchConfiguration('robot').perform(context))]
    params = LaunchConfiguration('params').perform(context)
    if params:
        files.append(shipped(params))
    return [Node(package='cdpr_dq', executable='fk_node', name='cdpr_fk', parameters=files,
                 output='screen')]


def generate_launch_description() -> LaunchDescription:
    """Launch fk_node on the robot file ``robot`` with the optional settings ``params``."""
    return LaunchDescription([
        DeclareLaunchArgument('robot', default_value='lab_frame.yaml',
                              description='robot parameter file: a path or a name in '
                                          'share/cdpr_dq/config (lab_frame.yaml, cogiro.yaml)'),
        DeclareLaunchArgument('params', default_value='',
                              description='optional parameter file of fk_node settings'),
        OpaqueFunction(function=fk_node),
    ])
