"""
fk_node end to end over loopback DDS: latency, loss, CPU and the highest lossless rate.

Three processes: ``fk_node`` (default parameters: sensor-data QoS on ``cable_states``), a
publisher of JointState messages (8 lab_frame cables, lengths and length rates along a circle,
header stamp = wall clock at publish) and this process, which receives ``pose`` and takes
latency = receive time − header stamp (one clock, one machine). Phase 1: ``--rate`` Hz for
``--duration`` s: latency p50/p99/max, messages lost, CPU use of the node process (utime+stime
from /proc/<pid>/stat over wall time). Phase 2: the rate stepped up 1, 2, 3, ... kHz for
``--step-duration`` s each until messages are lost; the highest rate without loss is reported.
Also, in this process, the cost of :meth:`CableStateEstimator.process` per message and the
throughput of ``estimate_batch`` (exact and vectorized, the offline replay's bound).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

from cdpr_dq import dualquat as dq
from cdpr_dq.resources import config_path
from cdpr_dq.robot import CableRobot

MESSAGES_PER_CIRCLE = 2000
SETTLE_S = 1.0
DIAGNOSTICS_WAIT_S = 1.1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the node benchmark's options (all with defaults)."""
    parser.add_argument("--duration", type=float, default=30.0,
                        help="seconds of phase 1 at --rate (default 30)")
    parser.add_argument("--rate", type=float, default=1000.0,
                        help="input rate of phase 1, Hz (default 1000)")
    parser.add_argument("--step-duration", type=float, default=3.0,
                        help="seconds per rate step of phase 2 (default 3)")
    parser.add_argument("--max-rate", type=float, default=10000.0,
                        help="highest rate tried in phase 2, Hz (default 10000)")
    parser.add_argument("--params", default=None,
                        help="robot parameter file (default: the shipped lab_frame.yaml)")
    parser.add_argument("--reliable", action="store_true",
                        help="reliable QoS on cable_states (fk_node input_reliable:=true) "
                             "instead of the default best effort")


def trajectory_messages(robot: CableRobot, count: int = MESSAGES_PER_CIRCLE) -> tuple:
    """
    Return (lengths (count, n), rates (count, n)) along a closed circle of the platform.

    The platform circles 0.3 m around (0, 0, 1.25) once per ``count`` messages while yawing
    ±0.2 rad, so the sequence repeats without a jump.
    """
    phase = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    positions = np.stack([0.3 * np.cos(phase), 0.3 * np.sin(phase),
                          1.25 + 0.05 * np.sin(2 * phase)], axis=-1)
    quaternions = dq.quaternion_from_rpy(0.0 * phase, 0.0 * phase, 0.2 * np.sin(phase))
    lengths = robot.lengths(dq.from_quaternion_translation(quaternions, positions))
    rates = (np.roll(lengths, -1, axis=0) - np.roll(lengths, 1, axis=0)) / 2e-3
    return lengths, rates


def estimator_cost_us(robot: CableRobot, count: int = 2000) -> dict:
    """Return the median and p99 µs per message of CableStateEstimator.process in-process."""
    from cdpr_dq.estimator import CableStateEstimator
    lengths, rates = trajectory_messages(robot, count)
    estimator = CableStateEstimator(robot)
    names = list(robot.cable_names)
    times = []
    for k in range(count):
        start = time.perf_counter()
        estimator.process(names, lengths[k].tolist(), rates[k].tolist(), (),
                          1_000_000 * (k + 1))
        times.append(time.perf_counter() - start)
    times_us = np.array(times[10:]) * 1e6
    return {"median_us": float(np.median(times_us)),
            "p99_us": float(np.percentile(times_us, 99)),
            "messages_per_s": float(1e6 / np.median(times_us))}


def batch_throughput(robot: CableRobot, count: int = 4000) -> dict:
    """
    Return messages/s of estimate_batch, exact and vectorized, on one 1 kHz sequence.

    Lengths with 0.1 mm noise and length rates along :func:`trajectory_messages`; the
    vectorized/exact ratio is measured in the same process on the same data.
    """
    from cdpr_dq.estimator import estimate_batch
    lengths, rates = trajectory_messages(robot, count)
    lengths = lengths + np.random.default_rng(0).normal(0.0, 1e-4, lengths.shape)
    names = [list(robot.cable_names)] * count
    stamps = [1_000_000 * (k + 1) for k in range(count)]
    out = {}
    for exact in (True, False):
        start = time.perf_counter()
        estimate_batch(robot, None, names, lengths.tolist(), rates.tolist(), None, stamps,
                       exact=exact)
        out["exact" if exact else "vectorized"] = count / (time.perf_counter() - start)
    return {"exact_messages_per_s": out["exact"],
            "vectorized_messages_per_s": out["vectorized"],
            "vectorized_over_exact": out["vectorized"] / out["exact"]}


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _child_env() -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(
        os.pathsep) if p])
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


class _Receiver:
    """Subscription to ``pose`` in this process, recording (stamp, receive time)."""

    def __init__(self, context) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.node = Node("bench_node_receiver", context=context)
        self._message_type = PoseStamped
        self.stamps: List[int] = []
        self.latencies_ns: List[int] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.subscription = self.node.create_subscription(PoseStamped, "pose", self._on_pose,
                                                          qos)
        self.node_messages = 0
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                      qos)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def _on_pose(self, message) -> None:
        """Record ``message`` and those queued behind it (skipping the executor's overhead)."""
        handle = self.subscription.handle
        while message is not None:
            now = time.time_ns()
            stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
            self.stamps.append(stamp)
            self.latencies_ns.append(now - stamp)
            with handle:
                taken = handle.take_message(self._message_type, False)
            message = None if taken is None else taken[0]

    def _on_diagnostics(self, message) -> None:
        for status in message.status:
            for item in status.values:
                if item.key == "messages":
                    self.node_messages += int(item.value)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_while(self, process: subprocess.Popen) -> None:
        while process.poll() is None:
            self.executor.spin_once(timeout_sec=0.01)
        self.spin_for(SETTLE_S)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()

    def take(self) -> tuple:
        stamps, latencies = self.stamps, self.latencies_ns
        self.stamps, self.latencies_ns = [], []
        return stamps, latencies


def _publish_phase(receiver: _Receiver, params: str, rate: float, duration: float,
                   reliable: bool) -> dict:
    """Run one publisher process at ``rate`` for ``duration``; return its loss and latency."""
    publisher = subprocess.Popen(
        [sys.executable, "-m", "cdpr_dq.bench.node", "--publish", "--rate", str(rate),
         "--duration", str(duration), "--params", params] + (["--reliable"] if reliable else []),
        env=_child_env(), stdout=subprocess.PIPE, text=True)
    receiver.take()
    before = receiver.node_messages
    receiver.spin_while(publisher)
    receiver.spin_for(DIAGNOSTICS_WAIT_S)
    report = json.loads(publisher.stdout.read().strip().splitlines()[-1])
    stamps, latencies = receiver.take()
    received = len(set(stamps))
    latencies_ms = np.array(latencies) / 1e6
    return {
        "rate_hz": rate,
        "achieved_rate_hz": report["published"] / max(report["elapsed_s"], 1e-9),
        "published": report["published"],
        "received": received,
        "lost": report["published"] - received,
        "node_received": receiver.node_messages - before,
        "latency_p50_ms": float(np.percentile(latencies_ms, 50)) if received else float("nan"),
        "latency_p99_ms": float(np.percentile(latencies_ms, 99)) if received else float("nan"),
        "latency_max_ms": float(latencies_ms.max()) if received else float("nan"),
    }


def run(args: argparse.Namespace) -> dict:
    """Run both phases against a fresh fk_node process; return the figures."""
    import rclpy
    params = args.params or str(config_path("lab_frame.yaml"))
    robot = CableRobot.from_yaml(params)
    results = {"estimator_in_process": estimator_cost_us(robot),
               "estimate_batch": batch_throughput(robot)}
    node = subprocess.Popen(
        [sys.executable, "-m", "cdpr_dq.nodes.fk_node", "--ros-args", "--params-file", params,
         "-p", f"input_reliable:={'true' if args.reliable else 'false'}",
         "--log-level", "error"], env=_child_env())
    context = rclpy.Context()
    rclpy.init(context=context)
    receiver = None
    try:
        receiver = _Receiver(context)
        deadline = time.monotonic() + 30.0
        while receiver.subscription.get_publisher_count() == 0:
            if node.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("fk_node did not start")
            receiver.spin_for(0.1)
        cpu_before, wall_before = _cpu_seconds(node.pid), time.monotonic()
        phase = _publish_phase(receiver, params, args.rate, args.duration, args.reliable)
        wall = time.monotonic() - wall_before
        phase["node_cpu_percent"] = 100.0 * (_cpu_seconds(node.pid) - cpu_before) / wall
        results["latency"] = phase
        steps = []
        rate = 1000.0
        while rate <= args.max_rate:
            step = _publish_phase(receiver, params, rate, args.step_duration, args.reliable)
            steps.append({key: step[key] for key in (
                "rate_hz", "achieved_rate_hz", "lost", "latency_p50_ms", "latency_p99_ms")})
            if step["lost"] > 0:
                break
            rate += 1000.0
        lossless = [step["achieved_rate_hz"] for step in steps if step["lost"] == 0]
        results["rate_steps"] = steps
        results["max_lossless_rate_hz"] = max(lossless) if lossless else 0.0
    finally:
        if receiver is not None:
            receiver.close()
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=10)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
        rclpy.try_shutdown(context=context)
    results["targets"] = {"p99_ms_at_1khz": 1.0, "loss_at_1khz": 0, "sustained_hz": 3000}
    return results


def publish(rate: float, duration: float, params: str, reliable: bool) -> dict:
    """
    Publish JointState at ``rate`` Hz for ``duration`` s once fk_node listens.

    Runs in its own process (``--publish``); stamps each message with the wall clock just
    before publishing and returns the count and elapsed time.
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    robot = CableRobot.from_yaml(params)
    lengths, rates = trajectory_messages(robot)
    rclpy.init()
    node = rclpy.create_node("bench_node_publisher")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE) if reliable else \
        qos_profile_sensor_data
    publisher = node.create_publisher(JointState, "cable_states", qos)
    messages = []
    for k in range(len(lengths)):
        message = JointState()
        message.name = list(robot.cable_names)
        message.position = lengths[k].tolist()
        message.velocity = rates[k].tolist()
        messages.append(message)
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    period = 1.0 / rate
    count = int(round(rate * duration))
    start = time.monotonic()
    for k in range(count):
        target = start + k * period
        wait = target - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        message = messages[k % len(messages)]
        now = time.time_ns()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(now, 1_000_000_000)
        publisher.publish(message)
    elapsed = time.monotonic() - start
    node.destroy_node()
    rclpy.try_shutdown()
    return {"published": count, "elapsed_s": elapsed}


def main(argv: Optional[list] = None) -> int:
    """Entry point of the publisher process (``python -m cdpr_dq.bench.node --publish``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--publish", action="store_true", required=True)
    parser.add_argument("--rate", type=float, required=True)
    parser.add_argument("--duration", type=float, required=True)
    parser.add_argument("--params", required=True)
    parser.add_argument("--reliable", action="store_true")
    args = parser.parse_args(argv)
    print(json.dumps(publish(args.rate, args.duration, args.params, args.reliable)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
