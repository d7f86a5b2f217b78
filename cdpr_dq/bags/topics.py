"""
The estimator's outputs as rosbag2 topics: what ``cdpr-dq replay`` writes beside its input.

Topics: a copy of the input JointState topic, ``/pose`` (PoseStamped, world frame),
``/twist`` (TwistStamped, platform frame), ``/odom`` (Odometry with both covariances),
``/wrench`` (WrenchStamped, registered with the first message that has efforts) and
``/fk_stats`` (a JointState whose named positions are the solve's ``residual_rms`` (m),
``iterations``, ``solve_time`` (s, the block's wall time over its messages) and
``condition`` (of Λ)). Every output carries its input's header stamp and bag log time.
"""

from __future__ import annotations

from collections import Counter
from typing import Optional, Sequence, Tuple

import numpy as np

from cdpr_dq.bags import cdr, mcap_writer
from cdpr_dq.bags.reader import JointStates
from cdpr_dq.estimation.estimator import StreamEstimates

WORLD_FRAME = 'world'
PLATFORM_FRAME = 'platform'
STATS_TOPIC = '/fk_stats'
STATS_NAMES = ('residual_rms', 'iterations', 'solve_time', 'condition')


class EstimateTopics:
    """
    The output topics of a replay on a :class:`cdpr_dq.bags.mcap_writer.BagWriter`.

    ``counts`` holds the messages written per topic.
    """

    def __init__(self, writer: mcap_writer.BagWriter, input_topic: str,
                 input_msgdef: Optional[Tuple[str, str]] = None,
                 input_offers: Optional[Sequence[dict]] = None) -> None:
        """
        Register the input copy, /pose, /twist, /odom and the stats topic.

        The copy keeps the input's message definition and recorded QoS offers when given.
        """
        self.writer = writer
        self.input_topic = input_topic
        msgdef = input_msgdef if input_msgdef else (None,)
        self.copy = writer.add_topic(input_topic, cdr.JOINT_STATE, *msgdef,
                                     offers=input_offers)
        self.channels = {topic: writer.add_topic(topic, msgtype) for topic, msgtype in (
            ('/pose', cdr.POSE_STAMPED), ('/twist', cdr.TWIST_STAMPED),
            ('/odom', cdr.ODOMETRY), (STATS_TOPIC, cdr.JOINT_STATE))}
        self.counts = Counter({topic: 0 for topic in (input_topic, *self.channels)})

    def write(self, states: JointStates, estimates: StreamEstimates) -> None:
        """Write one block of inputs and their estimates, merged in input order."""
        rows = estimates.rows
        stamps = estimates.stamps
        log_times = states.log_times[rows]
        pose = cdr.pose_values(estimates.position, estimates.orientation)
        twist = cdr.twist_values(estimates.twist)
        has_wrench = estimates.has_wrench
        if has_wrench.any() and '/wrench' not in self.channels:
            self.channels['/wrench'] = self.writer.add_topic('/wrench', cdr.WRENCH_STAMPED)
            self.counts['/wrench'] = 0
        values = {
            '/pose': ([WORLD_FRAME], pose, None),
            '/twist': ([PLATFORM_FRAME], twist, estimates.has_twist),
            '/odom': ([WORLD_FRAME, PLATFORM_FRAME],
                      cdr.odometry_values(pose, estimates.pose_covariance, twist,
                                          estimates.twist_covariance), None),
            '/wrench': ([PLATFORM_FRAME], cdr.wrench_values(estimates.force, estimates.torque),
                        has_wrench)}
        blocks = [mcap_writer.Block(self.copy, np.arange(len(states)), states.log_times,
                                    mcap_writer.block_data(states.raw))]
        self.counts[self.input_topic] += len(states)
        per_message = estimates.solve_time_s / max(len(states), 1)
        for topic, channel in self.channels.items():
            if topic == STATS_TOPIC:
                stats = np.stack([estimates.residual_rms, estimates.iterations.astype(float),
                                  np.full(len(rows), per_message), estimates.condition],
                                 axis=1)
                data = cdr.serialize_joint_states(STATS_NAMES, stamps, stats)
                blocks.append(mcap_writer.Block(channel, rows, log_times, data))
                self.counts[topic] += len(rows)
                continue
            strings, value, mask = values[topic]
            picked = slice(None) if mask is None else mask
            data = cdr.serialize_fixed(cdr.fixed_layout(strings, value.shape[1]),
                                       stamps[picked], value[picked])
            blocks.append(mcap_writer.Block(channel, rows[picked], log_times[picked], data))
            self.counts[topic] += len(data)
        self.writer.write_blocks(blocks)
