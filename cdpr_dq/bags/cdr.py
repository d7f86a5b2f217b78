"""
Little-endian CDR of the few ROS 2 message layouts a replay and fk_node need, with numpy.

JointState messages that share one layout (same names, same array lengths) differ only in
their stamps, frame id characters and float arrays, so a batch of them is an ``(N, size)``
``uint8`` matrix whose fields are strided columns; :func:`joint_state_layout` finds where the
fields are.  Stamped poses, twists, wrenches and odometry with constant frame ids are a stamp,
constant strings and float64 values (:class:`FixedLayout`), serialized the same way.  Offsets
are counted from the start of the message, alignment from the end of the 4-byte encapsulation
header, as CDR does.  fk_node uses the same layouts one message at a time
(:class:`JointStateDecoder`, :class:`FixedMessage`): its input and outputs never become rclpy
message objects, whose conversion cost more than the estimation (docs/fk_node.md).
"""

from __future__ import annotations

import functools
import struct
import time
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from cdpr_dq.kernel import kernel_input, messages
from cdpr_dq.kernel.gufunc import gufunc, into

JOINT_STATE = 'sensor_msgs/msg/JointState'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'        # position xyz, orientation xyzw
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'      # linear xyz, angular xyz
WRENCH_STAMPED = 'geometry_msgs/msg/WrenchStamped'    # force xyz, torque xyz
ODOMETRY = 'nav_msgs/msg/Odometry'                    # pose 7, cov 36, twist 6, cov 36
VALUE_COUNTS = {POSE_STAMPED: 7, TWIST_STAMPED: 6, WRENCH_STAMPED: 6, ODOMETRY: 85}
"""Float64 values after the header and strings of each fixed-layout message type."""
CDR_LE = b'\x00\x01\x00\x00'
NS = 1_000_000_000


@functools.lru_cache(maxsize=1)
def typestore():
    """Return the ROS 2 Jazzy message types of rosbags (built once, on first use)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@dataclass(frozen=True)
class JointStateLayout:
    """Where one JointState CDR layout keeps its fields (offsets into the serialized bytes)."""

    size: int
    frame_id: str
    names: Tuple[str, ...]
    arrays: Tuple[Tuple[int, int], ...]  # (offset, count) of position, velocity, effort
    frame_span: Tuple[int, int]          # frame_id characters, which may differ between rows
    fixed_spans: Tuple[Tuple[int, int], ...]
    """The spans of the bytes that make the layout: the representation id, the string and
    sequence lengths, the names' characters and the strings' terminators. Two messages of one
    size whose bytes agree there have this layout. The alignment padding between fields is
    left out: Fast CDR does not clear it, so it differs between messages of one stream."""


def align(offset: int, size: int) -> int:
    """Align a payload offset (counted after the 4-byte encapsulation header) to ``size``."""
    return offset + (-(offset - 4)) % size


def stamp_ns(raw: bytes) -> int:
    """Return the header stamp of one serialized stamped message (either byte order), ns."""
    return messages.read_stamp(np.frombuffer(raw, dtype=np.uint8, count=12))


def prepare() -> float:
    """
    Compile or load the kernel functions a node calls per message here; return the seconds.

    Those are the stamp reader and writer and the layout check (numba compiles on first use):
    a node calls this before it subscribes, so that its first message is not late.
    """
    start = time.perf_counter()
    message = np.frombuffer(CDR_LE + bytes(8), dtype=np.uint8)
    messages.read_stamp(message)
    messages.layout_matches(message, JointStateDecoder().packed)
    messages.write_stamp(np.zeros(12, dtype=np.uint8), 4, 0)
    return time.perf_counter() - start


_ZERO_STAMP = bytes(8)


def unstamped(raw: bytes) -> bool:
    """Return whether a serialized stamped message's header stamp is zero (unset)."""
    return raw[4:12] == _ZERO_STAMP


def stamps_ns(matrix: np.ndarray) -> np.ndarray:
    """Return the header stamps (N,) of serialized messages, the rows of ``matrix``, ns."""
    out = np.empty(len(matrix), dtype=np.int64)
    messages.read_stamps(matrix, out)
    return out


def write_stamps(out: np.ndarray, stamps: np.ndarray) -> None:
    """Write header stamps (N,) ns into the little-endian messages, the rows of ``out``."""
    messages.write_stamps(out, kernel_input(stamps, np.int64))


def joint_state_layout(raw: bytes) -> JointStateLayout:
    """
    Walk one little-endian CDR JointState and record its layout.

    Bytes after the effort array are padding: ``rclpy.serialization.serialize_message``
    leaves 4-8 of them (rmw_fastrtps sizes its buffer by an estimate), and a bag written
    with it holds them. Raises ValueError (or struct.error) for bytes that are not such a
    message.
    """
    if raw[:4] != CDR_LE:
        raise ValueError('not little-endian CDR')
    size = len(raw)
    spans = [(0, 2)]

    def u32(offset: int) -> int:
        if offset + 4 > size:
            raise ValueError('message ends inside a length field')
        spans.append((offset, offset + 4))
        return struct.unpack_from('<I', raw, offset)[0]

    def string(offset: int, fixed: bool = True) -> Tuple[str, int, int]:
        offset = align(offset, 4)
        length = u32(offset)
        start, end = offset + 4, offset + 4 + length
        if length == 0 or end > size or raw[end - 1] != 0:
            raise ValueError('malformed string')
        spans.append((start if fixed else end - 1, end))
        return raw[start:end - 1].decode('utf-8'), start, end

    frame_id, frame_start, offset = string(12, fixed=False)
    count = u32(align(offset, 4))
    offset = align(offset, 4) + 4
    names = []
    for _ in range(count):
        name, _, offset = string(offset)
        names.append(name)
    arrays = []
    for _ in range(3):
        offset = align(offset, 4)
        count = u32(offset)
        offset += 4
        if count:
            offset = align(offset, 8)
        arrays.append((offset, count))
        offset += 8 * count
        if offset > size:
            raise ValueError('message ends inside an array')
    return JointStateLayout(size, frame_id, tuple(names), tuple(arrays),
                            (frame_start, frame_start + len(frame_id.encode('utf-8'))),
                            _merged(spans))


def _merged(spans: Sequence[Tuple[int, int]]) -> Tuple[Tuple[int, int], ...]:
    """Return byte spans with touching ones joined (fewer comparisons per message)."""
    merged = [list(spans[0])]
    for start, end in spans[1:]:
        if start == merged[-1][1]:
            merged[-1][1] = end
        else:
            merged.append([start, end])
    return tuple((start, end) for start, end in merged)


def header_sequence_length(raw: bytes, string_lists: int = 0) -> int:
    """
    Return the length of the sequence after a message's Header and ``string_lists`` lists.

    That is the count of ``points`` of a trajectory_msgs/MultiDOFJointTrajectory
    (``string_lists=1``, for ``joint_names``) or of ``poses`` of a nav_msgs/Path (0), read
    from the serialized bytes (either byte order) without deserializing the rest, so that a
    message too large to use is refused before any work.  Raises ValueError for bytes that
    end too early.
    """
    order = '<' if raw[1:2] == b'\x01' else '>'
    offset = 12  # encapsulation header, stamp sec and nanosec

    def u32() -> int:
        nonlocal offset
        offset = align(offset, 4)
        if offset + 4 > len(raw):
            raise ValueError('message ends inside a length field')
        value = struct.unpack_from(order + 'I', raw, offset)[0]
        offset += 4
        return value

    def skip_string() -> None:
        nonlocal offset
        length = u32()
        offset += length

    skip_string()  # frame_id
    for _ in range(string_lists):
        for _ in range(u32()):
            skip_string()
    return u32()


def row_matrix(raws: Sequence[bytes], size: int) -> np.ndarray:
    """Return messages of one serialized size as the rows of a ``uint8`` matrix."""
    return np.frombuffer(b''.join(raws), dtype=np.uint8).reshape(len(raws), size)


def decode_joint_state_rows(matrix: np.ndarray,
                            layout: JointStateLayout) -> Tuple[np.ndarray, ...]:
    """
    Decode JointState rows of one size with the layout of their first row.

    Returns
    -------
    tuple
        (matches, stamps ns, positions, velocities, efforts): ``matches`` (N,) tells the rows
        whose layout bytes (:attr:`JointStateLayout.fixed_spans`) equal the first row's, so
        that the decoded fields are theirs.

    """
    template = matrix[0]
    fixed = np.zeros(layout.size, dtype=bool)
    for start, end in layout.fixed_spans:
        fixed[start:end] = True
    matches = np.all(matrix[:, fixed] == template[fixed], axis=1)
    arrays = [np.ascontiguousarray(matrix[:, off:off + 8 * count]).view('<f8')
              for off, count in layout.arrays]
    return (matches, stamps_ns(matrix), *arrays)


@dataclass(frozen=True)
class FixedLayout:
    """
    A message made of a header stamp, constant strings and float64 values.

    Stamped poses, twists and wrenches and odometry all have this shape when their frame ids
    are constant, so whole batches of them serialize as one ``uint8`` matrix.
    """

    template: np.ndarray   # (size,) uint8: encapsulation, zero stamp, strings, zero values
    value_offset: int      # byte offset of the first float64
    value_count: int

    @property
    def size(self) -> int:
        """Return the serialized size, bytes."""
        return self.template.size


def fixed_layout(strings: Sequence[str], value_count: int) -> FixedLayout:
    """Return the CDR layout of a stamp, ``strings`` and ``value_count`` float64 values."""
    body = bytearray(CDR_LE) + bytearray(8)
    for text in strings:
        body += bytearray(align(len(body), 4) - len(body))
        encoded = text.encode('utf-8') + b'\x00'
        body += struct.pack('<I', len(encoded)) + encoded
    body += bytearray(align(len(body), 8) - len(body))
    offset = len(body)
    body += bytearray(8 * value_count)
    return FixedLayout(np.frombuffer(bytes(body), dtype=np.uint8), offset, value_count)


def serialize_fixed(layout: FixedLayout, stamps: np.ndarray, values: np.ndarray) -> np.ndarray:
    """
    Serialize ``len(stamps)`` messages of ``layout`` into an ``(N, size)`` uint8 matrix.

    Parameters
    ----------
    layout : FixedLayout
        From :func:`fixed_layout`.
    stamps : ndarray (N,) int
        Header stamps, ns since the epoch (non-negative).
    values : ndarray (N, value_count) float
        The float64 fields in message order.

    """
    stamps = np.asarray(stamps, dtype=np.int64)
    values = np.asarray(values, dtype='<f8').reshape(len(stamps), layout.value_count)
    out = np.tile(layout.template, (len(stamps), 1))
    write_stamps(out, stamps)
    end = layout.value_offset + 8 * layout.value_count
    out[:, layout.value_offset:end] = np.ascontiguousarray(values).view(np.uint8)
    return out


class FixedMessage:
    """
    One serialized message of a :class:`FixedLayout`, refilled in place for each publish.

    Write the float64 fields into :attr:`values` (message order, e.g. :func:`pose_values`),
    then take :meth:`serialized` for ``Publisher.publish``, which sends bytes as they are.
    """

    def __init__(self, layout: FixedLayout) -> None:
        """Start from the layout's template: zero stamp, its strings, zero values."""
        self._buffer = bytearray(layout.template.tobytes())
        self._bytes = np.frombuffer(self._buffer, dtype=np.uint8)
        self.values = np.frombuffer(self._buffer, dtype='<f8', count=layout.value_count,
                                    offset=layout.value_offset)

    def serialized(self, stamp_ns: int) -> bytes:
        """Return the message with header stamp ``stamp_ns`` (ns, >= 0) and the values."""
        messages.write_stamp(self._bytes, 4, stamp_ns)
        return bytes(self._buffer)


class EstimateMessages:
    """
    fk_node's four outputs, serialized: PoseStamped, TwistStamped, Odometry, WrenchStamped.

    ``pose`` and ``odom`` are in ``world_frame``, ``twist`` and ``wrench`` in
    ``platform_frame`` (odom's ``child_frame_id``). They are laid out once, one after the
    other in one buffer, and the estimator's kernel refills them for each published estimate
    (:meth:`cdpr_dq.estimation.estimator.CableStateEstimator.process_serialized`); the order
    of their fields is that of :func:`pose_values`, :func:`twist_values`,
    :func:`odometry_values` and :func:`wrench_values`.
    """

    def __init__(self, world_frame: str, platform_frame: str) -> None:
        """Lay out the four messages with their frame ids."""
        layouts = (fixed_layout([world_frame], 7), fixed_layout([platform_frame], 6),
                   fixed_layout([world_frame, platform_frame], 85),
                   fixed_layout([platform_frame], 6))
        starts, at = [], 4
        for layout in layouts:
            # A start 4 bytes past a multiple of 8 puts the float64 fields (8-aligned from the
            # message's byte 4) on 8-aligned addresses: one float64 view reaches them all.
            at += (4 - at) % 8
            starts.append(at)
            at += layout.size
        self._buffer = bytearray(at + (-at) % 8)
        self.bytes = np.frombuffer(self._buffer, dtype=np.uint8)
        """The buffer (uint8) that holds the four messages."""
        self.floats = np.frombuffer(self._buffer, dtype=np.float64)
        """A float64 view of :attr:`bytes`."""
        self.table = np.array([(start + 4, (start + layout.value_offset) // 8,
                                layout.value_count, 0)
                               for start, layout in zip(starts, layouts)], dtype=np.int64)
        """Per message (rows pose, twist, odom, wrench): the byte offset of its stamp, the
        index of its first value in :attr:`floats`, the number of values, and whether the
        last estimate written had this output (``M_*`` columns of
        :mod:`cdpr_dq.kernel.messages`)."""
        self._sent = self.table[:, messages.M_SENT]
        for start, layout in zip(starts, layouts):
            self.bytes[start:start + layout.size] = layout.template
        view = memoryview(self._buffer)
        self._views = tuple(view[start:start + layout.size]
                            for start, layout in zip(starts, layouts))

    def serialized(self) -> tuple:
        """
        Return the four messages of the last estimate as bytes: pose, twist, odom, wrench.

        ``twist`` is None when the estimate had no twist (odom then carries a zero twist),
        ``wrench`` None when it had no wrench; all four are None before the first estimate.
        """
        return tuple(bytes(view) if sent else None
                     for view, sent in zip(self._views, self._sent.tolist()))


def _pose_values(position, orientation, out):
    messages.pose_values(position, orientation, out)


def _twist_values(phi, out):
    messages.twist_values(phi, out)


def _odometry_values(pose, pose_covariance, twist, twist_covariance, out):
    messages.odometry_values(pose, pose_covariance, twist, twist_covariance, out)


def _wrench_values(force, torque, out):
    messages.wrench_values(force, torque, out)


_V = 'float64[:]'


def pose_values(position: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """
    Return geometry_msgs/Pose's fields (..., 7): position x, y, z (m), orientation x, y, z, w.

    ``orientation`` is the core's scalar-first quaternion (w, x, y, z), (..., 4)
    (:func:`cdpr_dq.kernel.messages.pose_values`).
    """
    return into(gufunc(_pose_values, (_V, _V, _V), '(a),(b),(c)'), (7,),
                (np.asarray(position, dtype=float), 1), (np.asarray(orientation, dtype=float), 1))


def twist_values(twist: np.ndarray) -> np.ndarray:
    """
    Return geometry_msgs/Twist's fields (..., 6): linear v (m/s), then angular w (rad/s).

    ``twist`` is the pure dual quaternion φ = ½w + ½εv (eq. 32) in the basis
    (i, j, k, εi, εj, εk), (..., 6); both halves are in the platform frame
    (:func:`cdpr_dq.kernel.messages.twist_values`).
    """
    return gufunc(_twist_values, (_V, _V), '(n)->(n)')(np.asarray(twist, dtype=float))


def odometry_values(pose: np.ndarray, pose_covariance: np.ndarray, twist: np.ndarray,
                    twist_covariance: np.ndarray) -> np.ndarray:
    """
    Return nav_msgs/Odometry's float fields (..., 85) after its strings.

    ``pose`` (..., 7) and ``twist`` (..., 6) in message order (:func:`pose_values`,
    :func:`twist_values`), the covariances (..., 6, 6) in the nav_msgs order, row-major
    (:func:`cdpr_dq.kernel.messages.odometry_values`).
    """
    def flat(covariance):
        covariance = np.asarray(covariance, dtype=float)
        return covariance.reshape(*covariance.shape[:-2], 36)

    return into(gufunc(_odometry_values, (_V,) * 5, '(a),(b),(c),(d),(e)'), (85,),
                (np.asarray(pose, dtype=float), 1), (flat(pose_covariance), 1),
                (np.asarray(twist, dtype=float), 1), (flat(twist_covariance), 1))


def wrench_values(force: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """
    Return geometry_msgs/Wrench's fields (..., 6): force (N), then torque (N m).

    (:func:`cdpr_dq.kernel.messages.wrench_values`.)
    """
    return into(gufunc(_wrench_values, (_V, _V, _V), '(a),(b),(c)'), (6,),
                (np.asarray(force, dtype=float), 1), (np.asarray(torque, dtype=float), 1))


def has_layout(raw: np.ndarray, decoder: JointStateDecoder) -> bool:
    """Return whether the JointState ``raw`` (uint8) has the layout ``decoder`` last learnt."""
    return messages.layout_matches(raw, decoder.packed)


class JointStateDecoder:
    """
    Decode serialized JointStates one at a time, walking each new layout once.

    A stream of one sensor repeats its layout (names, array lengths), so after the first
    message a decode checks the layout's bytes (:attr:`JointStateLayout.fixed_spans`) and
    reads the stamp and the arrays where they are. :attr:`packed` is the same check and
    the same places for the kernel (:func:`cdpr_dq.kernel.messages.layout_matches`).
    """

    def __init__(self) -> None:
        """Start without a layout: the first message is walked."""
        self.layout: Optional[JointStateLayout] = None
        self.packed = np.zeros(messages.J_WHERE, dtype=np.int64)
        self.packed[messages.J_SIZE] = -1
        """The layout packed for the kernel (``J_*`` of :mod:`cdpr_dq.kernel.messages`)."""
        self._slices: Tuple[slice, ...] = ()

    def learn(self, raw: bytes) -> JointStateLayout:
        """
        Walk ``raw`` and take its layout for the messages that follow; return it.

        Raises ValueError (or struct.error, UnicodeDecodeError) for bytes that are not a
        little-endian CDR JointState.
        """
        layout = joint_state_layout(raw)
        where = np.concatenate([np.arange(start, end, dtype=np.int64)
                                for start, end in layout.fixed_spans])
        # Every non-empty array starts 8-aligned after the 4-byte encapsulation header, so
        # one float64 view from byte 4 holds all three.
        starts = [((offset - 4) // 8 if count else 0, count) for offset, count in layout.arrays]
        self.packed = np.concatenate([
            [layout.size], np.ravel(starts), [where.size], where,
            np.frombuffer(raw, dtype=np.uint8)[where]]).astype(np.int64)
        self._slices = tuple(slice(start, start + count) for start, count in starts)
        self.layout = layout
        return layout

    def decode(self, raw: bytes) -> Tuple[Tuple[str, ...], np.ndarray, np.ndarray, np.ndarray,
                                          int]:
        """
        Return (names, positions, velocities, efforts, stamp_ns) of one message.

        The arrays (m, m/s, N) are float64, aligned and writable, in one new buffer; the
        stamp is in ns. Raises ValueError (or struct.error, UnicodeDecodeError) for bytes
        that are not a little-endian CDR JointState.
        """
        raw_bytes = np.frombuffer(raw, dtype=np.uint8)
        if not has_layout(raw_bytes, self):
            self.learn(raw)
        floats = np.frombuffer(raw, dtype='<f8', count=(len(raw) - 4) // 8, offset=4).copy()
        position, velocity, effort = self._slices
        return (self.layout.names, floats[position], floats[velocity], floats[effort],
                messages.read_stamp(raw_bytes))


def _rows(values, count: int) -> np.ndarray:
    """Return ``values`` as float64 rows (count, k); zero rows keep the width of the last axis."""
    array = np.asarray(values, dtype='<f8')
    if count:
        return array.reshape(count, -1)
    return array.reshape(0, array.shape[-1] if array.ndim > 1 else 0)


def serialize_joint_states(names: Sequence[str], stamps: np.ndarray, positions: np.ndarray,
                           velocities: Optional[np.ndarray] = None,
                           efforts: Optional[np.ndarray] = None,
                           frame_id: str = '') -> np.ndarray:
    """
    Serialize JointState messages sharing ``names`` into an ``(N, size)`` uint8 matrix.

    Parameters
    ----------
    names : sequence of str
        The ``name`` field of every message.
    stamps : ndarray (N,) int
        Header stamps, ns.
    positions, velocities, efforts : ndarray (N, n) float or None
        The arrays; None for an empty ``velocity`` or ``effort``.
    frame_id : str
        Header frame id of every message.

    """
    stamps = np.asarray(stamps, dtype=np.int64)
    arrays = [_rows(a, len(stamps)) if a is not None else np.zeros((len(stamps), 0))
              for a in (positions, velocities, efforts)]
    store = typestore()
    msgtypes = store.types
    template = msgtypes[JOINT_STATE](
        header=msgtypes['std_msgs/msg/Header'](
            stamp=msgtypes['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=frame_id),
        name=list(names), position=np.zeros(arrays[0].shape[1]),
        velocity=np.zeros(arrays[1].shape[1]), effort=np.zeros(arrays[2].shape[1]))
    raw = bytes(store.serialize_cdr(template, JOINT_STATE))
    layout = joint_state_layout(raw)
    out = np.tile(np.frombuffer(raw, dtype=np.uint8), (len(stamps), 1))
    write_stamps(out, stamps)
    for (offset, count), values in zip(layout.arrays, arrays):
        if count:
            out[:, offset:offset + 8 * count] = np.ascontiguousarray(values).view(np.uint8)
    return out
