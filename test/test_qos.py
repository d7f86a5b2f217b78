"""
QoS in bags and on the wire: what the bags record against what rosbag2 Jazzy records.

``ros2 bag record`` stores, per topic, the profiles the graph reports for its publishers
(rclcpp's ``get_publishers_info_by_topic``), encoded as rosbag2_storage/qos.cpp does for
metadata version 9: string policies, durations as ``sec``/``nsec``, ``YAML::Dump`` of the
sequence in the MCAP channel metadata.  The tests compare the bags' offers with the profiles
the graph reports for live publishers of the nodes' profiles (through rclpy, on the same rmw),
and the channel-metadata text with that encoding written out by hand.
"""

import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from nav_msgs.msg import Path as PathMessage
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader

from cdpr_dq import qos

from cdpr_dq.bags import mcap_writer
from cdpr_dq.nodes.qos import PLAY_DEPTH, playback_profile, profile, recorded_offer

# rosbag2_storage/qos.cpp, version 9, for a reliable transient-local publisher that sets no
# deadline, lifespan or liveliness, as the graph reports it (no history: unknown, depth 0).
LATCHED_CHANNEL_METADATA = (
    '- history: unknown\n'
    '  depth: 0\n'
    '  reliability: reliable\n'
    '  durability: transient_local\n'
    '  deadline:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  lifespan:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  liveliness: automatic\n'
    '  liveliness_lease_duration:\n'
    '    sec: 9223372036\n'
    '    nsec: 854775807\n'
    '  avoid_ros_namespace_conventions: false')


def test_channel_metadata_is_rosbag2s_text():
    offer = qos.recorded_offer(qos.PLANNED_PATH)
    assert qos.offers_yaml([offer]) == LATCHED_CHANNEL_METADATA
    assert qos.offers_yaml([offer, offer]) == (
        LATCHED_CHANNEL_METADATA + '\n' + LATCHED_CHANNEL_METADATA)
    assert qos.offers_yaml([]) == '[]'
    # The text is YAML for the recorded list (what rosbag2's reader parses).
    assert yaml.safe_load(qos.offers_yaml([offer, offer])) == [offer, offer]


@pytest.mark.parametrize('topic', sorted(qos.OFFERED))
def test_recorded_offers_equal_what_the_graph_reports_for_the_nodes_publishers(
        ros_context, topic):
    """What rosbag2 would record from the live node is what the bags written offline hold."""
    node = rclpy.create_node('qos_publisher', context=ros_context)
    try:
        node.create_publisher(PoseStamped, f'/qos_probe/{topic}', profile(qos.OFFERED[topic]))
        deadline = time.monotonic() + 10.0
        while not (infos := node.get_publishers_info_by_topic(f'/qos_probe/{topic}')):
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert [recorded_offer(info.qos_profile) for info in infos] == qos.topic_offers(topic)
    finally:
        node.destroy_node()


def _channel_metadata(bag_path) -> dict:
    with open(next(bag_path.glob('*.mcap')), 'rb') as stream:
        summary = make_reader(stream).get_summary()
    return {c.topic: c.metadata['offered_qos_profiles'] for c in summary.channels.values()}


def test_bag_writer_records_the_table_in_metadata_and_channels(tmp_path):
    path = tmp_path / 'bag'
    with mcap_writer.BagWriter(path) as writer:
        for topic, msgtype in (('/planned_path', 'nav_msgs/msg/Path'),
                               ('/pose', 'geometry_msgs/msg/PoseStamped'),
                               ('/cable_states', 'sensor_msgs/msg/JointState'),
                               ('/someone_elses', 'std_msgs/msg/String')):
            writer.add_topic(topic, msgtype)
        writer.add_topic('/given', 'std_msgs/msg/String',
                         offers=[qos.recorded_offer(qos.SENSOR_INPUT)])
    metadata = yaml.safe_load((path / 'metadata.yaml').read_text())
    recorded = {entry['topic_metadata']['name']: entry['topic_metadata']['offered_qos_profiles']
                for entry in metadata['rosbag2_bagfile_information']['topics_with_message_count']}
    assert recorded == {
        '/planned_path': [qos.recorded_offer(qos.PLANNED_PATH)],
        '/pose': [qos.recorded_offer(qos.FK_OUTPUTS)],
        '/cable_states': [qos.recorded_offer(qos.SIMULATION)],
        '/someone_elses': [],
        '/given': [qos.recorded_offer(qos.SENSOR_INPUT)]}
    channels = _channel_metadata(path)
    assert channels['/planned_path'] == LATCHED_CHANNEL_METADATA
    assert channels['/someone_elses'] == '[]'
    assert channels == {topic: qos.offers_yaml(offers) for topic, offers in recorded.items()}
    # rosbags (the reader of replay and play) reads them back, from both places.
    for source in (path, next(path.glob('*.mcap'))):
        with Reader(source) as reader:
            back = {c.topic: [qos.offer_from_rosbags(o) for o in c.ext.offered_qos_profiles]
                    for c in reader.connections}
        assert back == recorded


def test_simulate_and_replay_bags_record_the_nodes_offers(tmp_path, config_dir):
    from cdpr_dq.cli import main
    sim, replayed = tmp_path / 'sim', tmp_path / 'replayed'
    assert main(['simulate', '--params', str(config_dir / 'lab_frame.yaml'), '--waypoints',
                 str(config_dir / 'waypoints' / 'demo.yaml'), '--output', str(sim),
                 '--rate', '20']) == 0
    assert main(['replay', str(sim), '--output', str(replayed), '--params',
                 str(config_dir / 'lab_frame.yaml')]) == 0
    for path in (sim, replayed):
        channels = _channel_metadata(path)
        assert channels == {topic: qos.offers_yaml(qos.topic_offers(topic))
                            for topic in channels}
        assert all(text != '[]' for text in channels.values()), channels


def test_playback_profile_follows_the_recorded_offers():
    latched = qos.recorded_offer(qos.PLANNED_PATH)
    chosen = playback_profile([latched, latched])
    assert chosen.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert chosen.reliability == ReliabilityPolicy.RELIABLE
    assert (chosen.history, chosen.depth) == (HistoryPolicy.KEEP_LAST, PLAY_DEPTH)
    assert chosen.deadline.nanoseconds == 2 ** 63 - 1
    best_effort = playback_profile([qos.recorded_offer(qos.SENSOR_INPUT)])
    assert best_effort.reliability == ReliabilityPolicy.BEST_EFFORT
    for offers in ([], [latched, qos.recorded_offer(qos.SENSOR_INPUT)]):
        fallback = playback_profile(offers)
        assert fallback.reliability == ReliabilityPolicy.RELIABLE
        assert fallback.durability == DurabilityPolicy.VOLATILE
        assert fallback.depth == PLAY_DEPTH
    unknown = dict(latched, reliability='unknown', durability='unknown')
    odd = playback_profile([unknown])
    assert odd.reliability == ReliabilityPolicy.RELIABLE
    assert odd.durability == DurabilityPolicy.VOLATILE


def _play_into(tmp_path, subprocess_env, ros_context, topic, message_type, messages,
               offers, requested: QoSProfile) -> list:
    """Write a bag of ``messages`` on ``topic``, play it, return what ``requested`` got."""
    path = tmp_path / 'bag'
    stamps = 1_700_000_000_000_000_000 + np.arange(len(messages)) * 10_000_000
    with mcap_writer.BagWriter(path) as writer:
        channel = writer.add_topic(topic, 'nav_msgs/msg/Path' if message_type is PathMessage
                                   else 'geometry_msgs/msg/PoseStamped', offers=offers)
        writer.write_blocks([mcap_writer.Block(channel, np.arange(len(messages)), stamps,
                                               [serialize_message(m) for m in messages])])
    node = rclpy.create_node('qos_play_listener', context=ros_context)
    received = []
    node.create_subscription(message_type, topic, received.append, requested)
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        process = subprocess.Popen(
            [sys.executable, '-m', 'cdpr_dq.cli', 'play', str(path), '--delay', '0.2',
             '--wait-for-subscribers', '5'], env=subprocess_env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60.0
        while process.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        linger = time.monotonic() + 1.0
        while len(received) < len(messages) and time.monotonic() < linger:
            executor.spin_once(timeout_sec=0.05)
        _, stderr = process.communicate(timeout=10)
        assert process.returncode == 0, stderr
    finally:
        executor.shutdown()
        node.destroy_node()
    return received


def test_play_offers_a_latched_topic_latched(tmp_path, subprocess_env, ros_context):
    # A transient-local request matches only a transient-local offer.
    paths = [PathMessage() for _ in range(3)]
    for k, message in enumerate(paths):
        message.header.frame_id = f'world{k}'
    requested = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
    received = _play_into(tmp_path, subprocess_env, ros_context, '/planned_path', PathMessage,
                          paths, [qos.recorded_offer(qos.PLANNED_PATH)], requested)
    assert [m.header.frame_id for m in received] == ['world0', 'world1', 'world2']


def test_play_without_recorded_offers_is_reliable(tmp_path, subprocess_env, ros_context):
    poses = [PoseStamped() for _ in range(5)]
    for k, message in enumerate(poses):
        message.pose.position.x = float(k)
    requested = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    received = _play_into(tmp_path, subprocess_env, ros_context, '/unrecorded', PoseStamped,
                          poses, [], requested)
    assert [m.pose.position.x for m in received] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_replay_copies_the_input_topic_with_its_recorded_offers(tmp_path, config_dir):
    """The copy of the input keeps the QoS it was recorded with, not the table's."""
    from cdpr_dq.bags import cdr, reader as bag
    from cdpr_dq.cli import main
    sim, recorded, replayed = tmp_path / 'sim', tmp_path / 'recorded', tmp_path / 'replayed'
    assert main(['simulate', '--params', str(config_dir / 'lab_frame.yaml'), '--waypoints',
                 str(config_dir / 'waypoints' / 'demo.yaml'), '--output', str(sim),
                 '--rate', '20']) == 0
    raws, log_times, _ = bag.read_raw(sim, '/cable_states')
    sensor = [qos.recorded_offer(qos.SENSOR_INPUT)]
    assert sensor != qos.topic_offers('/cable_states')
    with mcap_writer.BagWriter(recorded) as writer:
        channel = writer.add_topic('/cable_states', cdr.JOINT_STATE, offers=sensor)
        writer.write_blocks([mcap_writer.Block(channel, np.arange(len(raws)), log_times,
                                               mcap_writer.block_data(raws))])
    assert main(['replay', str(recorded), '--output', str(replayed), '--params',
                 str(config_dir / 'lab_frame.yaml')]) == 0
    channels = _channel_metadata(replayed)
    assert channels['/cable_states'] == qos.offers_yaml(sensor)
    assert channels['/pose'] == qos.offers_yaml(qos.topic_offers('/pose'))
