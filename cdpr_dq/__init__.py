"""
cdpr_dq: pose estimation and commanding for cable-driven parallel robots with dual quaternions.

The core modules (everything outside :mod:`cdpr_dq.nodes`) depend on numpy only and are
usable from plain Python; the ROS 2 nodes are thin rclpy layers on top of them.
"""

__version__ = "0.1.0"
