"""
The ROS graph of the benchmarks that start nodes: a domain of their own, checked empty.

``cdpr-dq bench node`` and ``bench startup`` publish ``cable_states`` and start fk_node. On
the user's domain they would feed fake cable lengths to the fk_node of a robot running on the
same machine, and that robot's traffic would enter their figures (a publisher left behind by
a killed bench doubled one run's message count on the development machine). So they run on a
domain of their own, ``--domain-id`` or one derived from the process id, and refuse to start
when another participant there already uses their topics.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Optional

from cdpr_dq.cli.errors import CliError

DOMAIN_IDS = range(0, 102)
"""Domain ids whose default Fast DDS ports (7400 + 250 d + …) stay below Linux's ephemeral
ports (32768 on)."""

BENCH_TOPICS = ("cable_states", "pose")
"""The topics a node benchmark publishes or reads: nobody else may use them on its domain."""

DISCOVERY_WAIT_S = 1.0
"""How long :func:`check_domain_free` listens before it counts the other participants."""


def bench_domain(requested: Optional[int]) -> int:
    """
    Return ``requested`` (checked), or this run's own domain id: 1 + pid mod 100.

    The default is never 0, the domain of a ROS install that sets none (a robot's), and two
    benches running at once get different domains unless their process ids are 100 apart.

    Raises
    ------
    CliError
        For an id outside :data:`DOMAIN_IDS`.

    """
    if requested is None:
        return os.getpid() % 100 + 1
    if requested not in DOMAIN_IDS:
        raise CliError(f"--domain-id: expected {DOMAIN_IDS.start}-{DOMAIN_IDS.stop - 1}, "
                       f"got {requested}")
    return requested


def child_env(domain_id: int) -> dict:
    """
    Return the environment for a bench's child processes (nodes, publishers, listeners).

    ``ROS_DOMAIN_ID`` the bench's, this package first on ``PYTHONPATH`` (so that a child
    imports the code under test), and DDS discovery kept on this host unless the user set its
    range.
    """
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(
        os.pathsep) if p])
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def check_domain_free(context, domain_id: int, wait_s: float = DISCOVERY_WAIT_S) -> None:
    """
    Raise CliError if a participant on ``context``'s domain uses :data:`BENCH_TOPICS`.

    Call it before the bench creates anything on those topics: a node of its own waits
    ``wait_s`` (discovery on one host takes a fraction of that; the graph is discovery's,
    no spinning needed), then counts their publishers and subscriptions.
    """
    from rclpy.node import Node
    node = Node("bench_domain_check", context=context)
    try:
        time.sleep(wait_s)
        users = {topic: (node.count_publishers(topic), node.count_subscribers(topic))
                 for topic in BENCH_TOPICS}
    finally:
        node.destroy_node()
    busy = [f"{topic} ({publishers} publishers, {subscribers} subscriptions)"
            for topic, (publishers, subscribers) in users.items() if publishers or subscribers]
    if busy:
        raise CliError(f"ROS_DOMAIN_ID {domain_id} is in use: {', '.join(busy)}; the bench "
                       "would mix its messages with theirs: pick a free domain with "
                       "--domain-id")
