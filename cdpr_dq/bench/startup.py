"""
Start-up of fk_node: seconds from starting its process to its first published pose.

This process publishes ``cable_states`` (the lengths of a pose at the centre of the robot's
workspace, stamped with the wall clock) every 10 ms and subscribes to ``pose``. Each run starts
``python -m cdpr_dq.nodes.fk_node --ros-args --params-file FILE`` and times, from just before
the process starts:

* ``subscribed_s``: until its ``cable_states`` subscription is in the graph (the node has been
  built: its imports, its parameters, its publishers and its kernels, in that order);
* ``first_pose_s``: until the first ``pose`` is received here, which adds DDS discovery of the
  node's subscription by this process's publisher;
* ``kernels_s``: what the node itself logs for compiling or loading its kernels.

Cold runs each give the node an empty numba cache (a new ``NUMBA_CACHE_DIR``), so everything
is compiled; warm runs use the cache the node finds as installed (beside the package, or the
environment's ``NUMBA_CACHE_DIR``), filled if need be by a first, untimed run. ``import_s`` is the
time to import ``cdpr_dq.nodes.fk_node`` in a fresh interpreter (median of the runs), a part
of every start.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from typing import List, Optional

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.bench.isolation import bench_domain, check_domain_free, child_env
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.resources import config_path

PUBLISH_PERIOD_S = 0.01
RUN_TIMEOUT_S = 600.0
KERNELS_LINE = re.compile(r"compiled kernels ready in ([0-9.]+) s")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the start-up benchmark's options (all with defaults)."""
    parser.add_argument("--runs", type=int, default=5,
                        help="timed starts with a warm kernel cache (default 5)")
    parser.add_argument("--cold-runs", type=int, default=1,
                        help="timed starts with an empty kernel cache, each compiling "
                             "everything: about 100 s on a 2-core machine (default 1)")
    parser.add_argument("--params", default=None,
                        help="fk_node parameter file (default: the shipped fk_node.yaml)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID of the probe and the started nodes (default: one "
                             "of its own, 1 + pid mod 100); it must have no other user of "
                             "cable_states or pose")


class _Probe:
    """This process's side: publishes the lengths, notes when ``pose`` is first received."""

    def __init__(self, context, robot: CableRobot, domain_id: int) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        from cdpr_dq.nodes.conversions import joint_state
        from cdpr_dq.nodes.fk_node import INPUT_QOS, OUTPUT_QOS
        self.node = Node("bench_startup_probe", context=context)
        self.domain_id = domain_id
        """The bench's domain: the fk_node processes run there too (:func:`child_env`)."""
        centre = 0.5 * (np.asarray(robot.workspace_min) + np.asarray(robot.workspace_max)) \
            if robot.workspace_min is not None else np.zeros(3)
        lengths = robot.lengths(dq.from_quaternion_translation(np.array([1.0, 0, 0, 0]),
                                                               centre))
        self._names, self._lengths = list(robot.cable_names), lengths.tolist()
        self._joint_state = joint_state
        self.publisher = self.node.create_publisher(JointState, "cable_states", INPUT_QOS)
        self.subscription = self.node.create_subscription(PoseStamped, "pose", self._on_pose,
                                                          OUTPUT_QOS)
        self.first_pose_ns: Optional[int] = None
        self.node.create_timer(PUBLISH_PERIOD_S, self._publish)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def _publish(self) -> None:
        self.publisher.publish(self._joint_state(self._names, self._lengths, [], [],
                                                 time.time_ns()))

    def _on_pose(self, message) -> None:
        if self.first_pose_ns is None:
            self.first_pose_ns = time.monotonic_ns()

    def spin_once(self) -> None:
        self.executor.spin_once(timeout_sec=PUBLISH_PERIOD_S)

    def pose_publishers(self) -> int:
        return self.node.count_publishers("pose")

    def input_subscribers(self) -> int:
        return self.node.count_subscribers("cable_states")

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _drain(stream, lines: List[str]) -> None:
    for line in stream:
        lines.append(line)


def _wait_gone(probe: _Probe) -> None:
    deadline = time.monotonic() + 30.0
    while probe.pose_publishers() > 0:
        if time.monotonic() > deadline:
            raise RuntimeError("the previous fk_node did not leave the graph")
        probe.spin_once()


def start_once(probe: _Probe, params: str, cache_dir: Optional[str]) -> dict:
    """Start fk_node once (with ``cache_dir`` as its kernel cache if given); return its times."""
    _wait_gone(probe)
    env = child_env(probe.domain_id)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    probe.first_pose_ns = None
    log: List[str] = []
    start = time.monotonic_ns()
    process = subprocess.Popen(
        [sys.executable, "-m", "cdpr_dq.nodes.fk_node", "--ros-args", "--params-file", params],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reader = threading.Thread(target=_drain, args=(process.stderr, log), daemon=True)
    reader.start()
    subscribed_ns = None
    try:
        while probe.first_pose_ns is None:
            if process.poll() is not None:
                raise RuntimeError("fk_node exited before publishing a pose: "
                                   + "".join(log[-3:]).strip())
            if time.monotonic_ns() - start > RUN_TIMEOUT_S * 1e9:
                raise RuntimeError(f"no pose from fk_node within {RUN_TIMEOUT_S:g} s")
            probe.spin_once()
            if subscribed_ns is None and probe.input_subscribers() > 0:
                subscribed_ns = time.monotonic_ns()
    finally:
        process.terminate()
        process.wait(timeout=30)
        reader.join(timeout=5)
    kernels = [float(match.group(1)) for line in log
               for match in [KERNELS_LINE.search(line)] if match]
    first = (probe.first_pose_ns - start) / 1e9
    return {"first_pose_s": first,
            "subscribed_s": (subscribed_ns - start) / 1e9 if subscribed_ns else first,
            "kernels_s": kernels[0] if kernels else float("nan")}


def import_seconds(domain_id: int) -> float:
    """Return the seconds a fresh interpreter takes to import ``cdpr_dq.nodes.fk_node``."""
    code = ("import time; t = time.perf_counter(); import cdpr_dq.nodes.fk_node; "
            "print(time.perf_counter() - t)")
    output = subprocess.run([sys.executable, "-c", code], env=child_env(domain_id), check=True,
                            capture_output=True, text=True).stdout
    return float(output.strip().splitlines()[-1])


def _summary(runs: List[dict]) -> dict:
    if not runs:
        return {"runs": []}
    return {"runs": runs, **{f"median_{key}": float(np.median([run[key] for run in runs]))
                             for key in ("first_pose_s", "subscribed_s", "kernels_s")}}


def run(args: argparse.Namespace) -> dict:
    """Time ``--cold-runs`` starts from an empty cache and ``--runs`` from a warm one."""
    import rclpy

    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.cli.progress import Progress
    from cdpr_dq.nodes.fk_node import configure_transport
    if args.runs < 0 or args.cold_runs < 0:
        raise CliError("--runs and --cold-runs must be >= 0")
    params = args.params or str(config_path("fk_node.yaml"))
    robot = CableRobot.from_yaml(params)
    configure_transport(os.environ)
    domain_id = bench_domain(args.domain_id)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    probe = None
    cold, warm = [], []
    # A cold start compiles for a minute and more: the bar moves once per started node.
    bar = Progress(args.cold_runs + (args.runs + 1 if args.runs else 0), "bench startup")
    try:
        check_domain_free(context, domain_id)
        probe = _Probe(context, robot, domain_id)
        for _ in range(args.cold_runs):
            with tempfile.TemporaryDirectory(prefix="cdpr_dq-cold-cache-") as empty:
                cold.append(start_once(probe, params, empty))
            bar.update()
        if args.runs:
            start_once(probe, params, None)  # fills the cache if need be, untimed
            bar.update()
        for _ in range(args.runs):
            warm.append(start_once(probe, params, None))
            bar.update()
    finally:
        bar.close()
        if probe is not None:
            probe.close()
        rclpy.try_shutdown(context=context)
    imports = [import_seconds(domain_id) for _ in range(max(1, min(args.runs, 5)))]
    return {"params": params, "domain_id": domain_id, "cold_cache": _summary(cold),
            "warm_cache": _summary(warm),
            "import_s": float(np.median(imports)), "load_average": os.getloadavg()}
