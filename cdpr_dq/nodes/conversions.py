"""
Conversions between ROS messages and numpy values, for every node (no math here).

Quaternions: the core is scalar first (w, x, y, z), geometry_msgs is (x, y, z, w).
Covariances: the estimator already gives them in the nav_msgs order and frames; they are
flattened row-major into the 36-element message arrays.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from cdpr_dq.algebra import dualquat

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


def fill_odometry(message: Odometry, stamp_ns: int, position: np.ndarray,
                  orientation: np.ndarray, pose_covariance: np.ndarray,
                  angular: Optional[np.ndarray], linear: Optional[np.ndarray],
                  twist_covariance: np.ndarray) -> Odometry:
    """Write pose, twist, their covariances (6×6, nav_msgs order) and the stamp."""
    fill_stamp(message.header, stamp_ns)
    fill_pose(message.pose.pose, position, orientation)
    message.pose.covariance = pose_covariance.reshape(36)
    fill_twist(message.twist.twist, angular, linear)
    message.twist.covariance = twist_covariance.reshape(36)
    return message


def fill_wrench_stamped(message: WrenchStamped, stamp_ns: int, force: np.ndarray,
                        torque: np.ndarray) -> WrenchStamped:
    """Write a force (N) and torque (N m) and the stamp into ``message``."""
    fill_stamp(message.header, stamp_ns)
    wrench = message.wrench
    wrench.force.x, wrench.force.y, wrench.force.z = force.tolist()
    wrench.torque.x, wrench.torque.y, wrench.torque.z = torque.tolist()
    return message
