"""
Reading and writing rosbag2 bags without rosbag2: JointState in bulk, outputs as MCAP.

Input bags are rosbag2 directories (``metadata.yaml`` plus MCAP or SQLite3 storage) or bare
``.mcap`` files, opened with ``rosbags``.  JointState messages are decoded in bulk: messages
sharing one CDR layout (same names, same array lengths) are stacked into one ``uint8`` matrix and
their stamps and arrays read as strided numpy views, which is far faster than deserializing each
message; any other message falls back to ``rosbags``' deserializer.

Output bags are always rosbag2 directories with MCAP storage, written by :class:`BagWriter`:
messages of fixed layout (stamped poses, twists, odometry, wrenches with constant frame ids) are
serialized to CDR as numpy matrices and written chunk by chunk with their message indexes, so
that ``rosbags``, the ``mcap`` library and ``ros2 bag`` read them.  The bag is assembled in a
temporary directory next to the target and moved into place only when complete.

Every failure that is the input's fault raises :class:`BagError` with a one-line message naming
the path and what is wrong with it.
"""

from __future__ import annotations

import functools
import os
import shutil
import struct
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import yaml

JOINT_STATE = 'sensor_msgs/msg/JointState'
MCAP_MAGIC = b'\x89MCAP0\r\n'
CDR_LE = b'\x00\x01\x00\x00'
NS = 1_000_000_000
_CHUNK_BYTES = 1 << 21


class BagError(ValueError):
    """A bag that cannot be used, with a one-line message naming the path and the problem."""


@functools.lru_cache(maxsize=1)
def _typestore():
    """Return the ROS 2 Jazzy message types of rosbags (built once, on first use)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


# --------------------------------------------------------------------------------------------
# Opening bags


def _check_input_path(path: Path) -> None:
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            raise BagError(f'{path}: not a rosbag2 bag (directory without metadata.yaml)')
        return
    with open(path, 'rb') as stream:
        head = stream.read(len(MCAP_MAGIC))
    if path.suffix == '.db3':
        return
    if head != MCAP_MAGIC:
        if not head:
            raise BagError(f'{path}: empty file, not a bag')
        raise BagError(f'{path}: not a bag (neither a rosbag2 directory nor an MCAP file)')
    if path.suffix != '.mcap':
        raise BagError(f'{path}: MCAP file must have the .mcap suffix to be read')


def _describe(error: BaseException) -> str:
    text = ' '.join(str(error).split()) or type(error).__name__
    return text.rstrip('.')


@contextmanager
def open_reader(path: os.PathLike | str) -> Iterator:
    """
    Open a rosbag2 directory or bare ``.mcap``/``.db3`` file with ``rosbags``.

    Parameters
    ----------
    path
        Bag directory or storage file.

    Yields
    ------
    rosbags.rosbag2.Reader
        The open reader.

    Raises
    ------
    BagError
        Missing path, not a bag, or storage that cannot be opened (truncated or corrupt).

    """
    from rosbags.rosbag2 import Reader
    path = Path(path)
    _check_input_path(path)
    try:
        reader = Reader(path)
        reader.open()
    except BagError:
        raise
    except Exception as error:  # rosbags raises ReaderError, OSError, apsw and yaml errors
        raise BagError(f'{path}: cannot open bag: truncated or corrupt '
                       f'({_describe(error)})') from None
    try:
        yield reader
    finally:
        reader.close()


def topic_connections(reader, path: Path, topic: str, msgtype: str) -> list:
    """
    Return the reader's connections on ``topic``, checking it exists, has ``msgtype`` and data.

    Raises
    ------
    BagError
        Topic not in the bag (the message lists the topics it has), wrong message type on it,
        or no messages on it.

    """
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        available = ', '.join(sorted({c.topic for c in reader.connections})) or 'none'
        raise BagError(f'{path}: topic {topic} not in the bag (topics: {available})')
    wrong = sorted({c.msgtype for c in conns if c.msgtype != msgtype})
    if wrong:
        raise BagError(f'{path}: topic {topic} has type {", ".join(wrong)}, expected {msgtype}')
    if sum(c.msgcount for c in conns) == 0 and reader.message_count == 0:
        raise BagError(f'{path}: empty bag (no messages on {topic})')
    return conns


def read_raw(path: os.PathLike | str, topic: str,
             msgtype: str = JOINT_STATE) -> Tuple[List[bytes], np.ndarray, object]:
    """
    Return the serialized messages on ``topic``, their log times (ns) and their connection.

    Raises
    ------
    BagError
        For every problem listed in :func:`open_reader` and :func:`topic_connections`, for
        storage that fails while being read, and for a topic without messages.

    """
    path = Path(path)
    with open_reader(path) as reader:
        conns = topic_connections(reader, path, topic, msgtype)
        fast = read_indexed_mcap(path, topic)
        if fast is not None and fast[0]:
            return fast[0], fast[1], conns[0]
        raws: List[bytes] = []
        times: List[int] = []
        try:
            for _, timestamp, data in reader.messages(connections=conns):
                raws.append(data)
                times.append(timestamp)
        except Exception as error:  # truncated chunks, bad CRCs, sqlite corruption
            raise BagError(f'{path}: truncated or corrupt bag while reading {topic} '
                           f'({_describe(error)})') from None
        if not raws:
            raise BagError(f'{path}: empty bag (no messages on {topic})')
        return raws, np.asarray(times, dtype=np.int64), conns[0]


def _mcap_files(path: Path) -> Optional[List[Path]]:
    """Return the MCAP storage files of a bag without message or file compression, or None."""
    if path.is_file():
        return [path] if path.suffix == '.mcap' else None
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None
    if info.get('storage_identifier') != 'mcap' or (info.get('compression_mode') or '') != '':
        return None
    return [path / Path(name).name for name in info.get('relative_file_paths', [])]


def _decompressor(name: str):
    if name == '':
        return lambda data, size: data
    if name == 'zstd':
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        return lambda data, size: zstd.decompress(data)
    if name == 'lz4':
        from lz4.frame import decompress
        return lambda data, size: decompress(data)
    return None


def _read_errors() -> tuple:
    from mcap.exceptions import McapError
    return (McapError, OSError, ValueError, struct.error, IndexError, KeyError, EOFError)


def _indexed_plan(path: Path, topic: str) -> Optional[list]:
    """Return [(file, chunk index, message index offsets)] of a topic, or None if unindexed."""
    from mcap.reader import make_reader
    files = _mcap_files(path)
    if not files:
        return None
    plan = []
    try:
        for name in files:
            with open(name, 'rb') as stream:
                summary = make_reader(stream).get_summary()
            if summary is None or not summary.chunk_indexes:
                return None
            channels = {c.id for c in summary.channels.values() if c.topic == topic}
            for index in summary.chunk_indexes:
                wanted = [index.message_index_offsets[c] for c in channels
                          if c in index.message_index_offsets]
                if wanted:
                    plan.append((name, index, wanted))
    except _read_errors():
        return None
    return plan


def _sequential(plan: list) -> bool:
    """Return whether the planned chunks follow each other in time without overlapping."""
    ends = [index.message_end_time for _, index, _ in plan]
    starts = [index.message_start_time for _, index, _ in plan]
    return all(start > end for start, end in zip(starts[1:], ends[:-1]))


def _plan_chunks(path: Path, plan: list) -> Iterator[Tuple[List[bytes], np.ndarray]]:
    """Yield each planned chunk's messages in log-time order (stable)."""
    for name, index, offsets in plan:
        with open(name, 'rb') as stream:
            raws, times = _chunk_messages(stream, index, offsets, path)
        order = np.argsort(times, kind='stable')
        if np.any(np.diff(order) != 1):
            raws = [raws[i] for i in order]
        yield raws, times[order]


def read_indexed_mcap(path: os.PathLike | str,
                      topic: str) -> Optional[Tuple[List[bytes], np.ndarray]]:
    """
    Read a topic of indexed MCAP storage through its chunk and message indexes.

    The message index of each chunk gives every message's offset, so whole chunks are
    decompressed, checked against their CRC and cut into messages with numpy, without walking
    the records one by one.  Messages come in log-time order (stable).

    Returns
    -------
    tuple (list of bytes, ndarray int64) or None
        The serialized messages and their log times; None when the storage is not indexed
        MCAP or anything in it does not add up, for the caller to read it another way.

    Raises
    ------
    BagError
        A chunk whose CRC does not match its data.

    """
    path = Path(path)
    plan = _indexed_plan(path, topic)
    if plan is None:
        return None
    try:
        chunks = list(_plan_chunks(path, plan))
    except _read_errors():
        return None
    if not chunks:
        return [], np.zeros(0, dtype=np.int64)
    raws = [raw for chunk_raws, _ in chunks for raw in chunk_raws]
    log_times = np.concatenate([times for _, times in chunks])
    order = np.argsort(log_times, kind='stable')
    if np.any(np.diff(order) != 1):
        raws = [raws[i] for i in order]
    return raws, log_times[order]


def iter_raw(path: os.PathLike | str, topic: str, msgtype: str = JOINT_STATE,
             block: int = 50_000) -> Iterator[Tuple[List[bytes], np.ndarray]]:
    """
    Yield the serialized messages of ``topic`` in log-time order, in blocks of >= ``block``.

    Memory stays bounded by the block size (and one MCAP chunk): indexed MCAP whose chunks
    follow each other in time is read chunk by chunk through its indexes, anything else
    through rosbags' merged message stream.

    Raises
    ------
    BagError
        As :func:`read_raw`, possibly after some blocks were yielded (corrupt data further on).

    """
    path = Path(path)
    with open_reader(path) as reader:
        conns = topic_connections(reader, path, topic, msgtype)
        plan = _indexed_plan(path, topic)
        if plan is not None and _sequential(plan):
            source = _plan_chunks(path, plan)
        else:
            source = _rosbags_groups(reader, conns, block)
        raws: List[bytes] = []
        times: List[np.ndarray] = []
        count = 0
        try:
            for chunk_raws, chunk_times in source:
                raws += chunk_raws
                times.append(chunk_times)
                count += len(chunk_raws)
                if count >= block:
                    yield raws, np.concatenate(times)
                    raws, times, count = [], [], 0
        except BagError:
            raise
        except Exception as error:  # truncated chunks, bad CRCs, sqlite corruption
            raise BagError(f'{path}: truncated or corrupt bag while reading {topic} '
                           f'({_describe(error)})') from None
        if count:
            yield raws, np.concatenate(times)


def _rosbags_groups(reader, conns, size: int) -> Iterator[Tuple[List[bytes], np.ndarray]]:
    raws: List[bytes] = []
    times: List[int] = []
    for _, timestamp, data in reader.messages(connections=conns):
        raws.append(data)
        times.append(timestamp)
        if len(raws) >= size:
            yield raws, np.asarray(times, dtype=np.int64)
            raws, times = [], []
    if raws:
        yield raws, np.asarray(times, dtype=np.int64)


def _chunk_messages(stream, index, message_index_offsets, path: Path):
    """Return (messages, log times) of the channels whose message indexes start at offsets."""
    decompress = _decompressor(index.compression)
    if decompress is None:
        raise ValueError(f'unsupported chunk compression {index.compression!r}')
    stream.seek(index.chunk_start_offset)
    record = stream.read(index.chunk_length)
    if len(record) != index.chunk_length or record[0] != 0x06:
        raise ValueError('chunk record does not match its index')
    _, _, size, crc = struct.unpack_from('<QQQI', record, 9)
    name_length = struct.unpack_from('<I', record, 37)[0]
    start = 41 + name_length + 8
    data = decompress(record[start:start + index.compressed_size], size)
    if len(data) != size:
        raise ValueError('chunk size does not match its header')
    if crc and zlib.crc32(data) != crc:
        raise BagError(f'{path}: truncated or corrupt MCAP (chunk checksum mismatch at '
                       f'offset {index.chunk_start_offset})')
    pairs = []
    for offset in message_index_offsets:
        stream.seek(offset)
        head = stream.read(15)
        if len(head) != 15 or head[0] != 0x07:
            raise ValueError('message index record missing')
        length = struct.unpack_from('<I', head, 11)[0]
        entries = stream.read(length)
        if len(entries) != length or length % 16:
            raise ValueError('message index record cut short')
        pairs.append(np.frombuffer(entries, dtype='<u8').reshape(-1, 2))
    entries = np.concatenate(pairs).astype(np.int64)
    offsets = entries[:, 1]
    buffer = np.frombuffer(data, dtype=np.uint8)
    if np.any(offsets + 31 > size) or np.any(buffer[offsets] != 0x05):
        raise ValueError('message index points outside the chunk or not at a message')
    lengths = buffer[(offsets[:, None] + np.arange(1, 9))].copy().view('<u8')[:, 0]
    ends = offsets + 9 + lengths.astype(np.int64)
    if np.any(lengths < 22) or np.any(ends > size):
        raise ValueError('message record overruns its chunk')
    log_times = buffer[(offsets[:, None] + np.arange(15, 23))].copy().view('<u8')[:, 0]
    return ([data[a:b] for a, b in zip((offsets + 31).tolist(), ends.tolist())],
            log_times.astype(np.int64))


# --------------------------------------------------------------------------------------------
# Bulk JointState decoding


@dataclass
class JointStates:
    """
    JointState messages of one topic as arrays, one row per message in log-time order.

    Attributes
    ----------
    names : tuple of tuple of str
        The distinct ``name`` lists found in the topic.
    name_index : ndarray (N,) int
        Index into ``names`` of each message's ``name`` list.
    positions, velocities, efforts : ndarray (N, n) float
        The arrays, ``n`` the longest of them; unused entries are NaN.
    position_counts, velocity_counts, effort_counts : ndarray (N,) int
        The recorded length of each array (0 for an empty ``velocity`` or ``effort``).
    stamps : ndarray (N,) int64
        Header stamps, ns.
    log_times : ndarray (N,) int64
        Bag receive (log) times, ns.
    frame_ids : tuple of str
        Header frame id of each message.
    raw : list of bytes
        The serialized messages, for copying them to an output bag.

    """

    names: Tuple[Tuple[str, ...], ...]
    name_index: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray
    position_counts: np.ndarray
    velocity_counts: np.ndarray
    effort_counts: np.ndarray
    stamps: np.ndarray
    log_times: np.ndarray
    frame_ids: Tuple[str, ...]
    raw: List[bytes]

    def __len__(self) -> int:
        """Return the number of messages."""
        return len(self.log_times)

    def message(self, i: int) -> Tuple[Tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
        """Return message ``i`` as (names, position, velocity, effort), recorded lengths."""
        return (self.names[self.name_index[i]],
                self.positions[i, :self.position_counts[i]],
                self.velocities[i, :self.velocity_counts[i]],
                self.efforts[i, :self.effort_counts[i]])


@dataclass(frozen=True)
class _JointStateLayout:
    """Where one JointState CDR layout keeps its fields (offsets into the serialized bytes)."""

    size: int
    frame_id: str
    names: Tuple[str, ...]
    arrays: Tuple[Tuple[int, int], ...]  # (offset, count) of position, velocity, effort
    frame_span: Tuple[int, int]          # frame_id characters, which may differ between rows


def _align(offset: int, size: int) -> int:
    """Align a payload offset (counted after the 4-byte encapsulation header) to ``size``."""
    return offset + (-(offset - 4)) % size


def _parse_layout(raw: bytes) -> _JointStateLayout:
    """
    Walk one little-endian CDR JointState and record its layout.

    Raises ValueError (or struct.error) for bytes that are not such a message.
    """
    if raw[:4] != CDR_LE:
        raise ValueError('not little-endian CDR')
    size = len(raw)

    def u32(offset: int) -> int:
        if offset + 4 > size:
            raise ValueError('message ends inside a length field')
        return struct.unpack_from('<I', raw, offset)[0]

    def string(offset: int) -> Tuple[str, int, int]:
        offset = _align(offset, 4)
        length = u32(offset)
        start, end = offset + 4, offset + 4 + length
        if length == 0 or end > size or raw[end - 1] != 0:
            raise ValueError('malformed string')
        return raw[start:end - 1].decode('utf-8'), start, end

    frame_id, frame_start, offset = string(12)
    count = u32(_align(offset, 4))
    offset = _align(offset, 4) + 4
    names = []
    for _ in range(count):
        name, _, offset = string(offset)
        names.append(name)
    arrays = []
    for _ in range(3):
        offset = _align(offset, 4)
        count = u32(offset)
        offset += 4
        if count:
            offset = _align(offset, 8)
        arrays.append((offset, count))
        offset += 8 * count
        if offset > size:
            raise ValueError('message ends inside an array')
    if offset != size and size - offset >= 4:
        raise ValueError('trailing bytes after the message')
    return _JointStateLayout(size, frame_id, tuple(names), tuple(arrays),
                             (frame_start, frame_start + len(frame_id.encode('utf-8'))))


def _row_matrix(raws: Sequence[bytes], size: int) -> np.ndarray:
    return np.frombuffer(b''.join(raws), dtype=np.uint8).reshape(len(raws), size)


def _decode_group(matrix: np.ndarray, layout: _JointStateLayout) -> Tuple[np.ndarray, ...]:
    """Decode rows sharing ``layout``; return (matches, stamps, arrays...) for the rows."""
    template = matrix[0]
    fixed = np.ones(layout.size, dtype=bool)
    fixed[4:12] = False  # stamp
    fixed[layout.frame_span[0]:layout.frame_span[1]] = False
    for offset, count in layout.arrays:
        fixed[offset:offset + 8 * count] = False
    if layout.size - sum(8 * c for _, c in layout.arrays) > 0:
        matches = np.all(matrix[:, fixed] == template[fixed], axis=1)
    else:
        matches = np.ones(len(matrix), dtype=bool)
    sec = np.ascontiguousarray(matrix[:, 4:8]).view('<i4')[:, 0].astype(np.int64)
    nsec = np.ascontiguousarray(matrix[:, 8:12]).view('<u4')[:, 0].astype(np.int64)
    arrays = [np.ascontiguousarray(matrix[:, off:off + 8 * count]).view('<f8')
              for off, count in layout.arrays]
    return (matches, sec * NS + nsec, *arrays)


def _deserialize_one(raw: bytes, index: int, path: Path, topic: str):
    try:
        msg = _typestore().deserialize_cdr(raw, JOINT_STATE)
    except Exception as error:
        raise BagError(f'{path}: corrupt message {index} on {topic} '
                       f'({_describe(error)})') from None
    return msg


def decode_joint_states(raws: Sequence[bytes], log_times: np.ndarray,
                        path: os.PathLike | str = '<bag>',
                        topic: str = '/cable_states') -> JointStates:
    """
    Decode serialized ``sensor_msgs/msg/JointState`` messages in bulk.

    Messages are grouped by serialized length; each group whose bytes outside the stamp, the
    frame id characters and the float arrays are identical to its first message's is read
    with numpy views, the others one by one with ``rosbags``.

    Raises
    ------
    BagError
        For a message that is not a valid CDR JointState.

    """
    path = Path(path)
    count = len(raws)
    sizes = np.fromiter((len(r) for r in raws), dtype=np.int64, count=count)
    per_row: List[Optional[tuple]] = [None] * count
    stamps = np.zeros(count, dtype=np.int64)
    name_ids: Dict[Tuple[str, ...], int] = {}
    name_index = np.zeros(count, dtype=np.int64)
    frame_ids: List[str] = [''] * count
    grouped = []  # (rows, position, velocity, effort)
    for size in np.unique(sizes):
        rows = np.flatnonzero(sizes == size)
        try:
            layout = _parse_layout(raws[rows[0]])
        except (ValueError, struct.error, UnicodeDecodeError):
            layout = None
        if layout is None:
            for row in rows:
                per_row[row] = ()
            continue
        matches, group_stamps, *arrays = _decode_group(
            _row_matrix([raws[r] for r in rows], int(size)), layout)
        good = rows[matches]
        stamps[good] = group_stamps[matches]
        name_index[good] = name_ids.setdefault(layout.names, len(name_ids))
        if np.all(matches) and layout.frame_span[0] == layout.frame_span[1]:
            for row in good:
                frame_ids[row] = layout.frame_id
        else:
            span = slice(*layout.frame_span)
            for row in good:
                frame_ids[row] = raws[row][span].decode('utf-8', 'replace')
        grouped.append((good, *(a[matches] for a in arrays)))
        for row in rows[~matches]:
            per_row[row] = ()
    for row in (r for r in range(count) if per_row[r] is not None):
        msg = _deserialize_one(raws[row], row, path, topic)
        stamps[row] = int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)
        frame_ids[row] = msg.header.frame_id
        name_index[row] = name_ids.setdefault(tuple(msg.name), len(name_ids))
        per_row[row] = (np.asarray(msg.position, dtype=float),
                        np.asarray(msg.velocity, dtype=float),
                        np.asarray(msg.effort, dtype=float))
    width = max([len(n) for n in name_ids] + [a.shape[1] for g in grouped for a in g[1:]]
                + [len(a) for r in per_row if r for a in r] + [1])
    arrays = [np.full((count, width), np.nan) for _ in range(3)]
    counts = [np.zeros(count, dtype=np.int64) for _ in range(3)]
    for rows, *group_arrays in grouped:
        for target, lengths, values in zip(arrays, counts, group_arrays):
            target[rows, :values.shape[1]] = values
            lengths[rows] = values.shape[1]
    for row, values in enumerate(per_row):
        if values:
            for target, lengths, value in zip(arrays, counts, values):
                target[row, :len(value)] = value
                lengths[row] = len(value)
    names = tuple(sorted(name_ids, key=name_ids.get))
    return JointStates(names, name_index, *arrays, *counts, stamps,
                       np.asarray(log_times, dtype=np.int64), tuple(frame_ids), list(raws))


def read_joint_states(path: os.PathLike | str, topic: str = '/cable_states') -> JointStates:
    """
    Read and decode every ``sensor_msgs/msg/JointState`` on ``topic`` of a bag.

    Raises
    ------
    BagError
        Missing path, not a bag, topic missing or of another type, truncated or corrupt
        storage or message, empty topic.

    """
    raws, times, _ = read_raw(path, topic, JOINT_STATE)
    return decode_joint_states(raws, times, path, topic)


def check_cable_names(names: Iterable[Sequence[str]], cable_names: Sequence[str],
                      path: os.PathLike | str = '<bag>') -> None:
    """
    Check that the bag's messages name the robot's cables, and no others, between them.

    ``names`` are the messages' ``name`` lists (e.g. :attr:`JointStates.names`).

    Single messages may lack cables (the estimator solves without them or drops the message),
    but a cable that no message names, or a name the robot does not have, means the robot
    file is not the bag's.

    Raises
    ------
    BagError
        Naming the cables the bag lacks and the ones the robot does not know.

    """
    expected = set(cable_names)
    found = set().union(*names)
    if found != expected:
        missing = sorted(expected - found)
        extra = sorted(found - expected)
        detail = '; '.join(part for part in (
            f'the bag lacks {", ".join(missing)}' if missing else '',
            f'the robot has no {", ".join(extra)}' if extra else '') if part)
        raise BagError(f'{path}: the cable names in the bag do not match the robot\'s '
                       f'{list(cable_names)} ({detail})')


# --------------------------------------------------------------------------------------------
# Bulk CDR serialization of fixed-layout messages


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
        body += bytearray(_align(len(body), 4) - len(body))
        encoded = text.encode('utf-8') + b'\x00'
        body += struct.pack('<I', len(encoded)) + encoded
    body += bytearray(_align(len(body), 8) - len(body))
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
    out[:, 4:8] = (stamps // NS).astype('<i4').view(np.uint8).reshape(-1, 4)
    out[:, 8:12] = (stamps % NS).astype('<u4').view(np.uint8).reshape(-1, 4)
    end = layout.value_offset + 8 * layout.value_count
    out[:, layout.value_offset:end] = np.ascontiguousarray(values).view(np.uint8)
    return out


# Field orders of the output messages (values after the header and the strings).
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'        # position xyz, orientation xyzw
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'      # linear xyz, angular xyz
WRENCH_STAMPED = 'geometry_msgs/msg/WrenchStamped'    # force xyz, torque xyz
ODOMETRY = 'nav_msgs/msg/Odometry'                    # pose 7, cov 36, twist 6, cov 36
VALUE_COUNTS = {POSE_STAMPED: 7, TWIST_STAMPED: 6, WRENCH_STAMPED: 6, ODOMETRY: 85}


# --------------------------------------------------------------------------------------------
# MCAP writing


def _u16(v: int) -> bytes:
    return struct.pack('<H', v)


def _u32(v: int) -> bytes:
    return struct.pack('<I', v)


def _u64(v: int) -> bytes:
    return struct.pack('<Q', v)


def _string(text: str) -> bytes:
    data = text.encode('utf-8')
    return _u32(len(data)) + data


def _record(opcode: int, body: bytes) -> bytes:
    return bytes([opcode]) + _u64(len(body)) + body


@dataclass
class Block:
    """
    Messages of one channel for :meth:`BagWriter.write_blocks`.

    ``rows`` (M,) orders messages across blocks (equal rows keep block order); ``log_times``
    (M,) ns; ``data`` is either an ``(M, size)`` uint8 matrix or a sequence of ``bytes``.
    """

    channel: int
    rows: np.ndarray
    log_times: np.ndarray
    data: object


class BagWriter:
    """
    Write a rosbag2 bag directory with one MCAP file, atomically.

    Use as a context manager: the bag is built in a hidden temporary directory beside ``path``
    and moved to ``path`` when the ``with`` block ends without an exception; on an exception
    (including KeyboardInterrupt) the temporary directory is removed and ``path`` is untouched.

    Raises
    ------
    BagError
        ``path`` exists and ``overwrite`` is false, or it exists and is not a bag or a file.

    """

    def __init__(self, path: os.PathLike | str, overwrite: bool = False,
                 chunk_bytes: int = _CHUNK_BYTES) -> None:
        """Check ``path`` (see :func:`check_output_path`); nothing is written before ``with``."""
        self.path = Path(path)
        self.chunk_bytes = int(chunk_bytes)
        check_output_path(self.path, overwrite)
        self.overwrite = overwrite
        self._tmp = self.path.parent / f'.{self.path.name}.partial-{os.getpid()}'
        self._file = None
        self._schemas: Dict[str, Tuple[int, str, str]] = {}
        self._channels: List[Tuple[int, int, str, str, str]] = []
        self._counts: Dict[int, int] = {}
        self._chunk_indexes: List[bytes] = []
        self._start = 2 ** 63 - 1
        self._end = 0
        self._data_crc = 0

    # context management ---------------------------------------------------------------------

    def __enter__(self) -> 'BagWriter':
        """Create the temporary directory and start the MCAP file."""
        if self._tmp.exists():
            shutil.rmtree(self._tmp)
        self._tmp.mkdir(parents=False)
        self.storage_name = f'{self.path.name}_0.mcap'
        self._file = open(self._tmp / self.storage_name, 'wb')
        self._write(MCAP_MAGIC)
        self._write(_record(0x01, _string('ros2') + _string('cdpr_dq')))
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        """Finish and move the bag into place, or remove it after an exception."""
        try:
            if exc_type is None:
                self._finish()
                _replace(self._tmp, self.path)
        finally:
            if self._file is not None and not self._file.closed:
                self._file.close()
            if self._tmp.exists():
                shutil.rmtree(self._tmp, ignore_errors=True)

    # topics --------------------------------------------------------------------------------

    def add_topic(self, topic: str, msgtype: str, msgdef: Optional[str] = None,
                  encoding: str = 'ros2msg') -> int:
        """
        Register a topic; return its channel id.

        The message definition comes from the Jazzy typestore unless ``msgdef`` is given
        (e.g. the one stored in an input bag).
        """
        if msgtype not in self._schemas:
            if msgdef is None:
                msgdef, _ = _typestore().generate_msgdef(msgtype, ros_version=2)
                encoding = 'ros2msg'
            schema_id = len(self._schemas) + 1
            self._schemas[msgtype] = (schema_id, encoding, msgdef)
            self._write(self._schema_record(msgtype))
        channel_id = len(self._channels) + 1
        self._channels.append((channel_id, self._schemas[msgtype][0], topic, msgtype, '[]'))
        self._counts[channel_id] = 0
        self._write(self._channel_record(self._channels[-1]))
        return channel_id

    def _schema_record(self, msgtype: str) -> bytes:
        schema_id, encoding, msgdef = self._schemas[msgtype]
        data = msgdef.encode('utf-8')
        return _record(0x03, _u16(schema_id) + _string(msgtype) + _string(encoding)
                       + _u32(len(data)) + data)

    @staticmethod
    def _channel_record(channel: Tuple[int, int, str, str, str]) -> bytes:
        channel_id, schema_id, topic, _, qos = channel
        metadata = _string('offered_qos_profiles') + _string(qos)
        return _record(0x04, _u16(channel_id) + _u16(schema_id) + _string(topic) + _string('cdr')
                       + _u32(len(metadata)) + metadata)

    # messages ------------------------------------------------------------------------------

    def write_blocks(self, blocks: Sequence[Block]) -> None:
        """Write the messages of ``blocks`` (one per channel) merged by row, in chunks."""
        blocks = [b for b in blocks if len(b.rows)]
        if not blocks:
            return
        rows = np.concatenate([b.rows for b in blocks])
        rank = np.concatenate([np.full(len(b.rows), i) for i, b in enumerate(blocks)])
        order = np.lexsort((rank, rows))
        sizes = np.concatenate([_sizes(b.data, len(b.rows)) for b in blocks]) + 31
        ends = np.cumsum(sizes[order])
        sorted_rows = rows[order]
        start = 0
        while start < len(order):
            base = ends[start - 1] if start else 0
            stop = int(np.searchsorted(ends, base + self.chunk_bytes, side='right'))
            stop = max(stop, start + 1)
            # End chunks between rows, so that a row's records share one chunk.
            stop = int(np.searchsorted(sorted_rows, sorted_rows[stop - 1], side='right'))
            self._write_chunk(blocks, order[start:stop], sizes, rank)
            start = stop

    def _write_chunk(self, blocks: Sequence[Block], order: np.ndarray, sizes: np.ndarray,
                     rank: np.ndarray) -> None:
        firsts = np.cumsum([0] + [len(b.rows) for b in blocks])
        offsets = np.zeros(len(order), dtype=np.int64)
        offsets[1:] = np.cumsum(sizes[order])[:-1]
        ranks = rank[order]
        index_records, times_all, parts = [], [], []
        for i, block in enumerate(blocks):
            picked = order[ranks == i]
            if not len(picked):
                continue
            local = picked - firsts[i]
            dest = offsets[ranks == i]
            times = np.asarray(block.log_times, dtype=np.int64)[local]
            times_all.append(times)
            parts.append((np.asarray(block.rows)[local], dest,
                          _message_records(block, local, times)))
            pairs = np.empty((len(local), 2), dtype='<u8')
            pairs[:, 0] = times
            pairs[:, 1] = dest
            entries = pairs.tobytes()
            index_records.append((block.channel, _record(
                0x07, _u16(block.channel) + _u32(len(entries)) + entries)))
            self._counts[block.channel] += len(local)
        size = int(offsets[-1] + sizes[order[-1]])
        if _regular(parts):
            # Every row has one record of every block: the chunk is the rows side by side.
            buffer = np.hstack([records for _, _, records in parts]).ravel()
        else:
            buffer = np.zeros(size, dtype=np.uint8)
            for _, dest, records in parts:
                _scatter(buffer, dest, records)
        times = np.concatenate(times_all)
        first, last = int(times.min()), int(times.max())
        self._start, self._end = min(self._start, first), max(self._end, last)
        data = memoryview(buffer)
        chunk_start = self._file.tell()
        body = (_u64(first) + _u64(last) + _u64(len(data)) + _u32(zlib.crc32(data))
                + _string('') + _u64(len(data)))
        self._write(bytes([0x06]) + _u64(len(body) + len(data)) + body)
        self._write(data)
        chunk_end = self._file.tell()
        index_offsets = b''
        for channel, record in index_records:
            index_offsets += _u16(channel) + _u64(self._file.tell())
            self._write(record)
        index_length = self._file.tell() - chunk_end
        self._chunk_indexes.append(
            _u64(first) + _u64(last) + _u64(chunk_start) + _u64(chunk_end - chunk_start)
            + _u32(len(index_offsets)) + index_offsets + _u64(index_length) + _string('')
            + _u64(len(data)) + _u64(len(data)))

    def _write(self, data: bytes) -> None:
        self._file.write(data)
        self._data_crc = zlib.crc32(data, self._data_crc)

    # summary -------------------------------------------------------------------------------

    def _finish(self) -> None:
        metadata = self._metadata()
        rosbag2 = _string('serialized_metadata') + _string(yaml.safe_dump(
            metadata['rosbag2_bagfile_information'], sort_keys=False))
        metadata_start = self._file.tell()
        self._write(_record(0x0C, _string('rosbag2') + _u32(len(rosbag2)) + rosbag2))
        metadata_end = self._file.tell()
        self._file.write(_record(0x0F, _u32(self._data_crc)))
        groups = []
        summary_start = self._file.tell()
        for opcode, records in (
                (0x03, [self._schema_record(t) for t in self._schemas]),
                (0x04, [self._channel_record(c) for c in self._channels]),
                (0x08, [_record(0x08, c) for c in self._chunk_indexes]),
                (0x0D, [_record(0x0D, _u64(metadata_start) + _u64(metadata_end - metadata_start)
                                + _string('rosbag2'))]),
                (0x0B, [self._statistics()])):
            if records:
                start = self._file.tell()
                self._file.write(b''.join(records))
                groups.append(_record(0x0E, bytes([opcode]) + _u64(start)
                                      + _u64(self._file.tell() - start)))
        offset_start = self._file.tell()
        self._file.write(b''.join(groups))
        self._file.write(_record(0x02, _u64(summary_start) + _u64(offset_start) + _u32(0)))
        self._file.write(MCAP_MAGIC)
        self._file.close()
        text = yaml.safe_dump(metadata, sort_keys=False)
        (self._tmp / 'metadata.yaml').write_text(text, encoding='utf-8')

    def _statistics(self) -> bytes:
        total = sum(self._counts.values())
        start, end = (self._start, self._end) if total else (0, 0)
        counts = b''.join(_u16(c) + _u64(n) for c, n in sorted(self._counts.items()))
        return _record(0x0B, _u64(total) + _u16(len(self._schemas)) + _u32(len(self._channels))
                       + _u32(0) + _u32(1) + _u32(len(self._chunk_indexes)) + _u64(start)
                       + _u64(end) + _u32(len(counts)) + counts)

    def _metadata(self) -> dict:
        total = sum(self._counts.values())
        start = self._start if total else 0
        duration = self._end - self._start if total else 0
        return {'rosbag2_bagfile_information': {
            'version': 9,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': int(duration)},
            'starting_time': {'nanoseconds_since_epoch': int(start)},
            'message_count': int(total),
            'topics_with_message_count': [
                {'topic_metadata': {'name': topic, 'type': msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': [],
                                    'type_description_hash': _typehash(msgtype)},
                 'message_count': int(self._counts[channel_id])}
                for channel_id, _, topic, msgtype, _ in self._channels],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.storage_name],
            'files': [{'path': self.storage_name,
                       'starting_time': {'nanoseconds_since_epoch': int(start)},
                       'duration': {'nanoseconds': int(duration)},
                       'message_count': int(total)}],
            'custom_data': {'writer': 'cdpr_dq'},
            'ros_distro': 'jazzy',
        }}


def _typehash(msgtype: str) -> str:
    try:
        return _typestore().hash_rihs01(msgtype)
    except Exception:  # a type copied from an input bag that the typestore does not know
        return ''


def block_data(raws: Sequence[bytes]) -> object:
    """Return serialized messages as a matrix when they all have one size, else as they are."""
    sizes = {len(r) for r in raws}
    if len(sizes) == 1:
        return _row_matrix(raws, sizes.pop())
    return raws


def _sizes(data: object, count: int) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return np.full(count, data.shape[1], dtype=np.int64)
    return np.fromiter((len(d) for d in data), dtype=np.int64, count=count)


def _message_records(block: Block, local: np.ndarray, times: np.ndarray):
    """Return the MCAP message records (opcode, length, header, data) of ``local`` rows."""
    count = len(local)
    if isinstance(block.data, np.ndarray):
        payload = block.data[local]
        size = payload.shape[1]
        head = np.zeros((count, 31), dtype=np.uint8)
        head[:, 0] = 0x05
        head[:, 1:9] = np.full(count, 22 + size, dtype='<u8').view(np.uint8).reshape(-1, 8)
        head[:, 9:11] = np.full(count, block.channel, dtype='<u2').view(np.uint8).reshape(-1, 2)
        stamps = times.astype('<u8').view(np.uint8).reshape(-1, 8)
        head[:, 15:23] = stamps
        head[:, 23:31] = stamps
        return np.hstack([head, payload])
    return [_record(0x05, _u16(block.channel) + _u32(0) + _u64(int(t)) + _u64(int(t))
                    + bytes(block.data[i])) for i, t in zip(local, times)]


def _regular(parts: list) -> bool:
    """Return whether every part is a matrix over the same strictly increasing rows."""
    rows = parts[0][0]
    return (all(isinstance(records, np.ndarray) for _, _, records in parts)
            and bool(np.all(np.diff(rows) > 0))
            and all(len(r) == len(rows) and np.array_equal(r, rows) for r, _, _ in parts))


def _scatter(buffer: np.ndarray, dest: np.ndarray, records) -> None:
    """Copy records (matrix rows or a list of bytes) to ``buffer`` at byte offsets ``dest``."""
    if isinstance(records, np.ndarray):
        size = records.shape[1]
        if len(dest) > 1 and np.all(np.diff(dest) == size):
            buffer[dest[0]:dest[0] + size * len(dest)] = records.ravel()
        else:
            buffer[(dest[:, None] + np.arange(size)).ravel()] = records.ravel()
        return
    view = memoryview(buffer)
    for offset, record in zip(dest, records):
        view[offset:offset + len(record)] = record


def check_output_path(path: Path, overwrite: bool) -> None:
    """
    Refuse an existing output unless ``overwrite``, and refuse to replace a non-bag directory.

    Raises
    ------
    BagError
        Naming the path and why it cannot be written.

    """
    if not path.parent.is_dir():
        raise BagError(f'{path}: parent directory {path.parent} does not exist')
    if os.path.lexists(path):
        if not overwrite:
            raise BagError(f'{path}: output exists (use --overwrite to replace it)')
        if path.is_dir() and not (path / 'metadata.yaml').is_file():
            raise BagError(f'{path}: exists and is a directory that is not a bag; '
                           'refusing to replace it')


def _replace(source: Path, target: Path) -> None:
    """Move ``source`` to ``target``, replacing an existing bag or file only at the last step."""
    if os.path.lexists(target):
        trash = target.parent / f'.{target.name}.old-{os.getpid()}'
        os.replace(target, trash)
        os.replace(source, target)
        if trash.is_dir() and not trash.is_symlink():
            shutil.rmtree(trash, ignore_errors=True)
        else:
            trash.unlink()
    else:
        os.replace(source, target)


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
    arrays = [np.asarray(a, dtype='<f8').reshape(len(stamps), -1) if a is not None
              else np.zeros((len(stamps), 0)) for a in (positions, velocities, efforts)]
    store = _typestore()
    msgtypes = store.types
    template = msgtypes[JOINT_STATE](
        header=msgtypes['std_msgs/msg/Header'](
            stamp=msgtypes['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=frame_id),
        name=list(names), position=np.zeros(arrays[0].shape[1]),
        velocity=np.zeros(arrays[1].shape[1]), effort=np.zeros(arrays[2].shape[1]))
    raw = bytes(store.serialize_cdr(template, JOINT_STATE))
    layout = _parse_layout(raw)
    out = np.tile(np.frombuffer(raw, dtype=np.uint8), (len(stamps), 1))
    out[:, 4:8] = (stamps // NS).astype('<i4').view(np.uint8).reshape(-1, 4)
    out[:, 8:12] = (stamps % NS).astype('<u4').view(np.uint8).reshape(-1, 4)
    for (offset, count), values in zip(layout.arrays, arrays):
        if count:
            out[:, offset:offset + 8 * count] = np.ascontiguousarray(values).view(np.uint8)
    return out
