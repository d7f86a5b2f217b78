"""
The node's TF broadcaster, when tf2_ros is there.

tf2_ros comes with a ROS 2 install (Debian package ros-jazzy-tf2-ros-py), not with the PyPI
wheels the package otherwise runs on, so a node that should publish TF asks for it here and
logs once, at start-up, why TF is off when it cannot be imported.
"""

from __future__ import annotations

from typing import Any, Optional

from rclpy.node import Node


def tf_broadcaster(node: Node, parent: str, child: str) -> Optional[Any]:
    """Return a tf2_ros.TransformBroadcaster of ``node``, or None (logged) without tf2_ros."""
    try:
        from tf2_ros import TransformBroadcaster
    except ImportError as error:
        node.get_logger().warning(
            f'publish_tf: TF is off: tf2_ros cannot be imported ({error}); it comes with a '
            f'ROS 2 install (ros-jazzy-tf2-ros-py), not with the PyPI wheels. {parent} -> '
            f'{child} is on pose and odom; set publish_tf:=false to silence this.')
        return None
    return TransformBroadcaster(node)
