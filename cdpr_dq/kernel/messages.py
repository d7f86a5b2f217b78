"""
ROS messages as CDR bytes, one message at a time.

Header stamps, a JointState read, and the fields of fk_node's outputs in their message order:
the one implementation behind :mod:`cdpr_dq.bags.cdr` (the replay's bulk serializers and
decoders) and the estimator's serialized path (fk_node), so the node and the bags agree byte
for byte. CDR here is the little-endian encapsulation ``00 01 00 00`` followed by the payload,
whose fields are aligned counting from byte 4. Bytes are assembled explicitly, so the stamps
do not depend on the host's byte order; float64 fields are copied as the host holds them
(every ROS 2 platform is little-endian).
"""

import numpy as np

from .dq import velocities_from_twist
from .jit import jit, jit_noalloc

NS = 1_000_000_000
POSE_VALUES = 7
TWIST_VALUES = 6
ODOMETRY_VALUES = 85
WRENCH_VALUES = 6

# A JointState layout packed for the kernel (int64): the serialized size, the three float64
# arrays (start, count; the start counts float64s from byte 4), then the checked bytes.
J_SIZE = 0
J_ARRAYS = 1
J_CHECKED = 7          # K, the number of checked bytes
J_WHERE = 8            # K byte offsets, then the K bytes expected there

# One output message of a table row (int64): where its stamp starts (a byte offset), where its
# float64 values start (an index into the float64 view of the same buffer), how many, and
# whether the values written last are to be sent (1) or there were none (0).
M_STAMP = 0
M_VALUES = 1
M_COUNT = 2
M_SENT = 3


@jit_noalloc
def word(raw, at, little):
    """Return the uint32 at byte ``at`` of ``raw`` (uint8), little- or big-endian."""
    value = 0
    for b in range(4):
        value |= np.int64(raw[at + (b if little else 3 - b)]) << (8 * b)
    return value


@jit_noalloc
def read_stamp(raw):
    """
    Return the header stamp, ns, of a serialized stamped message (``raw`` uint8).

    builtin_interfaces/Time is int32 ``sec`` and uint32 ``nanosec`` at bytes 4-11, in the byte
    order of the encapsulation (bit 0 of byte 1 set: little-endian).
    """
    little = (raw[1] & 1) == 1
    sec = word(raw, 4, little)
    if sec >= 1 << 31:
        sec -= 1 << 32
    return sec * NS + word(raw, 8, little)


@jit_noalloc
def write_stamp(message, at, stamp):
    """Write ``stamp`` (ns, >= 0) as a little-endian Time at byte ``at`` of ``message``."""
    sec, nanosec = stamp // NS, stamp % NS
    for b in range(4):
        message[at + b] = (sec >> (8 * b)) & 0xFF
        message[at + 4 + b] = (nanosec >> (8 * b)) & 0xFF


@jit
def read_stamps(matrix, out):
    """Write the header stamps (N,), ns, of the serialized messages, the rows of ``matrix``."""
    for row in range(matrix.shape[0]):
        out[row] = read_stamp(matrix[row])


@jit
def write_stamps(matrix, stamps):
    """Write header stamps (N,), ns, into the little-endian messages, the rows of ``matrix``."""
    for row in range(matrix.shape[0]):
        write_stamp(matrix[row], 4, stamps[row])


@jit_noalloc
def layout_matches(raw, layout):
    """
    Return whether the JointState ``raw`` (uint8) has the packed ``layout`` (``J_*``).

    Its size and its checked bytes (the lengths, names and terminators, not the alignment
    padding, which Fast CDR leaves uninitialized) must be those of the layout.
    """
    if raw.size != layout[J_SIZE]:
        return False
    checked = layout[J_CHECKED]
    for j in range(checked):
        if raw[layout[J_WHERE + j]] != layout[J_WHERE + checked + j]:
            return False
    return True


@jit_noalloc
def copy_payload(raw, payload):
    """Copy the bytes from byte 4 of ``raw`` into ``payload`` (the bytes of aligned floats)."""
    for j in range(payload.size):
        payload[j] = raw[4 + j]


@jit_noalloc
def pose_values(position, orientation, out):
    """
    Write geometry_msgs/Pose's fields (7): position x, y, z (m), orientation x, y, z, w.

    ``orientation`` is the core's scalar-first quaternion (w, x, y, z).
    """
    for k in range(3):
        out[k] = position[k]
        out[3 + k] = orientation[1 + k]
    out[6] = orientation[0]


@jit_noalloc
def twist_values(phi, out):
    """
    Write geometry_msgs/Twist's fields (6): linear v (m/s), then angular w (rad/s).

    ``phi`` is the pure dual quaternion φ = ½w + ½εv (eq. 32,
    :func:`cdpr_dq.kernel.dq.velocities_from_twist`); both halves stay in its frame.
    """
    velocities_from_twist(phi, out[3:6], out[0:3])


@jit_noalloc
def odometry_values(pose, pose_covariance, twist, twist_covariance, out):
    """
    Write nav_msgs/Odometry's float fields (85) after its strings.

    ``pose`` (7) and ``twist`` (6) in message order (:func:`pose_values`,
    :func:`twist_values`), the covariances (36 each) in the nav_msgs order, row-major.
    """
    for k in range(7):
        out[k] = pose[k]
    for k in range(36):
        out[7 + k] = pose_covariance[k]
        out[49 + k] = twist_covariance[k]
    for k in range(6):
        out[43 + k] = twist[k]


@jit_noalloc
def wrench_values(force, torque, out):
    """Write geometry_msgs/Wrench's fields (6): force (N), then torque (N m)."""
    for k in range(3):
        out[k] = force[k]
        out[3 + k] = torque[k]
