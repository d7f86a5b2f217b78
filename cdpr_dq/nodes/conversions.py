"""
Conversions between ROS messages and numpy values, for every node (no math here).

Quaternions: the core is scalar first (w, x, y, z), geometry_msgs is (x, y, z, w).
Covariances: the estimator already gives them in the nav_msgs order and frames; they are
flattened row-major into the 36-element message arrays.

fk_node's per-message path never builds rclpy message objects: it decodes its input from the
serialized bytes (:func:`joint_state_fields_of`) and publishes serialized outputs
(:class:`EstimateMessages`), both with the replay's CDR layouts (:mod:`cdpr_dq.bags.cdr`).
rclpy's conversion of a JointState into Python objects and of four outputs back took more
CPU than the estimation (docs/fk_node.md, "Cost per message").
"""

from __future__ import annotations

import struct
from typing import Optional, Sequence

import numpy as np

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped, TwistStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from cdpr_dq.algebra import dualquat
from cdpr_dq.bags import cdr
from cdpr_dq.estimation.estimator import Estimate

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp: Time) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(nanoseconds: int) -> Time:
    """Return integer nanoseconds (>= 0) as builtin_interfaces/Time."""
    seconds, remainder = divmod(int(nanoseconds), NS_PER_S)
    return Time(sec=seconds, nanosec=remainder)


def joint_state_fields(message: JointState) -> tuple:
    """Return (names, positions, velocities, efforts, stamp_ns) of a JointState."""
    return (message.name, message.position, message.velocity, message.effort,
            stamp_to_ns(message.header.stamp))


def joint_state_fields_of(raw: bytes, decoder: cdr.JointStateDecoder) -> tuple:
    """
    Return (names, positions, velocities, efforts, stamp_ns) of a serialized JointState.

    Little-endian CDR (every common machine) goes through ``decoder``; anything else it
    refuses, such as big-endian CDR, through rclpy's ``deserialize_message``. Raises
    ValueError when neither decodes ``raw``.
    """
    try:
        return decoder.decode(raw)
    except (ValueError, struct.error, UnicodeDecodeError):
        pass
    try:
        return joint_state_fields(deserialize_message(raw, JointState))
    except Exception as error:  # rclpy raises its own error types for undecodable bytes
        raise ValueError(f"not a serialized sensor_msgs/JointState ({len(raw)} bytes: "
                         f"{type(error).__name__})") from None


def joint_state(names: Sequence[str], positions: Sequence[float],
                velocities: Sequence[float] = (), efforts: Sequence[float] = (),
                stamp_ns: int = 0, frame_id: str = "") -> JointState:
    """Return a JointState of cable lengths (m), rates (m/s) and tensions (N)."""
    message = JointState()
    message.header.stamp = ns_to_stamp(stamp_ns)
    message.header.frame_id = frame_id
    message.name = list(names)
    message.position = [float(value) for value in positions]
    message.velocity = [float(value) for value in velocities]
    message.effort = [float(value) for value in efforts]
    return message


def pose_fields(pose: np.ndarray) -> tuple:
    """Return (position (3,), orientation (w, x, y, z)) of a unit dual quaternion (eq. 21)."""
    orientation, position = dualquat.to_quaternion_translation(pose)
    return position, orientation


def fill_stamp(header, nanoseconds: int) -> None:
    """Write integer nanoseconds (>= 0) into ``header.stamp``."""
    header.stamp.sec, header.stamp.nanosec = divmod(int(nanoseconds), NS_PER_S)


def fill_pose(pose, position: np.ndarray, orientation: np.ndarray) -> None:
    """Write position (m) and orientation (w, x, y, z) into a geometry_msgs/Pose."""
    point, rotation = pose.position, pose.orientation
    point.x, point.y, point.z = position.tolist()
    rotation.w, rotation.x, rotation.y, rotation.z = orientation.tolist()


def fill_twist(twist, angular: Optional[np.ndarray], linear: Optional[np.ndarray]) -> None:
    """Write w (rad/s) and v (m/s) into a geometry_msgs/Twist; zeros when they are None."""
    if angular is None or linear is None:
        twist.linear.x = twist.linear.y = twist.linear.z = 0.0
        twist.angular.x = twist.angular.y = twist.angular.z = 0.0
        return
    twist.linear.x, twist.linear.y, twist.linear.z = linear.tolist()
    twist.angular.x, twist.angular.y, twist.angular.z = angular.tolist()


def fill_pose_stamped(message: PoseStamped, stamp_ns: int, position: np.ndarray,
                      orientation: np.ndarray) -> PoseStamped:
    """Write a pose and its stamp into ``message`` (frame_id left as it is)."""
    fill_stamp(message.header, stamp_ns)
    fill_pose(message.pose, position, orientation)
    return message


def fill_transform_stamped(message: TransformStamped, stamp_ns: int, position: np.ndarray,
                           orientation: np.ndarray) -> TransformStamped:
    """
    Write a pose as the transform parent → child and its stamp into ``message``.

    The transform of ``frame_id`` (world) → ``child_frame_id`` (platform), left as they are,
    is the pose itself (REP 105): translation t and rotation Q of η = Q + ½εtQ (eq. 21).
    """
    fill_stamp(message.header, stamp_ns)
    translation, rotation = message.transform.translation, message.transform.rotation
    translation.x, translation.y, translation.z = position.tolist()
    rotation.w, rotation.x, rotation.y, rotation.z = orientation.tolist()
    return message


def fill_twist_stamped(message: TwistStamped, stamp_ns: int, angular: Optional[np.ndarray],
                       linear: Optional[np.ndarray]) -> TwistStamped:
    """Write a body twist (w, v, platform frame) and its stamp into ``message``."""
    fill_stamp(message.header, stamp_ns)
    fill_twist(message.twist, angular, linear)
    return message


class EstimateMessages:
    """
    fk_node's four outputs of an :class:`Estimate`, serialized for ``Publisher.publish``.

    ``pose`` and ``odom`` are in ``world_frame``, ``twist`` and ``wrench`` in
    ``platform_frame`` (odom's ``child_frame_id``), laid out once; each call refills them.
    """

    def __init__(self, world_frame: str, platform_frame: str) -> None:
        """Lay out the four messages with their frame ids."""
        self._pose = cdr.FixedMessage(cdr.fixed_layout([world_frame], 7))
        self._twist = cdr.FixedMessage(cdr.fixed_layout([platform_frame], 6))
        self._odom = cdr.FixedMessage(cdr.fixed_layout([world_frame, platform_frame], 85))
        self._wrench = cdr.FixedMessage(cdr.fixed_layout([platform_frame], 6))
        self._no_twist = np.zeros(6)

    def serialized(self, estimate: Estimate) -> tuple:
        """
        Return the four outputs as bytes: PoseStamped, TwistStamped, Odometry, WrenchStamped.

        The twist is the body twist, None when the estimate has none (odom then carries a
        zero twist); the wrench is that of the cable tensions, None without tensions.
        """
        stamp, phi, force = estimate.stamp_ns, estimate.twist, estimate.force
        pose = self._pose.values
        pose[:] = cdr.pose_values(estimate.position, estimate.orientation)
        twist, twist_bytes = self._no_twist, None
        if phi is not None:
            twist = self._twist.values
            twist[:] = cdr.twist_values(phi)
            twist_bytes = self._twist.serialized(stamp)
        self._odom.values[:] = cdr.odometry_values(
            pose, estimate.pose_covariance, twist, estimate.twist_covariance)
        wrench_bytes = None
        if force is not None:
            self._wrench.values[:] = cdr.wrench_values(force, estimate.torque)
            wrench_bytes = self._wrench.serialized(stamp)
        return (self._pose.serialized(stamp), twist_bytes, self._odom.serialized(stamp),
                wrench_bytes)
