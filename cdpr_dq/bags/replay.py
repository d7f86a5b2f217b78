"""
Estimate a recorded bag offline, exactly as fk_node would have live.

:func:`replay` reads the JointState messages of one topic of a rosbag2 bag (MCAP or SQLite3,
or a bare .mcap) in blocks, runs each block through
:meth:`cdpr_dq.estimation.estimator.CableStateEstimator.process_stream` (the node's compiled
per-message
kernel, with the node's warm-start rule carried from block to block) and writes the input
and the estimates to a new rosbag2 MCAP bag (:mod:`cdpr_dq.bags.topics`). The next
block is estimated in a worker thread (the kernel releases the GIL) while the main thread
writes the previous one. Stamp zero falls back to the bag's log time.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from cdpr_dq import qos

from cdpr_dq.bags import cdr, mcap_writer, reader as bag
from cdpr_dq.bags.topics import EstimateTopics
from cdpr_dq.estimation.estimator import CableStateEstimator, DropReason, EstimatorSettings
from cdpr_dq.model.robot import CableRobot

BLOCK = 10_000
"""Messages read, estimated and written at a time: memory stays bounded, and the estimation
of one block overlaps the writing of the previous."""


@dataclasses.dataclass
class ReplaySummary:
    """What a replay did."""

    messages_in: int
    messages_out: Counter
    drops: Counter
    events: Counter
    residual_median: float
    residual_max: float
    iterations_mean: float
    seconds: float

    @property
    def throughput(self) -> float:
        """Input messages per second, end to end."""
        return self.messages_in / self.seconds if self.seconds > 0 else float('inf')


def _blocks(path: Path, topic: str):
    for raws, log_times in bag.iter_raw(path, topic, block=BLOCK):
        yield bag.decode_joint_states(raws, log_times, path, topic)


def _estimate(estimator: CableStateEstimator, states: bag.JointStates):
    return estimator.process_stream(
        states.names, states.name_index, states.positions, states.position_counts,
        states.velocities, states.velocity_counts, states.efforts, states.effort_counts,
        states.stamps, states.log_times)


def _input_definition(connection) -> Optional[tuple]:
    """Return the input topic's stored message definition and its encoding, if any."""
    text = connection.msgdef.data
    if not text:
        return None
    return text, 'ros2idl' if text.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'


def _input_offers(connections) -> Optional[list]:
    """Return the input topic's recorded QoS offers (rosbags connections), if it has any."""
    offers = [qos.offer_from_rosbags(offer) for connection in connections
              for offer in getattr(connection.ext, 'offered_qos_profiles', ())
              if hasattr(offer, 'reliability')]
    return offers or None


def replay(input_path, output_path, robot: CableRobot, settings: EstimatorSettings,
           input_topic: str = '/cable_states', overwrite: bool = False,
           progress: Optional[Callable[[int, int], None]] = None) -> ReplaySummary:
    """
    Read, estimate and write; return the summary.

    ``progress(done, total)`` is called after each block. A block whose every message is
    dropped is normal input: its drops are counted and the replay goes on.

    Raises
    ------
    BagError
        For a bad or empty bag, or cable names that do not match the robot's (names the robot
        lacks are found in the block that has them; cables no message names, at the end).
        The output is then not written.

    """
    start = time.perf_counter()
    input_path, output_path = Path(input_path), Path(output_path)
    mcap_writer.check_output_path(output_path, overwrite)
    with bag.open_reader(input_path) as reader:
        connections = bag.topic_connections(reader, input_path, input_topic, cdr.JOINT_STATE)
    total = sum(connection.msgcount for connection in connections)
    estimator = CableStateEstimator(robot, settings)
    names: set = set()
    residuals, iterations = [], []
    done = 0
    with mcap_writer.BagWriter(output_path, overwrite=overwrite) as writer, \
            concurrent.futures.ThreadPoolExecutor(1) as worker:
        topics = EstimateTopics(writer, input_topic, _input_definition(connections[0]),
                                _input_offers(connections))
        pending = None
        for states in _blocks(input_path, input_topic):
            names.update(*states.names)
            unknown = set().union(*states.names) - set(robot.cable_names)
            if unknown:
                bag.check_cable_names(states.names, robot.cable_names, input_path)
            submitted = (states, worker.submit(_estimate, estimator, states))
            if pending is not None:
                done += _write(topics, *pending, residuals, iterations)
                if progress is not None:
                    progress(done, total)
            pending = submitted
        if pending is None:
            raise bag.BagError(f'{input_path}: empty bag (no messages on {input_topic})')
        done += _write(topics, *pending, residuals, iterations)
        if progress is not None:
            progress(done, total)
        bag.check_cable_names([tuple(names)], robot.cable_names, input_path)
    residual = np.concatenate(residuals)
    reasons = {reason.value for reason in DropReason}
    counts = estimator.counts
    drops = Counter({k.value: v for k, v in counts.items() if k.value in reasons})
    events = Counter({k.value: v for k, v in counts.items() if k.value not in reasons})
    nothing = float('nan')
    return ReplaySummary(
        done, topics.counts, drops, events,
        float(np.median(residual)) if residual.size else nothing,
        float(np.max(residual)) if residual.size else nothing,
        float(np.mean(np.concatenate(iterations))) if residual.size else nothing,
        time.perf_counter() - start)


def _write(topics: EstimateTopics, states: bag.JointStates, future, residuals: list,
           iterations: list) -> int:
    """Write one estimated block; return its message count."""
    estimates = future.result()
    topics.write(states, estimates)
    residuals.append(estimates.residual_rms)
    iterations.append(estimates.iterations)
    return len(states)
