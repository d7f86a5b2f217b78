"""The ``main()`` shared by every cdpr_dq executable: start, spin until Ctrl-C, shut down."""

from __future__ import annotations

import gc
from typing import Callable, Optional

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from cdpr_dq.nodes.params import ParameterError


def run_node(make_node: Callable[[], Node], node_name: str,
             args: Optional[list] = None) -> int:
    """
    Initialise rclpy, build the node with ``make_node`` and spin it until Ctrl-C.

    Returns
    -------
    int
        Exit code: 0 on a clean stop (Ctrl-C or an external shutdown), 1 when the node's
        parameters are invalid (logged as fatal, naming the parameter).

    """
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        # Start-up objects (modules, messages, the robot) never die: keeping them out of the
        # collector's generations shortens the pauses it adds to the per-message latency.
        gc.freeze()
        rclpy.spin(node)
    except ParameterError as error:
        rclpy.logging.get_logger(node_name).fatal(f'cannot start: {error}')
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGINT or SIGTERM shuts the context down at once; a callback that was publishing
        # then fails with "publisher's context is invalid": that is a clean stop too.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
