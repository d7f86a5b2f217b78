"""``cdpr-dq simulate`` and ``cdpr-dq replay``: truth recovered, node equality, bad inputs."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from cdpr_dq.bags import cdr, mcap_writer, reader as bag
from cdpr_dq.cli import main

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
WAYPOINTS = {'frame_id': 'world', 'waypoints': [
    {'time': 0.0, 'position': [0.0, 0.0, 1.2]},
    {'time': 1.0, 'position': [0.3, 0.2, 1.3], 'orientation': {'yaw': 15.0}},
    {'time': 2.0, 'position': [-0.2, 0.1, 1.1], 'orientation': {'roll': 5.0, 'pitch': -5.0}}]}


@pytest.fixture(scope='module')
def files(tmp_path_factory, request):
    """Write a waypoint file and simulate a bag with noise; return paths."""
    root = tmp_path_factory.mktemp('cli')
    params = Path(request.config.rootpath) / 'config' / 'lab_frame.yaml'
    waypoints = root / 'wp.yaml'
    waypoints.write_text(yaml.safe_dump(WAYPOINTS))
    sim = root / 'sim'
    assert main(['simulate', '--params', str(params), '--waypoints', str(waypoints),
                 '--output', str(sim), '--rate', '100', '--noise', '0.0002',
                 '--seed', '4']) == 0
    return {'root': root, 'params': params, 'waypoints': waypoints, 'sim': sim}


def read_topic(path, topic):
    """Return [(log_time, message)] of a topic, via rosbags."""
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            return []
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(conns)]


def stamp(msg):
    """Return a header stamp in ns."""
    return msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec


def test_simulate_then_replay_recovers_the_truth(files, capsys):
    out = files['root'] / 'replayed'
    assert main(['replay', str(files['sim']), '--output', str(out),
                 '--params', str(files['params'])]) == 0
    summary = capsys.readouterr().out
    assert 'messages in:' in summary and 'throughput' in summary
    truth = {stamp(m): m for _, m in read_topic(files['sim'], '/true_pose')}
    poses = read_topic(out, '/pose')
    assert len(poses) == len(truth) == 201
    errors = []
    for log_time, msg in poses:
        true = truth[stamp(msg)].pose
        errors.append(np.hypot.reduce([msg.pose.position.x - true.position.x,
                                       msg.pose.position.y - true.position.y,
                                       msg.pose.position.z - true.position.z]))
        q = np.array([msg.pose.orientation.w, msg.pose.orientation.x,
                      msg.pose.orientation.y, msg.pose.orientation.z])
        p = np.array([true.orientation.w, true.orientation.x, true.orientation.y,
                      true.orientation.z])
        assert abs(abs(q @ p) - 1) < 1e-5
    # 0.2 mm length noise over 8 cables with cond(Λ) ~ 10: errors of a few mm at most.
    assert np.sqrt(np.mean(np.square(errors))) < 2e-3
    copied = read_topic(out, '/cable_states')
    original = read_topic(files['sim'], '/cable_states')
    assert [t for t, _ in copied] == [t for t, _ in original]
    for (log_time, msg), (in_time, _) in zip(poses, copied):
        assert log_time in {t for t, _ in original}
    twists = read_topic(out, '/twist')
    true_twist = {stamp(m): m for _, m in read_topic(files['sim'], '/true_twist')}
    middle = twists[len(twists) // 2][1]
    reference = true_twist[stamp(middle)].twist
    assert abs(middle.twist.linear.x - reference.linear.x) < 0.05
    assert not read_topic(out, '/wrench')


def test_output_bag_opens_in_rosbags_and_mcap(files):
    out = files['root'] / 'replayed_mcap'
    assert main(['replay', str(files['sim']), '--output', str(out),
                 '--params', str(files['params']), '--twist-source', 'poses']) == 0
    mcap_file = next(out.glob('*.mcap'))
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True)
        topics = {channel.topic for channel in reader.get_summary().channels.values()}
        decoded = 0
        for schema, channel, message in reader.iter_messages(topics=['/odom']):
            msg = TYPESTORE.deserialize_cdr(message.data, schema.name)
            assert msg.child_frame_id == 'platform'
            assert message.log_time == message.publish_time
            decoded += 1
    assert topics == {'/cable_states', '/pose', '/twist', '/odom', '/fk_stats'}
    assert decoded == 201
    odom = read_topic(out, '/odom')
    cov = np.array(odom[5][1].pose.covariance).reshape(6, 6)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def stream_estimates(robot, settings, states):
    """Return the replay's estimates of decoded messages (one process_stream call)."""
    from cdpr_dq.estimation.estimator import CableStateEstimator
    estimator = CableStateEstimator(robot, settings)
    return estimator, estimator.process_stream(
        states.names, states.name_index, states.positions, states.position_counts,
        states.velocities, states.velocity_counts, states.efforts, states.effort_counts,
        states.stamps, states.log_times)


@pytest.mark.parametrize('twist_source', ['auto', 'poses', 'velocity'])
def test_replay_equals_the_node_estimator(files, twist_source):
    """The replay's kernel stream gives the node's per-message outputs bit for bit."""
    from cdpr_dq.estimation.estimator import CableStateEstimator, Estimate, EstimatorSettings
    from cdpr_dq.model.robot import CableRobot
    robot = CableRobot.from_yaml(files['params'])
    states = bag.read_joint_states(files['sim'])
    settings = EstimatorSettings(twist_source=twist_source)
    estimator, arrays = stream_estimates(robot, settings, states)
    node = CableStateEstimator(robot, settings)
    expected = [node.process(*states.message(i), int(states.stamps[i]))
                for i in range(len(states))]
    kept = [e for e in expected if isinstance(e, Estimate)]
    assert arrays.rows.tolist() == [i for i, e in enumerate(expected) if e in kept]
    assert estimator.counts == node.counts
    for row, estimate in enumerate(kept):
        assert arrays.stamps[row] == estimate.stamp_ns
        np.testing.assert_array_equal(arrays.position[row], estimate.position)
        np.testing.assert_array_equal(arrays.orientation[row], estimate.orientation)
        np.testing.assert_array_equal(arrays.pose_covariance[row], estimate.pose_covariance)
        assert arrays.has_twist[row] == (estimate.linear_velocity is not None)
        if estimate.twist is not None:
            np.testing.assert_array_equal(arrays.twist[row], estimate.twist)
        np.testing.assert_array_equal(arrays.twist_covariance[row], estimate.twist_covariance)
        assert arrays.residual_rms[row] == estimate.residual_rms
        assert arrays.iterations[row] == estimate.iterations
    assert np.all(np.isfinite(arrays.pose))


def run_cli(args, cwd, env):
    """Run cdpr-dq in a child process; return (code, stdout, stderr)."""
    result = subprocess.run([sys.executable, '-m', 'cdpr_dq.cli', *args], cwd=cwd, env=env,
                            capture_output=True, text=True, timeout=120)
    return result.returncode, result.stdout, result.stderr


def test_bad_inputs_exit_non_zero_with_one_line(files, subprocess_env, capsys):
    root = files['root']
    bad = root / 'bad'
    bad.mkdir()
    (bad / 'notabag.mcap').write_bytes(b'not an mcap file at all')
    data = next(files['sim'].glob('*.mcap')).read_bytes()
    (bad / 'truncated.mcap').write_bytes(data[:len(data) * 2 // 3])
    other = bad / 'other_robot.yaml'
    document = yaml.safe_load(Path(files['params']).read_text())
    section = document['/**']['ros__parameters']
    section['cable_names'] = [f'w{i}' for i in range(8)]
    other.write_text(yaml.safe_dump(document))
    empty = bad / 'empty'
    with mcap_writer.BagWriter(empty) as writer:
        writer.add_topic('/cable_states', cdr.JOINT_STATE)
    params = str(files['params'])
    cases = {
        'missing': ([str(bad / 'nothing')], 'no such file'),
        'not a bag': ([str(bad / 'notabag.mcap')], 'not a bag'),
        'topic': ([str(files['sim']), '--input-topic', '/nope'], 'topic /nope not in the bag'),
        'type': ([str(files['sim']), '--input-topic', '/true_pose'],
                 'expected sensor_msgs/msg/JointState'),
        'truncated': ([str(bad / 'truncated.mcap')], 'truncated or corrupt'),
        'empty': ([str(empty)], 'empty bag'),
        'names': ([str(files['sim']), '--params', str(other)], 'do not match'),
    }
    for name, (args, reason) in cases.items():
        out = bad / f'out_{name.replace(" ", "_")}'
        argv = ['replay', *args, '--output', str(out)]
        if '--params' not in args:
            argv += ['--params', params]
        assert main(argv) == 2, name
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and reason in lines[0], (name, captured.err)
        assert lines[0].startswith('cdpr-dq: error: ')
        assert not out.exists()
    leftovers = [p.name for p in bad.iterdir() if p.name.startswith('.')]
    assert leftovers == []
    existing = root / 'replayed_exists'
    existing.mkdir()
    (existing / 'metadata.yaml').write_text('x')
    assert main(['replay', str(files['sim']), '--output', str(existing), '--params',
                 params]) == 2
    assert 'exists' in capsys.readouterr().err
    code, stdout, stderr = run_cli(['replay', str(bad / 'truncated.mcap'), '--output',
                                    str(bad / 'o'), '--params', params], root, subprocess_env)
    assert code == 2 and len(stderr.strip().splitlines()) == 1
    assert 'Traceback' not in stderr


def test_irregular_stream_replays_as_the_node_processes_it(files, tmp_path, capsys):
    """Missing cables, NaN lengths, shuffled names, repeated and zero stamps, efforts."""
    from rosbags.rosbag2 import Writer

    from cdpr_dq.estimation.estimator import CableStateEstimator, Estimate, EstimatorSettings
    from cdpr_dq.model.robot import CableRobot
    robot = CableRobot.from_yaml(files['params'])
    clean = bag.read_joint_states(files['sim'])
    JointState = TYPESTORE.types['sensor_msgs/msg/JointState']
    Header = TYPESTORE.types['std_msgs/msg/Header']
    Time = TYPESTORE.types['builtin_interfaces/msg/Time']
    rng = np.random.default_rng(7)
    messages = []
    for i in range(60):
        names, lengths, rates = list(robot.cable_names), clean.positions[i, :8].copy(), \
            clean.velocities[i, :8].copy()
        stamp_ns = int(clean.stamps[i])
        efforts = rng.uniform(10, 40, 8) if i % 3 == 0 else np.zeros(0)
        if i % 7 == 3:
            lengths[2] = np.nan
        if i % 11 == 5:
            names, lengths, rates = names[1:], lengths[1:], rates[1:]
            efforts = efforts[1:] if len(efforts) else efforts
        if i % 5 == 1:
            order = rng.permutation(len(names))
            names = [names[k] for k in order]
            lengths, rates = lengths[order], rates[order]
            efforts = efforts[order] if len(efforts) else efforts
        if i == 20:
            stamp_ns = int(clean.stamps[i - 1])
        if i == 30:
            stamp_ns = 0
        raw = bytes(TYPESTORE.serialize_cdr(JointState(
            header=Header(stamp=Time(sec=stamp_ns // cdr.NS, nanosec=stamp_ns % cdr.NS),
                          frame_id=''),
            name=names, position=lengths, velocity=rates, effort=efforts), cdr.JOINT_STATE))
        messages.append((int(clean.log_times[i]) + 5, raw))
    source = tmp_path / 'irregular'
    with Writer(source, version=9) as writer:
        conn = writer.add_connection('/cable_states', cdr.JOINT_STATE, typestore=TYPESTORE)
        for log_time, raw in messages:
            writer.write(conn, log_time, raw)
    out = tmp_path / 'out'
    assert main(['replay', str(source), '--output', str(out), '--params',
                 str(files['params'])]) == 0
    summary = capsys.readouterr().out
    states = bag.read_joint_states(source)
    node = CableStateEstimator(robot, EstimatorSettings())
    expected = [node.process(*states.message(i), int(states.stamps[i]),
                             int(states.log_times[i])) for i in range(len(states))]
    rows = [i for i, e in enumerate(expected) if isinstance(e, Estimate)]
    assert 0 < len(rows) < 60
    assert f'dropped:       {60 - len(rows)} (' in summary
    poses = read_topic(out, '/pose')
    assert [t for t, _ in poses] == [int(states.log_times[i]) for i in rows]
    for (_, msg), i in zip(poses, rows):
        assert stamp(msg) == expected[i].stamp_ns
        position = [msg.pose.position.x, msg.pose.position.y, msg.pose.position.z]
        assert position == expected[i].position.tolist()
    wrenches = read_topic(out, '/wrench')
    assert len(wrenches) == sum(expected[i].force is not None for i in rows) > 0
    _, arrays = stream_estimates(robot, EstimatorSettings(), states)
    assert arrays.rows.tolist() == rows
    for k, i in enumerate(rows):
        estimate = expected[i]
        np.testing.assert_array_equal(arrays.position[k], estimate.position)
        assert arrays.stamps[k] == estimate.stamp_ns
        assert arrays.has_wrench[k] == (estimate.force is not None)
        if estimate.force is not None:
            np.testing.assert_array_equal(arrays.force[k], estimate.force)
    assert arrays.stamps[rows.index(30)] == states.log_times[30]


def test_blockwise_replay_equals_the_one_block_replay(files, tmp_path, monkeypatch):
    """Streaming in blocks (read twice, state carried across blocks) changes nothing."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from cdpr_dq.bags import replay as bag_replay
    source = tmp_path / 'sqlite'
    with Reader(files['sim']) as reader, \
            Writer(source, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=TYPESTORE)
                 for c in reader.connections}
        for conn, log_time, raw in reader.messages():
            writer.write(conns[conn.id], log_time, raw)
    args = ['--params', str(files['params']), '--twist-source', 'poses']
    assert main(['replay', str(source), '--output', str(tmp_path / 'one'), *args]) == 0
    monkeypatch.setattr(bag_replay, 'BLOCK', 37)
    assert main(['replay', str(source), '--output', str(tmp_path / 'blocks'), *args]) == 0
    for topic in ('/pose', '/twist', '/odom', '/cable_states'):
        one, blocks = read_topic(tmp_path / 'one', topic), read_topic(tmp_path / 'blocks', topic)
        assert [t for t, _ in one] == [t for t, _ in blocks] and len(one) >= 200
    for (_, a), (_, b) in zip(read_topic(tmp_path / 'one', '/pose'),
                              read_topic(tmp_path / 'blocks', '/pose')):
        assert stamp(a) == stamp(b)
        assert a.pose.position.x == b.pose.position.x
    for (_, a), (_, b) in zip(read_topic(tmp_path / 'one', '/twist'),
                              read_topic(tmp_path / 'blocks', '/twist')):
        assert a.twist.linear.y == b.twist.linear.y


def test_a_bag_shorter_than_a_batch_wave(files, tmp_path):
    waypoints = tmp_path / 'short.yaml'
    waypoints.write_text(yaml.safe_dump({'waypoints': [
        {'time': 0.0, 'position': [0.0, 0.0, 1.2]}, {'time': 0.04, 'position': [0.001, 0, 1.2]}]}))
    short = tmp_path / 'short'
    assert main(['simulate', '--params', str(files['params']), '--waypoints', str(waypoints),
                 '--output', str(short), '--rate', '100']) == 0
    assert main(['replay', str(short), '--output', str(tmp_path / 'out'), '--params',
                 str(files['params'])]) == 0
    assert len(read_topic(tmp_path / 'out', '/pose')) == 5


def _write_joint_states(path, robot, positions, stamps, log_times):
    """Write JointState messages with the robot's names (rosbags, MCAP)."""
    from rosbags.rosbag2 import Writer
    JointState = TYPESTORE.types['sensor_msgs/msg/JointState']
    Header = TYPESTORE.types['std_msgs/msg/Header']
    Time = TYPESTORE.types['builtin_interfaces/msg/Time']
    with Writer(path, version=9) as writer:
        conn = writer.add_connection('/cable_states', cdr.JOINT_STATE, typestore=TYPESTORE)
        for lengths, stamp_ns, log_time in zip(positions, stamps, log_times):
            stamp_ns = int(stamp_ns)
            writer.write(conn, int(log_time), bytes(TYPESTORE.serialize_cdr(JointState(
                header=Header(stamp=Time(sec=stamp_ns // cdr.NS, nanosec=stamp_ns % cdr.NS),
                              frame_id=''),
                name=list(robot.cable_names), position=np.asarray(lengths, dtype=float),
                velocity=np.zeros(0), effort=np.zeros(0)), cdr.JOINT_STATE)))


def test_blocks_without_any_estimate_are_written_and_their_drops_reported(
        files, tmp_path, capsys, monkeypatch):
    """
    Issue 15 item 1: a read block in which every message drops is normal input.

    A run of NaN messages longer than a read block before the good ones: the good ones are
    written, the NaN ones counted. The same bag replayed with the wrong robot file (same
    names, frame anchors three times as far out): every block drops, the replay still exits
    0, copies the input, writes no pose and reports every drop.
    """
    from cdpr_dq.bags import replay as bag_replay
    from cdpr_dq.model.robot import CableRobot
    robot = CableRobot.from_yaml(files['params'])
    clean = bag.read_joint_states(files['sim'])
    bad = 80
    positions = clean.positions[:, :8].copy()
    positions[:bad] = np.nan
    source = tmp_path / 'nan_first'
    _write_joint_states(source, robot, positions, clean.stamps, clean.log_times)
    monkeypatch.setattr(bag_replay, 'BLOCK', 37)
    out = tmp_path / 'out'
    assert main(['replay', str(source), '--output', str(out), '--params',
                 str(files['params'])]) == 0
    summary = capsys.readouterr().out
    assert f'dropped:       {bad} (too_few_cables {bad})' in summary
    poses = read_topic(out, '/pose')
    assert [t for t, _ in poses] == [int(t) for t in clean.log_times[bad:]]
    assert len(read_topic(out, '/cable_states')) == len(clean)

    wrong = tmp_path / 'wrong.yaml'
    config = yaml.safe_load(Path(files['params']).read_text())
    parameters = config['/**']['ros__parameters']
    parameters['frame_anchors'] = [3.0 * value for value in parameters['frame_anchors']]
    wrong.write_text(yaml.safe_dump(config))
    out = tmp_path / 'wrong_out'
    assert main(['replay', str(files['sim']), '--output', str(out), '--params',
                 str(wrong)]) == 0
    summary = capsys.readouterr().out
    assert f'dropped:       {len(clean)} (' in summary
    assert read_topic(out, '/pose') == []
    assert len(read_topic(out, '/cable_states')) == len(clean)
    assert not list(tmp_path.glob('*partial*'))
