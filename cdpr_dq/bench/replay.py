"""
Replay throughput: messages/s of ``cdpr-dq replay`` end to end on a 1 kHz, 8-cable bag.

A bag of ``--seconds`` s of /cable_states at 1 kHz (lab_frame robot, a looping trajectory,
0.2 mm noise) is simulated into a temporary directory, then replayed ``--repeat`` times.  The
baselines run in the same process on the same bag: reading the raw messages with rosbags, and
reading plus deserializing every message with rosbags (the per-message cost a replay built on
``deserialize_cdr`` would pay before any estimation), so the I/O share of the total shows.
The stage times (read + decode, estimate, write) come from one extra instrumented replay.
Then every pose of the last replay's output is checked against fk_node's path on the same
bag, one :meth:`~cdpr_dq.estimation.estimator.CableStateEstimator.process` call a message:
the stamps and the poses must be equal bit for bit, or the bench stops (issue 10: the replay
runs the node's estimator exactly).
Target (reported, not enforced): at least 100,000 messages/s end to end (issue 10).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET = 100_000.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark options (all with defaults)."""
    parser.add_argument('--seconds', type=float, default=60.0,
                        help='length of the generated 1 kHz bag, s (default: %(default)s)')
    parser.add_argument('--repeat', type=int, default=3,
                        help='end-to-end replays to take the median of (default: %(default)s)')


def _waypoints():
    from cdpr_dq.motion.waypoints import make_waypoints
    times = np.array([0.0, 2.5, 5.0, 7.5, 10.0])
    yaw = np.radians([0.0, 10.0, -10.0, 5.0, 0.0]) / 2
    quaternions = np.stack([np.cos(yaw), 0 * yaw, 0 * yaw, np.sin(yaw)], axis=1)
    positions = np.array([[0.0, 0.0, 1.2], [0.5, 0.3, 1.4], [-0.4, 0.4, 1.0],
                          [-0.3, -0.4, 1.5], [0.0, 0.0, 1.2]])
    return make_waypoints(times, quaternions, positions)


def make_bag(path: Path, seconds: float, robot) -> int:
    """Simulate ``seconds`` s of 8-cable states at 1 kHz into ``path``; return the count."""
    from cdpr_dq.cli.simulate import write_bag
    from cdpr_dq.motion.simulation import Measurements, simulate_trajectory
    from cdpr_dq.motion.trajectory import Trajectory
    trajectory = Trajectory(_waypoints())
    loops = int(np.ceil(seconds / trajectory.duration))
    parts = [simulate_trajectory(robot, trajectory, 1000.0, 2e-4, 1e-3, seed=k,
                                 start_ns=k * int(trajectory.duration * 1e9))
             for k in range(loops)]
    # Each loop ends where the next starts: drop the duplicated end sample. (tensions is
    # None: the lab robot's cables are rigid.)
    joined = [None if getattr(parts[0], f) is None else
              np.concatenate([getattr(p, f)[:-1] for p in parts])
              for f in Measurements.__dataclass_fields__]
    count = int(round(seconds * 1000))
    measurements = Measurements(*[None if a is None else a[:count] for a in joined])
    measurements = Measurements(measurements.stamps_ns + 1_700_000_000 * 10 ** 9,
                                *[getattr(measurements, f) for f in
                                  list(Measurements.__dataclass_fields__)[1:]])
    write_bag(path, robot.cable_names, measurements)
    return count


def _rosbags_baselines(path: Path) -> dict:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    start = time.perf_counter()
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == '/cable_states']
        raws = [raw for _, _, raw in reader.messages(conns)]
    read_s = time.perf_counter() - start
    start = time.perf_counter()
    for raw in raws:
        store.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
    deserialize_s = time.perf_counter() - start
    return {'count': len(raws), 'read_s': read_s, 'deserialize_s': deserialize_s}


def _stages(path: Path, output: Path, robot, settings) -> dict:
    """Time the stages of one replay run one after the other (no overlap)."""
    from cdpr_dq.bags import mcap_writer, reader as bag
    from cdpr_dq.bags.topics import EstimateTopics
    from cdpr_dq.estimation.estimator import CableStateEstimator
    start = time.perf_counter()
    raws, times, _ = bag.read_raw(path, '/cable_states')
    read = time.perf_counter()
    states = bag.decode_joint_states(raws, times)
    decoded = time.perf_counter()
    estimates = CableStateEstimator(robot, settings).process_stream(
        states.names, states.name_index, states.positions, states.position_counts,
        states.velocities, states.velocity_counts, states.efforts, states.effort_counts,
        states.stamps, states.log_times)
    estimated = time.perf_counter()
    with mcap_writer.BagWriter(output, overwrite=True) as writer:
        EstimateTopics(writer, '/cable_states').write(states, estimates)
    written = time.perf_counter()
    return {'read_s': read - start, 'decode_s': decoded - read,
            'estimate_s': estimated - decoded, 'write_s': written - estimated}


def node_equal_poses(source: Path, output: Path, robot, settings) -> int:
    """
    Return how many ``/pose`` messages of ``output`` equal the per-message path on ``source``.

    Each input message goes through its own ``CableStateEstimator.process`` call, as fk_node
    runs it; the replayed poses are read as :func:`cdpr_dq.cli.report.read_poses` reads
    them. Raises RuntimeError naming the first message whose stamp or pose (m, and the unit
    quaternion) is not equal, or when the counts differ.
    """
    from cdpr_dq.bags import reader as bag
    from cdpr_dq.cli.report import read_poses
    from cdpr_dq.estimation.estimator import CableStateEstimator, Estimate
    states = bag.read_joint_states(source)
    node = CableStateEstimator(robot, settings)
    expected = [node.process(*states.message(i), int(states.stamps[i]), int(states.log_times[i]))
                for i in range(len(states))]
    estimates = [e for e in expected if isinstance(e, Estimate)]
    poses = read_poses(output, '/pose')
    if len(poses.stamps) != len(estimates):
        raise RuntimeError(f'replay wrote {len(poses.stamps)} poses, the per-message path '
                           f'{len(estimates)}')
    for k, estimate in enumerate(estimates):
        if poses.stamps[k] != estimate.stamp_ns or \
                not np.array_equal(poses.positions[k], estimate.position) or \
                not np.array_equal(poses.quaternions[k], estimate.orientation):
            raise RuntimeError(f'replay pose {k} (stamp {poses.stamps[k]} ns) differs from '
                               'the per-message path')
    return len(estimates)


def run(args: argparse.Namespace) -> dict:
    """Generate the bag, time the baselines, the stages and the end-to-end replays."""
    from cdpr_dq.bags.replay import replay
    from cdpr_dq.estimation.estimator import EstimatorSettings
    from cdpr_dq.resources import config_path
    from cdpr_dq.model.robot import CableRobot
    robot = CableRobot.from_yaml(config_path('lab_frame.yaml'))
    settings = EstimatorSettings()
    with tempfile.TemporaryDirectory(prefix='cdpr_dq_bench_replay_') as directory:
        source = Path(directory) / 'input'
        output = Path(directory) / 'output'
        count = make_bag(source, args.seconds, robot)
        base = _rosbags_baselines(source)
        stages = _stages(source, output, robot, settings)
        runs = []
        for _ in range(max(args.repeat, 1)):
            summary = replay(source, output, robot, settings, overwrite=True)
            runs.append(summary.seconds)
        size = sum(p.stat().st_size for p in output.iterdir())
        equal = node_equal_poses(source, output, robot, settings)
    median = statistics.median(runs)
    io_s = stages['read_s'] + stages['decode_s'] + stages['write_s']
    total_stages = io_s + stages['estimate_s']
    return {
        'messages': count,
        'cables': robot.n,
        'output_bytes': size,
        'replay_s_median': median,
        'replay_msgs_per_s': count / median,
        'target_msgs_per_s': TARGET,
        'meets_target': count / median >= TARGET,
        'stages_s': stages,
        'io_fraction': io_s / total_stages,
        'poses_equal_to_per_message_path': equal,
        'baselines': {
            'rosbags_read_msgs_per_s': base['count'] / base['read_s'],
            'rosbags_read_deserialize_msgs_per_s':
                base['count'] / (base['read_s'] + base['deserialize_s']),
            'bulk_read_decode_msgs_per_s':
                count / (stages['read_s'] + stages['decode_s']),
            'replay_vs_rosbags_deserialize_only':
                (count / median) / (base['count'] / (base['read_s'] + base['deserialize_s'])),
        },
    }
