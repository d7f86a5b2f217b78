"""
rclpy QoS profiles from the package's QoS table (:mod:`cdpr_dq.qos`), and back.

:func:`profile` is what a node creates its publishers and subscriptions with;
:func:`recorded_offer` turns a profile the graph reports for a publisher into the recorded
offer of a bag (what ``ros2 bag record`` stores); :func:`playback_profile` is what
``cdpr-dq play`` publishes a recorded topic with.
"""

from __future__ import annotations

from typing import Any, Dict, Sequence

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile
from rclpy.qos import ReliabilityPolicy

from cdpr_dq.qos import TopicQos, playback_offer

PLAY_DEPTH = 100
"""History depth of ``cdpr-dq play``'s publishers (a bag records none)."""


def _policy(kind: Any, key: str, fallback: Any) -> Any:
    """Return the ``kind`` policy of short key ``key``, or ``fallback`` if unknown."""
    if key not in kind.short_keys() or key == 'unknown':
        return fallback
    return kind(kind.get_from_short_key(key))


def profile(qos: TopicQos) -> QoSProfile:
    """Return the rclpy profile of ``qos`` (keep last ``depth``)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
                      reliability=_policy(ReliabilityPolicy, qos.reliability, None),
                      durability=_policy(DurabilityPolicy, qos.durability, None))


def _duration(value: Duration) -> Dict[str, int]:
    seconds, nanoseconds = divmod(value.nanoseconds, 1_000_000_000)
    return {'sec': seconds, 'nsec': nanoseconds}


def recorded_offer(offered: QoSProfile) -> Dict[str, Any]:
    """Return a publisher's profile, as the graph reports it, as a bag records it."""
    return {
        'history': offered.history.short_key, 'depth': offered.depth,
        'reliability': offered.reliability.short_key,
        'durability': offered.durability.short_key,
        'deadline': _duration(offered.deadline), 'lifespan': _duration(offered.lifespan),
        'liveliness': offered.liveliness.short_key,
        'liveliness_lease_duration': _duration(offered.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': offered.avoid_ros_namespace_conventions,
    }


def _from_duration(value: Dict[str, int]) -> Duration:
    return Duration(seconds=value['sec'], nanoseconds=value['nsec'])


def playback_profile(offers: Sequence[Dict[str, Any]]) -> QoSProfile:
    """
    Return the profile to publish a recorded topic with.

    The recorded offer (:func:`cdpr_dq.qos.playback_offer`) with a keep-last PLAY_DEPTH
    history; without one (none recorded, or publishers that disagreed), reliable and
    volatile. Unknown policies fall back to reliable, volatile and the system default.
    """
    offer = playback_offer(offers)
    if offer is None:
        return QoSProfile(depth=PLAY_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=PLAY_DEPTH,
        reliability=_policy(ReliabilityPolicy, offer['reliability'],
                            ReliabilityPolicy.RELIABLE),
        durability=_policy(DurabilityPolicy, offer['durability'], DurabilityPolicy.VOLATILE),
        deadline=_from_duration(offer['deadline']), lifespan=_from_duration(offer['lifespan']),
        liveliness=_policy(LivelinessPolicy, offer['liveliness'],
                           LivelinessPolicy.SYSTEM_DEFAULT),
        liveliness_lease_duration=_from_duration(offer['liveliness_lease_duration']))
