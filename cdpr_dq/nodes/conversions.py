"""
Conversions between ROS messages and the estimator's numpy values (no math here).

Quaternions: the core is scalar first (w, x, y, z), geometry_msgs is (x, y, z, w).
Covariances: the estimator already gives them in the nav_msgs order and frames; they are
flattened row-major into the 36-element message arrays.
"""

from __future__ import annotations

from typing import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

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


def _fill_pose(pose, estimate: Estimate) -> None:
    position, orientation = pose.position, pose.orientation
    position.x, position.y, position.z = estimate.position.tolist()
    orientation.w, orientation.x, orientation.y, orientation.z = estimate.orientation.tolist()


def _fill_twist(twist, estimate: Estimate) -> None:
    linear, angular = twist.linear, twist.angular
    if estimate.linear_velocity is None:
        linear.x = linear.y = linear.z = angular.x = angular.y = angular.z = 0.0
        return
    linear.x, linear.y, linear.z = estimate.linear_velocity.tolist()
    angular.x, angular.y, angular.z = estimate.angular_velocity.tolist()


def _fill_stamp(header, nanoseconds: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(nanoseconds), NS_PER_S)


def fill_pose_stamped(message: PoseStamped, estimate: Estimate) -> PoseStamped:
    """Write the platform pose and the stamp into ``message`` (frame_id left as it is)."""
    _fill_stamp(message.header, estimate.stamp_ns)
    _fill_pose(message.pose, estimate)
    return message


def fill_transform_stamped(message: TransformStamped, estimate: Estimate) -> TransformStamped:
    """
    Write the platform pose as the transform parent → child and the stamp into ``message``.

    The transform of ``frame_id`` (world) → ``child_frame_id`` (platform), left as they are,
    is the pose itself (REP 105): translation t and rotation Q of η = Q + ½εtQ (eq. 21).
    """
    _fill_stamp(message.header, estimate.stamp_ns)
    translation, rotation = message.transform.translation, message.transform.rotation
    translation.x, translation.y, translation.z = estimate.position.tolist()
    rotation.w, rotation.x, rotation.y, rotation.z = estimate.orientation.tolist()
    return message


def fill_twist_stamped(message: TwistStamped, estimate: Estimate) -> TwistStamped:
    """Write the body twist (w, v, platform frame) and the stamp into ``message``."""
    _fill_stamp(message.header, estimate.stamp_ns)
    _fill_twist(message.twist, estimate)
    return message


def fill_odometry(message: Odometry, estimate: Estimate) -> Odometry:
    """Write pose, twist, their covariances (6×6 row-major) and the stamp into ``message``."""
    _fill_stamp(message.header, estimate.stamp_ns)
    _fill_pose(message.pose.pose, estimate)
    message.pose.covariance = estimate.pose_covariance.reshape(36)
    _fill_twist(message.twist.twist, estimate)
    message.twist.covariance = estimate.twist_covariance.reshape(36)
    return message


def fill_wrench_stamped(message: WrenchStamped, estimate: Estimate) -> WrenchStamped:
    """Write the cable force and torque (platform origin and frame) and the stamp."""
    _fill_stamp(message.header, estimate.stamp_ns)
    wrench = message.wrench
    wrench.force.x, wrench.force.y, wrench.force.z = estimate.force.tolist()
    wrench.torque.x, wrench.torque.y, wrench.torque.z = estimate.torque.tolist()
    return message


def pose_stamped(estimate: Estimate, frame_id: str) -> PoseStamped:
    """Return the platform pose in ``frame_id`` (the world frame)."""
    message = PoseStamped()
    message.header.frame_id = frame_id
    return fill_pose_stamped(message, estimate)


def twist_stamped(estimate: Estimate, frame_id: str) -> TwistStamped:
    """Return the body twist (w, v) in ``frame_id`` (the platform frame)."""
    message = TwistStamped()
    message.header.frame_id = frame_id
    return fill_twist_stamped(message, estimate)


def odometry(estimate: Estimate, world_frame: str, platform_frame: str) -> Odometry:
    """Return nav_msgs/Odometry: pose in ``world_frame``, twist in ``platform_frame``."""
    message = Odometry()
    message.header.frame_id = world_frame
    message.child_frame_id = platform_frame
    return fill_odometry(message, estimate)


def wrench_stamped(estimate: Estimate, frame_id: str) -> WrenchStamped:
    """Return the cable wrench (force, torque at the platform origin) in ``frame_id``."""
    message = WrenchStamped()
    message.header.frame_id = frame_id
    return fill_wrench_stamped(message, estimate)
