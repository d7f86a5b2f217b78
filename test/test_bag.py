"""Tests of cdpr_dq.bags.reader: bulk JointState decoding, CDR output, MCAP writing, bad bags."""

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cdpr_dq.bags import cdr, mcap_writer, reader as bag

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JointState = TYPESTORE.types['sensor_msgs/msg/JointState']
Header = TYPESTORE.types['std_msgs/msg/Header']
Time = TYPESTORE.types['builtin_interfaces/msg/Time']
NAMES = tuple(f'cable_{i}' for i in range(8))


def joint_state(stamp_ns, names=NAMES, position=None, velocity=(), effort=(), frame_id=''):
    """Return serialized JointState bytes."""
    position = np.arange(len(names), dtype=float) if position is None else position
    msg = JointState(
        header=Header(stamp=Time(sec=int(stamp_ns // cdr.NS), nanosec=int(stamp_ns % cdr.NS)),
                      frame_id=frame_id),
        name=list(names), position=np.asarray(position, dtype=float),
        velocity=np.asarray(velocity, dtype=float), effort=np.asarray(effort, dtype=float))
    return bytes(TYPESTORE.serialize_cdr(msg, cdr.JOINT_STATE))


def write_rosbags(path, messages, topic='/cable_states', msgtype=cdr.JOINT_STATE,
                  storage=StoragePlugin.MCAP):
    """Write ``(log_time, raw)`` pairs with the rosbags writer (an independent writer)."""
    with Writer(path, version=9, storage_plugin=storage) as writer:
        conn = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
        for log_time, raw in messages:
            writer.write(conn, log_time, raw)


def sample_messages(count=50, velocity=True, effort=False):
    """Return ``(log_time, raw, position, velocity)`` tuples of a plain uniform stream."""
    rng = np.random.default_rng(1)
    out = []
    for i in range(count):
        stamp = 1_700_000_000 * cdr.NS + i * 1_000_000
        position = rng.uniform(0.5, 3.0, len(NAMES))
        vel = rng.normal(size=len(NAMES)) if velocity else np.zeros(0)
        eff = rng.uniform(10, 50, len(NAMES)) if effort else np.zeros(0)
        out.append((stamp + 17, joint_state(stamp, position=position, velocity=vel, effort=eff),
                    position, vel))
    return out


def test_bulk_decode_matches_rosbags_on_uniform_stream(tmp_path):
    messages = sample_messages()
    write_rosbags(tmp_path / 'in', [(t, raw) for t, raw, _, _ in messages])
    states = bag.read_joint_states(tmp_path / 'in', '/cable_states')
    assert states.names == (NAMES,)
    assert len(states) == len(messages)
    for i, (log_time, raw, position, velocity) in enumerate(messages):
        msg = TYPESTORE.deserialize_cdr(raw, cdr.JOINT_STATE)
        names, pos, vel, eff = states.message(i)
        assert names == tuple(msg.name)
        np.testing.assert_array_equal(pos, msg.position)
        np.testing.assert_array_equal(vel, msg.velocity)
        assert len(eff) == 0
        assert states.stamps[i] == msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec
        assert states.log_times[i] == log_time
        assert states.raw[i] == raw


names_strategy = st.lists(st.sampled_from(NAMES + ('x', 'longer_cable_name')),
                          min_size=0, max_size=9)
message_specs = st.lists(st.tuples(names_strategy, st.integers(0, 9), st.integers(0, 9),
                                   st.integers(0, 9), st.text(max_size=5),
                                   st.integers(0, 2 ** 31 * cdr.NS - 1)),
                         min_size=1, max_size=12)
"""JointStates as (names, position, velocity and effort counts, frame id, stamp ns)."""


def assert_decoded_as(states, messages):
    """Assert that the decoded ``states`` hold the fields of the deserialized ``messages``."""
    for i, msg in enumerate(messages):
        names, pos, vel, eff = states.message(i)
        assert names == tuple(msg.name)
        np.testing.assert_array_equal(pos, msg.position)
        np.testing.assert_array_equal(vel, msg.velocity)
        np.testing.assert_array_equal(eff, msg.effort)
        assert states.frame_ids[i] == msg.header.frame_id
        assert states.stamps[i] == msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec


def spec_messages(specs):
    """Return the serialized JointStates of ``specs``, with random arrays."""
    rng = np.random.default_rng(len(specs))
    return [joint_state(stamp, names, rng.normal(size=npos), rng.normal(size=nvel),
                        rng.normal(size=neff), frame)
            for names, npos, nvel, neff, frame, stamp in specs]


@settings(max_examples=40)
@given(message_specs)
def test_decode_heterogeneous_messages_equals_deserialization(specs):
    raws = spec_messages(specs)
    states = bag.decode_joint_states(raws, np.arange(len(raws)))
    assert_decoded_as(states, [TYPESTORE.deserialize_cdr(raw, cdr.JOINT_STATE) for raw in raws])


@settings(max_examples=25)
@given(st.text(max_size=12), st.text(max_size=12), st.integers(0, 2 ** 31 * cdr.NS - 1))
def test_bulk_serialization_round_trips_through_rosbags(frame, child, stamp):
    rng = np.random.default_rng(3)
    cases = {cdr.POSE_STAMPED: [frame], cdr.TWIST_STAMPED: [frame],
             cdr.WRENCH_STAMPED: [frame], cdr.ODOMETRY: [frame, child]}
    for msgtype, strings in cases.items():
        layout = cdr.fixed_layout(strings, cdr.VALUE_COUNTS[msgtype])
        values = rng.normal(size=(3, layout.value_count))
        matrix = cdr.serialize_fixed(layout, np.full(3, stamp), values)
        for row, value in zip(matrix, values):
            msg = TYPESTORE.deserialize_cdr(row.tobytes(), msgtype)
            assert msg.header.frame_id == frame
            assert msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec == stamp
            assert bytes(TYPESTORE.serialize_cdr(msg, msgtype)) == row.tobytes()
            if msgtype == cdr.ODOMETRY:
                assert msg.child_frame_id == child
                pose = msg.pose.pose
                got = [pose.position.x, pose.position.y, pose.position.z, pose.orientation.x,
                       pose.orientation.y, pose.orientation.z, pose.orientation.w]
                assert got == list(value[:7])
                np.testing.assert_array_equal(msg.pose.covariance, value[7:43])
                np.testing.assert_array_equal(msg.twist.covariance, value[49:85])
            elif msgtype == cdr.POSE_STAMPED:
                assert msg.pose.orientation.w == value[6]
            elif msgtype == cdr.WRENCH_STAMPED:
                assert msg.wrench.torque.z == value[5]


@settings(max_examples=30)
@given(message_specs)
def test_single_message_decoder_equals_deserialization(specs):
    """fk_node's decoder, message by message: its cached layout never misreads a new one."""
    decoder = cdr.JointStateDecoder()
    for raw in spec_messages(specs):
        msg = TYPESTORE.deserialize_cdr(raw, cdr.JOINT_STATE)
        got_names, pos, vel, eff, got_stamp = decoder.decode(raw)
        assert got_names == tuple(msg.name)
        for got, expected in ((pos, msg.position), (vel, msg.velocity), (eff, msg.effort)):
            np.testing.assert_array_equal(got, expected)
            assert got.flags.aligned and got.flags.writeable and got.dtype == np.float64
        assert got_stamp == msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec


def test_single_message_decoder_tells_layouts_of_one_size_apart():
    """Same size, other split of the arrays or other names: the cache must re-walk."""
    decoder = cdr.JointStateDecoder()
    a = joint_state(5, NAMES, np.arange(8.0), np.ones(2), np.ones(1))
    b = joint_state(6, NAMES, np.arange(8.0), np.ones(1), np.ones(2))
    c = joint_state(7, NAMES[::-1], np.arange(8.0), np.ones(2), np.ones(1))
    assert len(a) == len(b) == len(c)
    for raw, velocity, effort, names in ((a, 2, 1, NAMES), (b, 1, 2, NAMES),
                                         (c, 2, 1, NAMES[::-1]), (a, 2, 1, NAMES)):
        got_names, _, vel, eff, _ = decoder.decode(raw)
        assert (got_names, vel.size, eff.size) == (names, velocity, effort)
    for bad in (b'', b'\x00\x01\x00\x00', a[:-12], b'\x00\x00\x00\x00' + a[4:]):
        with pytest.raises(ValueError):
            decoder.decode(bad)


def test_alignment_padding_may_hold_anything(monkeypatch):
    """
    Fast CDR leaves the alignment padding uninitialized, so it differs between messages.

    The bytes outside the layout's spans, the stamp, the frame id and the arrays are such
    padding (rosbags decodes the same message whatever they hold), and neither decoder
    looks at them: one walk serves a whole stream, and the bulk decoder reads every row.
    """
    walks = []
    walk = cdr.joint_state_layout
    monkeypatch.setattr(cdr, 'joint_state_layout', lambda raw: walks.append(1) or walk(raw))
    rng = np.random.default_rng(6)
    raws, expected = [], []
    for k in range(20):
        raw = bytearray(joint_state(k + 1, NAMES[:7], rng.normal(size=7), rng.normal(size=7),
                                    (), 'base'))
        layout = walk(bytes(raw))
        meaningful = np.zeros(len(raw), dtype=bool)
        meaningful[2:12] = True
        meaningful[slice(*layout.frame_span)] = True
        for start, end in layout.fixed_spans:
            meaningful[start:end] = True
        for offset, count in layout.arrays:
            meaningful[offset:offset + 8 * count] = True
        padding = np.flatnonzero(~meaningful)
        assert padding.size >= 7  # after each of the odd-length names, and more
        for index in padding:
            raw[index] = int(rng.integers(1, 256))
        raws.append(bytes(raw))
        msg = TYPESTORE.deserialize_cdr(bytes(raw), cdr.JOINT_STATE)
        expected.append((tuple(msg.name), msg.position, msg.velocity))
    decoder = cdr.JointStateDecoder()
    for raw, (names, position, velocity) in zip(raws, expected):
        got_names, pos, vel, _, _ = decoder.decode(raw)
        assert got_names == names
        np.testing.assert_array_equal(pos, position)
        np.testing.assert_array_equal(vel, velocity)
    assert len(walks) == 1
    matches, _, positions, _, _ = cdr.decode_joint_state_rows(
        cdr.row_matrix(raws, len(raws[0])), walk(raws[0]))
    assert matches.all()
    np.testing.assert_array_equal(positions, [position for _, position, _ in expected])


@settings(max_examples=25)
@given(st.text(max_size=12), st.text(max_size=12), st.integers(0, 2 ** 31 * cdr.NS - 1))
def test_fixed_message_is_the_bulk_serialization(frame, child, stamp):
    """One refilled message gives the bytes of serialize_fixed (checked above by rosbags)."""
    rng = np.random.default_rng(4)
    for count, strings in ((7, [frame]), (6, [child]), (85, [frame, child])):
        layout = cdr.fixed_layout(strings, count)
        message = cdr.FixedMessage(layout)
        for _ in range(2):
            values = rng.normal(size=count)
            message.values[:] = values
            expected = cdr.serialize_fixed(layout, np.array([stamp]), values[None])[0]
            assert message.serialized(stamp) == expected.tobytes()


def test_message_values_follow_the_message_field_order():
    """Pose (x, y, z, qx, qy, qz, qw), twist (v, then w = 2φ's halves), odometry, wrench."""
    rng = np.random.default_rng(5)
    position, orientation = rng.normal(size=(2, 3)), rng.normal(size=(2, 4))
    pose = cdr.pose_values(position, orientation)
    np.testing.assert_array_equal(pose[1], [*position[1], *orientation[1, 1:], orientation[1, 0]])
    phi = rng.normal(size=6)
    np.testing.assert_array_equal(cdr.twist_values(phi), [*(2 * phi[3:]), *(2 * phi[:3])])
    covariances = rng.normal(size=(2, 2, 6, 6))
    odom = cdr.odometry_values(pose, covariances[0], cdr.twist_values(np.stack([phi, phi])),
                               covariances[1])
    assert odom.shape == (2, 85)
    np.testing.assert_array_equal(odom[1, 7:43], covariances[0, 1].ravel())
    np.testing.assert_array_equal(odom[1, 49:], covariances[1, 1].ravel())
    np.testing.assert_array_equal(cdr.wrench_values(position[0], position[1]),
                                  [*position[0], *position[1]])


def test_rclpy_serialized_messages_of_several_layouts_decode_in_bulk(monkeypatch):
    """
    Messages from rclpy's serialize_message (how Python scripts write bags with rosbag2_py).

    rmw_fastrtps sizes their buffer by an estimate, so they end in 4-8 bytes of padding that
    rosbags refuses ("size mismatch"), and their alignment padding is not cleared. Two
    layouts of one size (other splits of the arrays) are read in bulk, one after the other;
    rclpy's own deserialization is the reference.
    """
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState as RclpyJointState
    monkeypatch.setattr(bag, '_deserialize_one', lambda *args: pytest.fail('not in bulk'))
    rng = np.random.default_rng(7)
    raws = []
    for k in range(30):
        velocity, effort = ((8, 0), (2, 1), (1, 2))[k % 3]
        message = RclpyJointState(name=list(NAMES), position=list(rng.normal(size=8)),
                                  velocity=list(rng.normal(size=velocity)),
                                  effort=list(rng.normal(size=effort)))
        message.header.stamp.sec, message.header.stamp.nanosec = 1_700_000_000 + k, 7 * k
        message.header.frame_id = 'base' if k % 2 else 'base_link'
        raws.append(serialize_message(message))
    exact = [len(joint_state(0, NAMES, np.zeros(8), np.zeros(v), np.zeros(e), 'base'))
             for v, e in ((8, 0), (2, 1), (1, 2))]
    assert len(raws[1]) == len(raws[2]) == exact[1] == exact[2]
    assert len(raws[0]) > exact[0]  # rclpy's trailing padding
    states = bag.decode_joint_states(raws, np.arange(len(raws)))
    assert_decoded_as(states, [deserialize_message(raw, RclpyJointState) for raw in raws])
    decoder = cdr.JointStateDecoder()
    for raw in raws:
        msg = deserialize_message(raw, RclpyJointState)
        np.testing.assert_array_equal(decoder.decode(raw)[1], msg.position)


DECODE_ERRORS = (ValueError, struct.error, UnicodeDecodeError)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(0, 255)), max_size=6),
       st.integers(-40, 12), st.integers(0, 2))
def test_corrupted_messages_decode_as_rosbags_does_or_raise(flips, cut, kind):
    """
    Bytes changed, cut or extended: fk_node's decoder returns what rosbags reads or refuses.

    After a good message (its layout cached), a corrupted one either raises one of the
    decoding errors or decodes; when rosbags decodes it too, the two agree. fk_node's
    fallback through rclpy raises only ValueError.
    """
    from cdpr_dq.nodes.conversions import joint_state_fields_of
    good = joint_state(5, NAMES[:6 + kind], np.arange(6.0 + kind), np.ones(kind * 3), (),
                       'base')
    raw = bytearray(good)
    for position, value in flips:
        raw[position % len(raw)] = value
    raw = bytes(raw[:cut] if cut < 0 else raw + bytes(cut))
    decoder = cdr.JointStateDecoder()
    decoder.decode(good)
    try:
        names, position, velocity, effort, stamp = decoder.decode(raw)
    except DECODE_ERRORS:
        pass
    else:
        try:
            msg = TYPESTORE.deserialize_cdr(raw, cdr.JOINT_STATE)
        except Exception:
            msg = None
        if msg is not None:
            assert names == tuple(msg.name)
            np.testing.assert_array_equal(position, msg.position)
            np.testing.assert_array_equal(velocity, msg.velocity)
            np.testing.assert_array_equal(effort, msg.effort)
            assert stamp == msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec
    try:
        joint_state_fields_of(raw, cdr.JointStateDecoder())
    except ValueError:
        pass


def written_bag(tmp_path, count=3000):
    """Write a bag with the BagWriter: a JointState copy, poses on every other message."""
    messages = sample_messages(count)
    times = np.array([t for t, *_ in messages])
    out = tmp_path / 'out'
    layout = cdr.fixed_layout(['world'], 7)
    values = np.random.default_rng(2).normal(size=(count, 7))
    with mcap_writer.BagWriter(out, chunk_bytes=1 << 16) as writer:
        states = writer.add_topic('/cable_states', cdr.JOINT_STATE)
        poses = writer.add_topic('/pose', cdr.POSE_STAMPED)
        writer.write_blocks([
            mcap_writer.Block(states, np.arange(count), times,
                              mcap_writer.block_data([raw for _, raw, *_ in messages])),
            mcap_writer.Block(poses, np.arange(0, count, 2), times[::2],
                              cdr.serialize_fixed(layout, times[::2] - 17, values[::2]))])
    return out, messages, values


def test_written_bag_is_read_by_rosbags_and_mcap(tmp_path):
    out, messages, values = written_bag(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']
    with AnyReader([out], default_typestore=TYPESTORE) as reader:
        seen = {'/cable_states': [], '/pose': []}
        last = 0
        for conn, log_time, raw in reader.messages():
            assert log_time >= last
            last = log_time
            seen[conn.topic].append((log_time, reader.deserialize(raw, conn.msgtype)))
    assert [t for t, _ in seen['/cable_states']] == [t for t, *_ in messages]
    assert len(seen['/pose']) == len(messages[::2])
    for (log_time, msg), value in zip(seen['/pose'], values[::2]):
        assert msg.pose.position.x == value[0]
        assert msg.header.stamp.sec * cdr.NS + msg.header.stamp.nanosec == log_time - 17
    mcap_files = list(out.glob('*.mcap'))
    with open(mcap_files[0], 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(messages) + len(messages[::2])
        assert summary.statistics.chunk_count > 1
        topics = [channel.topic for _, channel, _ in reader.iter_messages(log_time_order=True)]
    assert topics.count('/pose') == len(messages[::2])
    assert bag.read_joint_states(out).positions.shape == (len(messages), len(NAMES))


def test_reads_sqlite3_bag_and_bare_mcap(tmp_path):
    messages = sample_messages(20)
    write_rosbags(tmp_path / 'db', [(t, r) for t, r, *_ in messages],
                  storage=StoragePlugin.SQLITE3)
    write_rosbags(tmp_path / 'mc', [(t, r) for t, r, *_ in messages])
    from_db = bag.read_joint_states(tmp_path / 'db')
    bare = next((tmp_path / 'mc').glob('*.mcap'))
    from_mcap = bag.read_joint_states(bare)
    np.testing.assert_array_equal(from_db.positions, from_mcap.positions)
    np.testing.assert_array_equal(from_db.log_times, [t for t, *_ in messages])


def test_writer_leaves_nothing_behind_on_error_and_refuses_existing(tmp_path):
    out = tmp_path / 'out'
    with pytest.raises(RuntimeError):
        with mcap_writer.BagWriter(out) as writer:
            writer.add_topic('/pose', cdr.POSE_STAMPED)
            raise RuntimeError('interrupted')
    assert list(tmp_path.iterdir()) == []
    written_bag(tmp_path, 10)
    with pytest.raises(bag.BagError, match='exists'):
        mcap_writer.BagWriter(out)
    before = (out / 'metadata.yaml').read_text()
    with mcap_writer.BagWriter(out, overwrite=True) as writer:
        writer.add_topic('/pose', cdr.POSE_STAMPED)
    assert (out / 'metadata.yaml').read_text() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']
    (tmp_path / 'notabag').mkdir()
    with pytest.raises(bag.BagError, match='not a bag'):
        mcap_writer.BagWriter(tmp_path / 'notabag', overwrite=True)


def test_bad_inputs_give_one_line_errors(tmp_path):
    messages = [(t, r) for t, r, *_ in sample_messages(400)]
    write_rosbags(tmp_path / 'good', messages)
    errors = {}

    def error_of(path, topic='/cable_states'):
        with pytest.raises(bag.BagError) as info:
            bag.read_joint_states(path, topic)
        text = str(info.value)
        assert '\n' not in text and str(path) in text
        return text

    errors['missing'] = error_of(tmp_path / 'nope')
    (tmp_path / 'dir').mkdir()
    errors['dir'] = error_of(tmp_path / 'dir')
    (tmp_path / 'text.mcap').write_text('hello')
    errors['text'] = error_of(tmp_path / 'text.mcap')
    errors['topic'] = error_of(tmp_path / 'good', '/other')
    write_rosbags(tmp_path / 'wrong', [(1, bytes(TYPESTORE.serialize_cdr(
        Header(stamp=Time(sec=1, nanosec=0), frame_id='x'), 'std_msgs/msg/Header')))],
        msgtype='std_msgs/msg/Header', topic='/cable_states')
    errors['type'] = error_of(tmp_path / 'wrong')
    write_rosbags(tmp_path / 'empty', [])
    errors['empty'] = error_of(tmp_path / 'empty')
    mcap_file = next((tmp_path / 'good').glob('*.mcap'))
    data = mcap_file.read_bytes()
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(data[:len(data) // 2])
    errors['truncated'] = error_of(truncated)
    assert 'missing' in errors['missing'] or 'no such' in errors['missing']
    assert 'metadata.yaml' in errors['dir']
    assert 'not a bag' in errors['text']
    assert '/other' in errors['topic'] and '/cable_states' in errors['topic']
    assert 'std_msgs/msg/Header' in errors['type']
    assert 'empty' in errors['empty']
    assert 'truncated or corrupt' in errors['truncated']


def test_corrupt_chunk_is_detected(tmp_path):
    out, *_ = written_bag(tmp_path, 200)
    mcap_file = next(out.glob('*.mcap'))
    data = bytearray(mcap_file.read_bytes())
    middle = len(data) // 3
    data[middle:middle + 64] = bytes(64)
    mcap_file.write_bytes(bytes(data))
    with pytest.raises(bag.BagError, match='corrupt'):
        bag.read_joint_states(out)


def test_cable_names_must_match_the_robot(tmp_path):
    messages = [(t, r) for t, r, *_ in sample_messages(5)]
    write_rosbags(tmp_path / 'in', messages)
    states = bag.read_joint_states(tmp_path / 'in')
    bag.check_cable_names(states.names, tuple(reversed(NAMES)), tmp_path / 'in')
    with pytest.raises(bag.BagError, match='the bag lacks c8; the robot has no cable_7'):
        bag.check_cable_names(states.names, NAMES[:7] + ('c8',), tmp_path / 'in')


def test_paths_are_not_left_open(tmp_path):
    out, *_ = written_bag(tmp_path, 10)
    bag.read_joint_states(out)
    fd_dir = Path('/proc/self/fd')
    if fd_dir.is_dir():
        targets = [os.readlink(fd_dir / fd) for fd in os.listdir(fd_dir)
                   if (fd_dir / fd).is_symlink()]
        assert not [t for t in targets if t.startswith(str(out))]


def test_indexed_mcap_reading_equals_rosbags(tmp_path):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader
    messages = [(t, r) for t, r, *_ in sample_messages(300)]
    other = [(t + 3, joint_state(t, names=NAMES[:6])) for t, _ in messages[::3]]
    for name, mode in (('plain', None), ('zstd', CompressionMode.STORAGE)):
        path = tmp_path / name
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if mode is not None:
            writer.set_compression(mode, CompressionFormat.ZSTD)
        with writer:
            states = writer.add_connection('/cable_states', cdr.JOINT_STATE, typestore=TYPESTORE)
            extra = writer.add_connection('/other', cdr.JOINT_STATE, typestore=TYPESTORE)
            merged = sorted([(t, 0, r) for t, r in messages] + [(t, 1, r) for t, r in other])
            for log_time, which, raw in merged:
                writer.write(extra if which else states, log_time, raw)
        raws, times = bag.read_indexed_mcap(path, '/cable_states')
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic == '/cable_states']
            expected = [(t, bytes(r)) for _, t, r in reader.messages(conns)]
        assert [(int(t), bytes(r)) for t, r in zip(times, raws)] == expected
    (tmp_path / 'mine').mkdir()
    mine, *_ = written_bag(tmp_path / 'mine', 500)
    raws, times = bag.read_indexed_mcap(mine, '/pose')
    assert len(raws) == 250 and np.all(np.diff(times) > 0)
    assert bag.read_indexed_mcap(tmp_path / 'plain' / 'metadata.yaml', '/x') is None
