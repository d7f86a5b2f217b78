"""
fk_node end to end over loopback DDS: latency, loss, CPU and the highest lossless rate.

Three processes: ``fk_node`` (default parameters: sensor-data QoS on ``cable_states``), a
publisher of JointState messages (8 lab_frame cables, lengths and length rates along a circle,
pre-built, header stamp = wall clock at publish) and this process, which receives ``pose``
(serialized, only the header stamp read, no executor) and takes latency = receive time −
header stamp (one clock, one machine), split at the node's publish (the DDS source
timestamp) into time to the node's publish and transport to this process. Phase 1:
``--rate`` Hz for ``--duration`` s: latency p50/p99/max, messages lost, CPU of the node
process (utime+stime from /proc/<pid>/stat over the publishing time, and per message), of
the publisher and of this receiver. Phase 2: the rate stepped up 1, 2, 3, ... kHz for
``--step-duration`` s each until messages are lost; the highest rate without loss is
reported. Phase 3 (unless ``--no-listener``): phase 1 again beside a fourth process, a
Python node subscribed to ``pose``, ``twist`` and ``odom`` as a user's node would be
(:func:`listen`: an executor, deserialized messages, reliable depth 10), so that the node
under test shares the cores and its outputs' readers with it. The phases are then run the
same way against :mod:`cdpr_dq.bench.echo_node` (one PoseStamped per JointState, nothing
else, taken and published serialized as fk_node does): rclpy's floor on this machine, to
which fk_node's figures compare. Also, in this process, the cost of
:meth:`CableStateEstimator.process` per message and the throughput of ``process_stream``
against the per-message path (the offline replay's bound).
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
from typing import Callable, List, Optional

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.bags import cdr
from cdpr_dq.bench.isolation import bench_domain, check_domain_free, child_env
from cdpr_dq.bench.report import check_target
from cdpr_dq.cli.errors import CliError
from cdpr_dq.resources import config_path
from cdpr_dq.model.robot import CableRobot

MESSAGES_PER_CIRCLE = 2000
SETTLE_S = 1.0
LINGER_S = 0.2
"""The publisher's wait between its last message and its exit."""
DIAGNOSTICS_WAIT_S = 1.1
PACED_SLEEP_S = 0.0005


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
    parser.add_argument("--spin-wait", type=float, default=0.0,
                        help="fk_node spin_wait_s: poll this long before sleeping (default 0)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the echo-node baseline (same phases, no estimation)")
    parser.add_argument("--no-listener", action="store_true",
                        help="skip phase 3 (phase 1 beside a user's Python node subscribed "
                             "to pose, twist and odom)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID of the bench's nodes (default: one of its own, "
                             "1 + pid mod 100); it must have no other user of cable_states "
                             "or pose")
    parser.add_argument("--pin", action="store_true",
                        help="pin the node under test to the last core, the publisher and "
                             "the receiver to the others")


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
    """
    Return µs per message of the estimator in-process: back to back and paced.

    For :meth:`CableStateEstimator.process` (fields as Python lists) and for
    :meth:`CableStateEstimator.process_serialized` (fk_node's path: CDR bytes in, its four
    serialized outputs written). Back to back: median and p99 wall time of a tight loop.
    Paced: median thread CPU time when the thread sleeps ``PACED_SLEEP_S`` before each call,
    as the node sleeps between messages at 1 kHz; on this machine (a virtual one) the first
    microseconds after a sleep run much slower, so the ratio is what the live node pays for
    waking up.
    """
    from cdpr_dq.bags import cdr
    from cdpr_dq.estimation.estimator import CableStateEstimator
    lengths, rates = trajectory_messages(robot, count)
    names = list(robot.cable_names)
    stamps = 1_000_000 * (np.arange(count) + 1)
    raws = [bytes(row) for row in cdr.serialize_joint_states(names, stamps, lengths, rates)]
    lengths, rates = lengths.tolist(), rates.tolist()
    outputs = cdr.EstimateMessages("world", "platform")

    def plain(estimator, k):
        estimator.process(names, lengths[k], rates[k], (), int(stamps[k]))

    def serialized(estimator, k, decoder=cdr.JointStateDecoder()):
        estimator.process_serialized(raws[k], decoder, 0, outputs)

    result = {}
    for name, call in (("", plain), ("serialized_", serialized)):
        times, paced = [], []
        estimator = CableStateEstimator(robot)
        for k in range(count):
            start = time.perf_counter()
            call(estimator, k)
            times.append(time.perf_counter() - start)
        estimator = CableStateEstimator(robot)
        for k in range(count):
            time.sleep(PACED_SLEEP_S)
            start = time.thread_time_ns()
            call(estimator, k)
            paced.append(time.thread_time_ns() - start)
        times_us = np.array(times[10:]) * 1e6
        paced_us = np.array(paced[10:]) / 1e3
        result.update({f"{name}median_us": float(np.median(times_us)),
                       f"{name}p99_us": float(np.percentile(times_us, 99)),
                       f"{name}messages_per_s": float(1e6 / np.median(times_us)),
                       f"{name}paced_cpu_median_us": float(np.median(paced_us)),
                       f"{name}paced_over_back_to_back":
                           float(np.median(paced_us) / np.median(times_us))})
    return result


def stream_throughput(robot: CableRobot, count: int = 4000) -> dict:
    """
    Return messages/s of the per-message path and of one process_stream call, same messages.

    Lengths with 0.1 mm noise and length rates along :func:`trajectory_messages`; both paths
    run the same compiled kernel (replay uses the stream), so the ratio is the per-call
    overhead of the Python API. Best of three alternating runs each, after a first call of
    each has loaded its kernel.
    """
    from cdpr_dq.estimation.estimator import CableStateEstimator
    lengths, rates = trajectory_messages(robot, count)
    lengths = lengths + np.random.default_rng(0).normal(0.0, 1e-4, lengths.shape)
    names = list(robot.cable_names)
    stamps = 1_000_000 * (np.arange(count) + 1)
    counts = np.full(count, robot.n)

    def run_stream(rows: int) -> float:
        stream = CableStateEstimator(robot)
        start = time.perf_counter()
        stream.process_stream([names], np.zeros(rows, dtype=np.int64), lengths[:rows],
                              counts[:rows], rates[:rows], counts[:rows], np.zeros((rows, 1)),
                              np.zeros(rows, dtype=np.int64), stamps[:rows], stamps[:rows])
        return rows / (time.perf_counter() - start)

    def run_single() -> float:
        single = CableStateEstimator(robot)
        start = time.perf_counter()
        for k in range(count):
            single.process(names, lengths[k], rates[k], (), int(stamps[k]))
        return count / (time.perf_counter() - start)

    # Both entry points loaded from the cache first (a tenth of a second each); then the
    # best of three alternating runs of each.
    run_stream(2)
    run_single()
    per_message = streamed = 0.0
    for _ in range(3):
        per_message = max(per_message, run_single())
        streamed = max(streamed, run_stream(count))
    return {"process_messages_per_s": per_message, "stream_messages_per_s": streamed,
            "stream_over_process": streamed / per_message}


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Receiver:
    """
    Raw subscription to ``pose`` in this process, recording (header stamp, receive time).

    Kept as light as a receiver can be in Python, so that the figure is the node's: no
    executor (one wait set over its two subscriptions), the pose taken serialized and only
    its header stamp read from the CDR bytes, ``/diagnostics`` (once a second) deserialized
    for the node's own message count.
    """

    def __init__(self, context, domain_id: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.node = Node("bench_node_receiver", context=context)
        self._context = context
        self.domain_id = domain_id
        """The bench's domain: its child processes run there too (:func:`child_env`)."""
        self._pose_type, self._diagnostics_type = PoseStamped, DiagnosticArray
        self.stamps: List[int] = []
        self.sent_ns: List[int] = []
        self.received_ns: List[int] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.subscription = self.node.create_subscription(PoseStamped, "pose", _unused, qos,
                                                          raw=True)
        self.diagnostics = self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                                         _unused, qos)
        self._wait_set = _rclpy.WaitSet(2, 0, 0, 0, 0, 0, context.handle)
        self.node_messages = 0
        cdr.prepare()  # the compiled stamp reader, loaded before the first pose

    def _take_poses(self) -> None:
        handle, stamps, received = self.subscription.handle, self.stamps, self.received_ns
        while True:
            with handle:
                taken = handle.take_message(self._pose_type, True)
            if taken is None:
                return
            received.append(time.time_ns())
            # The writer's source timestamp: when the node published (same clock).
            self.sent_ns.append(taken[1]["source_timestamp"])
            data = taken[0]
            stamps.append(cdr.stamp_ns(data))

    def _take_diagnostics(self) -> None:
        handle = self.diagnostics.handle
        while True:
            with handle:
                taken = handle.take_message(self._diagnostics_type, False)
            if taken is None:
                return
            for status in taken[0].status:
                for item in status.values:
                    if item.key == "messages":
                        self.node_messages += int(item.value)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self._wait(0.01)

    def spin_while(self, process: subprocess.Popen) -> None:
        while process.poll() is None:
            self._wait(0.01)
        self.spin_for(SETTLE_S)

    def _wait(self, timeout_s: float) -> None:
        wait_set = self._wait_set
        pose, diagnostics = self.subscription.handle, self.diagnostics.handle
        with pose, diagnostics, self._context.handle:
            wait_set.clear_entities()
            wait_set.add_subscription(pose)
            wait_set.add_subscription(diagnostics)
            wait_set.wait(int(timeout_s * 1e9))
        self._take_poses()
        self._take_diagnostics()

    def close(self) -> None:
        self.node.destroy_node()

    def take(self) -> tuple:
        stamps, sent, received = self.stamps, self.sent_ns, self.received_ns
        self.stamps, self.sent_ns, self.received_ns = [], [], []
        return stamps, sent, received


def _unused(message) -> None:
    """Ignore ``message``: no executor spins the receiver, it takes messages itself."""


def _publish_phase(receiver: _Receiver, target: subprocess.Popen, params: str, rate: float,
                   duration: float, reliable: bool, cpus: Optional[set]) -> dict:
    """Run one publisher process at ``rate`` for ``duration``; return loss, latency, CPU."""
    publisher = subprocess.Popen(
        [sys.executable, "-m", "cdpr_dq.bench.node", "--publish", "--rate", str(rate),
         "--duration", str(duration), "--params", params] + (["--reliable"] if reliable else []),
        env=child_env(receiver.domain_id), stdout=subprocess.PIPE, text=True)
    if cpus is not None:
        os.sched_setaffinity(publisher.pid, cpus)
    receiver.take()
    before = receiver.node_messages
    cpu_target, cpu_self = _cpu_seconds(target.pid), _cpu_seconds(os.getpid())
    receiver.spin_while(publisher)
    cpu_target = _cpu_seconds(target.pid) - cpu_target
    cpu_self = _cpu_seconds(os.getpid()) - cpu_self
    receiver.spin_for(DIAGNOSTICS_WAIT_S)
    report = json.loads(publisher.stdout.read().strip().splitlines()[-1])
    stamps, sent_ns, received_ns = receiver.take()
    received = len(set(stamps))
    if received > report["published"]:
        raise CliError(f"{received} poses for {report['published']} messages published: "
                       f"another publisher joined ROS_DOMAIN_ID {receiver.domain_id} during "
                       "the run; run the bench on a free domain (--domain-id)")
    stamps = np.array(stamps)
    latencies_ms = (np.array(received_ns) - stamps) / 1e6
    in_node_ms = (np.array(sent_ns) - stamps) / 1e6
    published = report["published"]
    return {
        "rate_hz": rate,
        "achieved_rate_hz": published / max(report["elapsed_s"], 1e-9),
        "published": published,
        "received": received,
        "lost": published - received,
        "node_received": receiver.node_messages - before,
        "latency_p50_ms": float(np.percentile(latencies_ms, 50)) if received else float("nan"),
        "latency_p99_ms": float(np.percentile(latencies_ms, 99)) if received else float("nan"),
        "latency_max_ms": float(latencies_ms.max()) if received else float("nan"),
        "stamp_to_publish_p99_ms":
            float(np.percentile(in_node_ms, 99)) if received else float("nan"),
        "publish_to_receive_p99_ms":
            float(np.percentile(latencies_ms - in_node_ms, 99)) if received else float("nan"),
        "node_cpu_percent": 100.0 * cpu_target / max(report["elapsed_s"], 1e-9),
        "node_cpu_us_per_message": 1e6 * cpu_target / max(published, 1),
        "publisher_cpu_percent": 100.0 * report["cpu_s"] / max(report["elapsed_s"], 1e-9),
        "receiver_cpu_percent": 100.0 * cpu_self / max(report["elapsed_s"], 1e-9),
    }


def _start(command: list, receiver: _Receiver, cpus: Optional[set]) -> subprocess.Popen:
    """Start the node under test once the previous one has left; wait until it publishes."""
    deadline = time.monotonic() + 30.0
    while receiver.subscription.get_publisher_count() > 0:
        if time.monotonic() > deadline:
            raise RuntimeError("the previous node under test did not leave the graph")
        receiver.spin_for(0.1)
    process = subprocess.Popen(command, env=child_env(receiver.domain_id))
    if cpus is not None:
        os.sched_setaffinity(process.pid, cpus)
    deadline = time.monotonic() + 30.0
    while receiver.subscription.get_publisher_count() == 0:
        if process.poll() is not None or time.monotonic() > deadline:
            _stop(process)
            raise RuntimeError(f"{command[2]} did not start")
        receiver.spin_for(0.1)
    return process


def _stop(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _listener_phase(receiver: _Receiver, target: subprocess.Popen, params: str,
                    args: argparse.Namespace, cpus: Optional[set]) -> dict:
    """Phase 1 again beside a :func:`listen` process; add what that listener received."""
    listener = subprocess.Popen(
        [sys.executable, "-m", "cdpr_dq.bench.node", "--listen"],
        env=child_env(receiver.domain_id), stdout=subprocess.PIPE, text=True)
    try:
        if cpus is not None:
            os.sched_setaffinity(listener.pid, cpus)
        if listener.stdout.readline().strip() != "ready":
            raise RuntimeError("the listener did not start")
        phase = _publish_phase(receiver, target, params, args.rate, args.duration,
                               args.reliable, cpus)
    finally:
        _stop(listener)
    report = json.loads(listener.stdout.read().strip().splitlines()[-1])
    phase["listener_received"] = report["received"]
    phase["listener_lost_pose"] = phase["published"] - report["received"]["pose"]
    phase["listener_cpu_percent"] = 100.0 * report["cpu_s"] / args.duration
    return phase


def _measure(receiver: _Receiver, command: list, params: str, args: argparse.Namespace,
             node_cpus: Optional[set], other_cpus: Optional[set]) -> dict:
    """Phases 1, 3 and the rate steps of phase 2 against one fresh node process."""
    process = _start(command, receiver, node_cpus)
    try:
        results = {"latency": _publish_phase(receiver, process, params, args.rate,
                                             args.duration, args.reliable, other_cpus)}
        if not args.no_listener:
            results["with_listener"] = _listener_phase(receiver, process, params, args,
                                                       other_cpus)
        steps = []
        rate = 1000.0
        while rate <= args.max_rate:
            step = _publish_phase(receiver, process, params, rate, args.step_duration,
                                  args.reliable, other_cpus)
            steps.append({key: step[key] for key in (
                "rate_hz", "achieved_rate_hz", "published", "received", "lost",
                "node_received", "latency_p50_ms", "latency_p99_ms", "node_cpu_percent")})
            if step["lost"] > 0:
                break
            rate += 1000.0
    finally:
        _stop(process)
    lossless = [step["achieved_rate_hz"] for step in steps if step["lost"] == 0]
    results["rate_steps"] = steps
    results["max_lossless_rate_hz"] = max(lossless) if lossless else 0.0
    return results


def run(args: argparse.Namespace) -> dict:
    """Run both phases against fk_node, then against the echo baseline; return the figures."""
    import rclpy
    domain_id = bench_domain(args.domain_id)
    params = args.params or str(config_path("lab_frame.yaml"))
    robot = CableRobot.from_yaml(params)
    results = {"estimator_in_process": estimator_cost_us(robot),
               "stream": stream_throughput(robot)}
    node_cpus = other_cpus = None
    if args.pin:
        cores = sorted(os.sched_getaffinity(0))
        if len(cores) < 2:
            raise RuntimeError("--pin needs at least two cores")
        node_cpus, other_cpus = {cores[-1]}, set(cores[:-1])
        os.sched_setaffinity(0, other_cpus)
    fk_command = [sys.executable, "-m", "cdpr_dq.nodes.fk_node", "--ros-args",
                  "--params-file", params,
                  "-p", f"input_reliable:={'true' if args.reliable else 'false'}",
                  "-p", f"spin_wait_s:={float(args.spin_wait)!r}", "--log-level", "error"]
    echo_command = [sys.executable, "-m", "cdpr_dq.bench.echo_node"]
    from cdpr_dq.nodes.fk_node import configure_transport
    configure_transport(os.environ)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    receiver = None
    try:
        check_domain_free(context, domain_id)
        receiver = _Receiver(context, domain_id)
        results.update(_measure(receiver, fk_command, params, args, node_cpus, other_cpus))
        if not args.no_baseline:
            echo = _measure(receiver, echo_command, params, args, node_cpus, other_cpus)
            for phase in [echo.get("latency", {}), echo.get("with_listener", {}),
                          *echo["rate_steps"]]:  # the echo node has no diagnostics
                phase.pop("node_received", None)
            results["echo_baseline"] = echo
    finally:
        if receiver is not None:
            receiver.close()
        rclpy.try_shutdown(context=context)
    results["domain_id"] = domain_id
    results["pinned"] = bool(args.pin)
    results["spin_wait_s"] = float(args.spin_wait)
    results.update(against_targets(results))
    return results


def against_targets(results: dict) -> dict:
    """
    Return fk_node's figures over the echo node's of the same run, and issue 10's targets.

    ``vs_echo``: CPU per message, latency p99 and its stamp → publish part of phase 1, each
    fk_node's over the echo baseline's (absent with ``--no-baseline``), and the CPU per
    message of phase 3, where the listener reads three of fk_node's outputs and one of the
    echo node's. ``targets``: the phase-1 ratios at most 1.3 and 1.5, nothing lost in
    phase 1 and beside the listener, and a lossless rate step of at least 5 kHz.
    """
    fk = results["latency"]
    targets = {"lost_at_rate": check_target(fk["lost"], 0, "max"),
               "max_lossless_rate_hz": check_target(results["max_lossless_rate_hz"], 5000.0,
                                                    "min")}
    if "with_listener" in results:
        targets["lost_beside_listener"] = check_target(results["with_listener"]["lost"], 0,
                                                       "max")
    echo = results.get("echo_baseline", {}).get("latency")
    if echo is None:
        return {"targets": targets}
    ratios = {name: _ratio(fk, echo, key)
              for name, key in (("node_cpu", "node_cpu_us_per_message"),
                                ("latency_p99", "latency_p99_ms"),
                                ("stamp_to_publish_p99", "stamp_to_publish_p99_ms"))}
    echo_beside = results["echo_baseline"].get("with_listener")
    if "with_listener" in results and echo_beside is not None:
        ratios["node_cpu_beside_listener"] = _ratio(results["with_listener"], echo_beside,
                                                    "node_cpu_us_per_message")
    targets["node_cpu_vs_echo"] = check_target(ratios["node_cpu"], 1.3, "max")
    targets["latency_p99_vs_echo"] = check_target(ratios["latency_p99"], 1.5, "max")
    return {"vs_echo": ratios, "targets": targets}


def _ratio(fk: dict, echo: dict, key: str) -> float:
    return fk[key] / echo[key] if echo[key] > 0 else float("nan")


def publish(rate: float, duration: float, params: str, reliable: bool) -> dict:
    """
    Publish JointState at ``rate`` Hz for ``duration`` s once fk_node listens.

    Runs in its own process (``--publish``) with fk_node's Fast DDS transport setting (see
    :func:`cdpr_dq.nodes.fk_node.configure_transport`); stamps each message with the wall clock
    just before publishing and returns the count, elapsed time and CPU time.
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from cdpr_dq.nodes.fk_node import configure_transport
    configure_transport(os.environ)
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
    start, cpu = time.monotonic(), time.process_time()
    for k in range(count):
        target = start + k * period
        wait = target - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        message = messages[k % len(messages)]
        now = time.time_ns()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(now, 1_000_000_000)
        publisher.publish(message)
    elapsed, cpu = time.monotonic() - start, time.process_time() - cpu
    # Destroyed at once, the node lost its last message now and then (a 1 kHz step's one lost
    # message was index 2999 of 3000, never received by fk_node; 2026-12-22): let it leave.
    time.sleep(LINGER_S)
    node.destroy_node()
    rclpy.try_shutdown()
    return {"published": count, "elapsed_s": elapsed, "cpu_s": cpu}


def listen() -> dict:
    """
    Subscribe to ``pose``, ``twist`` and ``odom`` as a user's node would, until SIGINT.

    Runs in its own process (``--listen``): rclpy's executor, each message deserialized
    and passed to a Python callback that reads a field, reliable depth-10 subscriptions
    (``create_subscription(..., 10)``). Prints ``ready`` once ``pose`` has a publisher
    (the others too, within 2 s: the echo node publishes ``pose`` only), then on SIGINT
    returns how many messages of each topic arrived and the process's CPU time from ready.
    """
    import signal as signals

    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cdpr_dq.nodes.fk_node import configure_transport
    configure_transport(os.environ)
    stop = []
    signals.signal(signals.SIGINT, lambda *_: stop.append(True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_node_listener")
    counts = {"pose": 0, "twist": 0, "odom": 0}
    sums = [0.0]

    def on_message(topic: str, value: Callable) -> Callable:
        def callback(message) -> None:
            counts[topic] += 1
            sums[0] += value(message)
        return callback

    subscriptions = [
        node.create_subscription(PoseStamped, "pose",
                                 on_message("pose", lambda m: m.pose.position.x), 10),
        node.create_subscription(TwistStamped, "twist",
                                 on_message("twist", lambda m: m.twist.linear.x), 10),
        node.create_subscription(Odometry, "odom",
                                 on_message("odom", lambda m: m.pose.pose.position.x), 10)]
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + 30.0
    while subscriptions[0].get_publisher_count() == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    deadline = time.monotonic() + 2.0
    while min(s.get_publisher_count() for s in subscriptions) == 0 and \
            time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    print("ready", flush=True)
    counts.update(dict.fromkeys(counts, 0))
    cpu = time.process_time()
    while not stop:
        executor.spin_once(timeout_sec=0.05)
    cpu = time.process_time() - cpu
    node.destroy_node()
    rclpy.try_shutdown()
    return {"received": counts, "cpu_s": cpu}


def main(argv: Optional[list] = None) -> int:
    """Entry point of the helpers (``python -m cdpr_dq.bench.node --publish|--listen``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    role = parser.add_mutually_exclusive_group(required=True)
    role.add_argument("--publish", action="store_true")
    role.add_argument("--listen", action="store_true")
    parser.add_argument("--rate", type=float)
    parser.add_argument("--duration", type=float)
    parser.add_argument("--params")
    parser.add_argument("--reliable", action="store_true")
    args = parser.parse_args(argv)
    if args.listen:
        print(json.dumps(listen()), flush=True)
        return 0
    if args.rate is None or args.duration is None or args.params is None:
        parser.error("--publish needs --rate, --duration and --params")
    print(json.dumps(publish(args.rate, args.duration, args.params, args.reliable)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
