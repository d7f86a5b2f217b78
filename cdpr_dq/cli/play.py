"""
``cdpr-dq play``: publish a bag's messages on live topics with their recorded timing.

Like ``ros2 bag play``, without rosbag2: the serialized messages are published as they are
(no deserialization) from a node ``cdpr_play``, spaced by their log times divided by
``--rate``; ``--clock`` also publishes the bag time on /clock (rosgraph_msgs/Clock) before
every message and at least every 10 ms, for nodes running with ``use_sim_time``.  Each topic
is published with the QoS its publishers offered when it was recorded (``offered_qos_profiles``,
as ``ros2 bag play`` does: a latched topic stays latched, a best-effort one best effort), or
reliable and volatile when none was recorded or they disagreed; keep last 100.
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path
from typing import Dict, List, Optional

from cdpr_dq.cli.arguments import number
from cdpr_dq.model.inputs import MAX_TIME

CLOCK_PERIOD_S = 0.01
ACK_TIMEOUT_S = 2.0
"""Longest wait at the end for the subscribers to acknowledge the last messages, s."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``play`` subcommand."""
    parser = subparsers.add_parser(
        'play', help='publish a bag on live topics with its recorded timing',
        description=__doc__.split('\n\n')[0].split(': ', 1)[1])
    parser.add_argument('input', metavar='INPUT', help='rosbag2 bag directory or .mcap file')
    parser.add_argument('--rate', type=number(0.0, 1e3, low_open=True), default=1.0,
                        metavar='R',
                        help='playback speed factor (default: %(default)s)')
    parser.add_argument('--loop', action='store_true', help='play again from the start, '
                                                            'until Ctrl-C')
    parser.add_argument('--start-offset', type=number(0.0, MAX_TIME), default=0.0, metavar='S',
                        help='skip the first S seconds of the bag (default: %(default)s)')
    parser.add_argument('--clock', action='store_true', help='publish the bag time on /clock')
    parser.add_argument('--topics', nargs='+', metavar='T',
                        help='play only these topics (default: all)')
    parser.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW',
                        help='publish topic OLD as NEW')
    parser.add_argument('--delay', type=number(0.0, 3600.0), default=0.5, metavar='S',
                        help='wait S seconds after creating the publishers, for discovery '
                             '(default: %(default)s)')
    parser.add_argument('--wait-for-subscribers', type=number(0.0, 3600.0), default=0.0,
                        metavar='S',
                        help='before playing, wait up to S seconds until every topic has a '
                             'subscriber (default: %(default)s)')
    parser.set_defaults(func=run)


def parse_remaps(items: List[str]) -> Dict[str, str]:
    """Return {old: new} from ``OLD:=NEW`` items; raise CliError for a malformed one."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.model.inputs import quoted
    remaps = {}
    for item in items:
        old, separator, new = item.partition(':=')
        if not separator or not old or not new:
            raise CliError(f'--remap {quoted(item)}: expected OLD:=NEW')
        new = '/' + new.lstrip('/')
        try:
            validate_full_topic_name(new)
        except InvalidTopicNameException as error:
            reason = str(error).splitlines()[0].rstrip(':')
            raise CliError(f'--remap {quoted(item)}: {reason}') from None
        remaps['/' + old.lstrip('/')] = new
    return remaps


def message_class(msgtype: str):
    """Return the rclpy message class of ``pkg/msg/Name``, or None if it is not installed."""
    package, _, name = msgtype.partition('/msg/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError):
        return None


def select_topics(reader, path: Path, topics: Optional[List[str]]) -> list:
    """Return the reader's connections to play; raise CliError for an unknown topic."""
    from cdpr_dq.cli.errors import CliError
    available = {c.topic for c in reader.connections}
    if topics:
        wanted = {'/' + t.lstrip('/') for t in topics}
        missing = sorted(wanted - available)
        if missing:
            raise CliError(f'{path}: topic {", ".join(missing)} not in the bag (topics: '
                           f'{", ".join(sorted(available)) or "none"})')
        return [c for c in reader.connections if c.topic in wanted]
    return list(reader.connections)


def run(args: argparse.Namespace) -> int:
    """Play the bag (once, or in a loop until Ctrl-C) and print what was published."""
    from cdpr_dq import qos
    from cdpr_dq.bags import reader as bag
    from cdpr_dq.cli.errors import CliError
    remaps = parse_remaps(args.remap)
    path = Path(args.input)
    try:
        with bag.open_reader(path) as reader:
            connections = select_topics(reader, path, args.topics)
            if not reader.message_count or not sum(c.msgcount for c in connections):
                raise CliError(f'{path}: empty bag (no messages to play)')
            types = {c.topic: c.msgtype for c in connections}
            offers = {topic: [qos.offer_from_rosbags(offer) for c in connections
                              if c.topic == topic for offer in c.ext.offered_qos_profiles]
                      for topic in types}
    except bag.BagError as error:
        raise CliError(str(error)) from None
    unknown = sorted({t for t in types.values() if message_class(t) is None})
    if unknown:
        raise CliError(f'{path}: message type {", ".join(unknown)} is not installed')
    count, seconds = _play(path, args, types, remaps, offers)
    print(f'play: published {count} messages on {len(types)} topics in {seconds:.2f} s')
    return 0


def _play(path: Path, args: argparse.Namespace, types: Dict[str, str],
          remaps: Dict[str, str], offers: Dict[str, list]) -> tuple:
    import rclpy
    from rclpy.context import Context
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cdpr_dq.bags import cdr, reader as bag
    from cdpr_dq.cli.errors import CliError
    from cdpr_dq.nodes.qos import PLAY_DEPTH, playback_profile
    context = Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node('cdpr_play', context=context)
    qos = QoSProfile(depth=PLAY_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    # The recorded offers (reliable or best effort, latched or not); reliable without them.
    publishers = {topic: node.create_publisher(message_class(msgtype), remaps.get(topic, topic),
                                               playback_profile(offers[topic]))
                  for topic, msgtype in types.items()}
    clock = None
    if args.clock:
        from rosgraph_msgs.msg import Clock
        clock = (node.create_publisher(Clock, '/clock', qos), Clock)
    count, started = 0, time.monotonic()
    try:
        time.sleep(args.delay)
        waited = time.monotonic() + args.wait_for_subscribers
        while time.monotonic() < waited and not all(
                p.get_subscription_count() for p in publishers.values()):
            time.sleep(0.05)
        started = time.monotonic()
        while True:
            with bag.open_reader(path) as reader:
                conns = [c for c in reader.connections if c.topic in types]
                start = reader.start_time + int(args.start_offset * cdr.NS)
                try:
                    count += _play_once(reader.messages(conns, start=start), publishers,
                                        clock, args.rate, start)
                except bag.BagError:
                    raise
                except Exception as error:  # storage failing while being read
                    raise CliError(f'{path}: truncated or corrupt bag while playing '
                                   f'({" ".join(str(error).split())})') from None
            if not args.loop:
                break
        # Destroying the node drops reliable samples still in flight (the last messages and
        # the final /clock): let the subscribers acknowledge them first.
        acked = Duration(seconds=ACK_TIMEOUT_S)
        for publisher in [*publishers.values(), *([clock[0]] if clock else [])]:
            publisher.wait_for_all_acked(acked)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return count, time.monotonic() - started


def _play_once(messages, publishers, clock, rate: float, bag_start: int) -> int:
    """Publish the messages at their times; return how many were published."""
    wall_start = time.monotonic()
    count = 0
    for connection, log_time, raw in messages:
        due = wall_start + (log_time - bag_start) * 1e-9 / rate
        while True:
            left = due - time.monotonic()
            if left <= 0:
                break
            if clock is not None:
                elapsed = (time.monotonic() - wall_start) * rate
                _publish_clock(clock, bag_start + int(elapsed * 1e9))
            time.sleep(min(left, CLOCK_PERIOD_S))
        if clock is not None:
            _publish_clock(clock, log_time)
        publishers[connection.topic].publish(bytes(raw))
        count += 1
    return count


def _publish_clock(clock, time_ns: int) -> None:
    publisher, message_type = clock
    message = message_type()
    message.clock.sec, message.clock.nanosec = divmod(int(time_ns), 1_000_000_000)
    publisher.publish(message)
