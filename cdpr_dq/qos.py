"""
The QoS of the package's topics, one table for the nodes and the bags written offline.

rclpy-free.  :data:`OFFERED` maps each topic the nodes publish to the :class:`TopicQos` its
publisher offers; the nodes build their rclpy profiles from it (``cdpr_dq.nodes.qos``), and
the bag writer records it as ``offered_qos_profiles`` for bags written without a live graph
(``cdpr-dq replay``, ``simulate``).  Recorded offers are in rosbag2 Jazzy's form (metadata
version 9): what ``ros2 bag record`` stores is the profile the graph reports for a publisher,
which carries no history (``unknown``, depth 0) and the infinite deadline, lifespan and lease
(RMW_DURATION_INFINITE) of a profile that sets none; :func:`offers_yaml` writes them as
rosbag2 writes them into MCAP channel metadata (yaml-cpp's ``YAML::Dump``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

INFINITE = {'sec': 9223372036, 'nsec': 854775807}
"""RMW_DURATION_INFINITE as rosbag2 writes a duration."""


@dataclass(frozen=True)
class TopicQos:
    """
    What a publisher of one topic offers.

    Attributes
    ----------
    reliability : str
        ``reliable`` or ``best_effort``.
    durability : str
        ``volatile`` or ``transient_local`` (late subscribers get the last ``depth``).
    depth : int
        Keep-last history depth.

    """

    reliability: str
    durability: str
    depth: int


SENSOR_INPUT = TopicQos('best_effort', 'volatile', 100)
"""fk_node's cable_states subscription: sensor data (best effort), a deeper queue than 5."""
FK_OUTPUTS = TopicQos('reliable', 'volatile', 100)
"""fk_node's outputs: 0.1 s at 1 kHz, so a stream survives scheduling hiccups."""
SIMULATION = TopicQos('reliable', 'volatile', 10)
"""sim_node's cable states and truth."""
SETPOINTS = TopicQos('reliable', 'volatile', 10)
"""trajectory_node's setpoints."""
PLANNED_PATH = TopicQos('reliable', 'transient_local', 1)
"""trajectory_node's planned_path: latched, so RViz started later still shows it."""
MARKERS = TopicQos('reliable', 'volatile', 10)
"""RViz markers (RViz subscribes reliable by default)."""

OFFERED: Dict[str, TopicQos] = {
    'pose': FK_OUTPUTS, 'twist': FK_OUTPUTS, 'odom': FK_OUTPUTS, 'wrench': FK_OUTPUTS,
    'fk_stats': FK_OUTPUTS, 'markers': MARKERS,
    'cable_states': SIMULATION, 'true_pose': SIMULATION, 'true_twist': SIMULATION,
    'pose_setpoint': SETPOINTS, 'twist_setpoint': SETPOINTS, 'cable_setpoints': SETPOINTS,
    'planned_path': PLANNED_PATH,
}
"""Topic (relative name) → what the package's publisher of it offers (``fk_stats``: replay)."""


def recorded_offer(qos: TopicQos) -> Dict[str, Any]:
    """Return the offer of a publisher of ``qos`` as ``ros2 bag record`` (Jazzy) stores it."""
    return {
        'history': 'unknown', 'depth': 0, 'reliability': qos.reliability,
        'durability': qos.durability, 'deadline': dict(INFINITE), 'lifespan': dict(INFINITE),
        'liveliness': 'automatic', 'liveliness_lease_duration': dict(INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


def topic_offers(topic: str) -> List[Dict[str, Any]]:
    """Return the recorded offers of the package's publisher of ``topic`` ([] if none)."""
    qos = OFFERED.get(topic.lstrip('/'))
    return [] if qos is None else [recorded_offer(qos)]


def offers_yaml(offers: Sequence[Dict[str, Any]]) -> str:
    """
    Return ``offered_qos_profiles`` as rosbag2 Jazzy writes it in MCAP channel metadata.

    That is ``YAML::Dump`` of the sequence: block style, two-space indents, no final newline,
    ``[]`` for no offers.
    """
    if not offers:
        return '[]'
    lines = []
    for offer in offers:
        for index, (key, value) in enumerate(offer.items()):
            lead = '- ' if index == 0 else '  '
            if isinstance(value, dict):
                lines.append(f'{lead}{key}:')
                lines.extend(f'    {name}: {number}' for name, number in value.items())
            else:
                text = ('true' if value else 'false') if isinstance(value, bool) else value
                lines.append(f'{lead}{key}: {text}')
    return '\n'.join(lines)


def playback_offer(offers: Sequence[Dict[str, Any]]) -> Optional[Dict[str, Any]]:
    """
    Return the recorded offer to play a topic back with, or None for the player's default.

    As rosbag2's player: the first offer when every offer agrees on the policies that decide
    compatibility (reliability, durability, deadline, liveliness and its lease), else None;
    None without offers.
    """
    keys = ('reliability', 'durability', 'deadline', 'liveliness', 'liveliness_lease_duration')
    if not offers or any(any(offer.get(key) != offers[0].get(key) for key in keys)
                         for offer in offers[1:]):
        return None
    return offers[0]


def offer_from_rosbags(qos: Any) -> Dict[str, Any]:
    """Return a ``rosbags`` reader's Qos (a recorded offer) in the form above."""
    def duration(time: Any) -> Dict[str, int]:
        return {'sec': int(time.sec), 'nsec': int(time.nsec)}
    return {
        'history': qos.history.name.lower(), 'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(), 'durability': qos.durability.name.lower(),
        'deadline': duration(qos.deadline), 'lifespan': duration(qos.lifespan),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': duration(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }
