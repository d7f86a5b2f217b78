"""
cdpr_dq: pose estimation and commanding for cable-driven parallel robots with dual quaternions.

Layers, lowest first: :mod:`cdpr_dq.kernel` (the compiled core, numba), the numpy API on it
(:mod:`cdpr_dq.algebra`, :mod:`cdpr_dq.model`, :mod:`cdpr_dq.estimation`,
:mod:`cdpr_dq.motion`, :mod:`cdpr_dq.bags`), then the ROS 2 nodes (:mod:`cdpr_dq.nodes`) and
the command line (:mod:`cdpr_dq.cli`), and the benchmarks (:mod:`cdpr_dq.bench`). Everything
below the nodes is usable from plain Python, without rclpy.
"""

from cdpr_dq import moved

__version__ = "0.1.0"

moved.install()
