"""
Conversions between ROS messages and numpy values, for every node (no math here).

Quaternions: the core is scalar first (w, x, y, z), geometry_msgs is (x, y, z, w).
Covariances: the estimator already gives them in the nav_msgs order and frames; they are
flattened row-major into the 36-element message arrays.

fk_node's per-message path never builds rclpy message objects: the estimator's kernel reads its
serialized input and writes its serialized outputs
(:meth:`cdpr_dq.estimation.estimator.CableStateEstimator.process_serialized`), with the replay's
CDR layouts (:mod:`cdpr_dq.bags.cdr`). rclpy's conversion of a JointState into Python objects
and of four outputs back took more CPU than the estimation (docs/fk_node.md, "Cost per
message"). What the kernel does not read (big-endian CDR) goes through
:func:`deserialized_joint_state_fields`.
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
    refuses, such as big-endian CDR, through :func:`deserialized_joint_state_fields`. Raises
    ValueError when neither decodes ``raw``.
    """
    try:
        return decoder.decode(raw)
    except (ValueError, struct.error, UnicodeDecodeError):
        return deserialized_joint_state_fields(raw)


def deserialized_joint_state_fields(raw: bytes) -> tuple:
    """
    Return :func:`joint_state_fields` of a JointState deserialized by rclpy.

    rclpy's public ``deserialize_message`` reads either byte order. Raises ValueError when it
    cannot decode ``raw``.
    """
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
