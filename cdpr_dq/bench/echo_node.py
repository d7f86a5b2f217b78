"""
Baseline for ``cdpr-dq bench node``: a node that does nothing but rclpy's per-message work.

``EchoNode`` subscribes ``cable_states`` with fk_node's input QoS, takes messages the way
fk_node does (serialized, :func:`cdpr_dq.nodes.fk_node.take_queued`, its own wait set between
messages) and publishes, for every JointState, one serialized PoseStamped on ``pose`` with
fk_node's output QoS and the input's header stamp. Measured by the same publisher and
receiver as fk_node, its latency, CPU and highest lossless rate are the floor of any rclpy
node on this machine: what fk_node adds above them is its own work (decoding the input,
estimation, three more outputs, diagnostics). Run as
``python -m cdpr_dq.bench.echo_node`` (by the benchmark only).
"""

from __future__ import annotations

import os
import sys
from typing import Optional

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from cdpr_dq.bags.cdr import FixedMessage, fixed_layout, prepare, stamp_ns
from cdpr_dq.nodes.fk_node import INPUT_QOS, OUTPUT_QOS, configure_transport
from cdpr_dq.nodes.fk_node import subscription_wait_set, take_queued
from cdpr_dq.nodes.spin import run_node


class EchoNode(Node):
    """One PoseStamped (stamp of the input, identity pose) per JointState received."""

    def __init__(self) -> None:
        """Create the subscription, the publisher and the node's own wait set."""
        super().__init__("bench_node_echo")
        self.messages_received = 0
        self._pose = FixedMessage(fixed_layout(["world"], 7))
        self._pose.values[6] = 1.0
        prepare()  # the stamp's compiled reader and writer, loaded before the first message
        self.publisher = self.create_publisher(PoseStamped, "pose", OUTPUT_QOS)
        self.subscription = self.create_subscription(
            JointState, "cable_states", self._on_cable_states, INPUT_QOS, raw=True)
        self._wait_set = subscription_wait_set(self)

    def _on_cable_states(self, message: bytes) -> None:
        self._echo(message)
        take_queued(self.subscription, JointState, self._echo, self._wait_set,
                    self.context.handle)

    def _echo(self, message: bytes) -> None:
        self.messages_received += 1
        self.publisher.publish(self._pose.serialized(stamp_ns(message)))


def main(args: Optional[list] = None) -> int:
    """Run the echo node until Ctrl-C (exit code 0), with fk_node's transport setting."""
    configure_transport(os.environ)
    return run_node(EchoNode, 'cdpr_echo', args)


if __name__ == "__main__":
    sys.exit(main())
