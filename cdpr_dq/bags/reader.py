"""
Reading rosbag2 bags without rosbag2: opening, checking, JointState topics in bulk.

Input bags are rosbag2 directories (``metadata.yaml`` plus MCAP or SQLite3 storage) or bare
``.mcap`` files, opened with ``rosbags``.  Indexed MCAP topics are read through their chunk
and message indexes (:func:`read_indexed_mcap`, :func:`iter_raw`); JointState messages are
decoded in bulk (:func:`decode_joint_states`): messages sharing one CDR layout are stacked
into one ``uint8`` matrix and their stamps and arrays read as numpy columns
(:mod:`cdpr_dq.bags.cdr`), any other message is deserialized by ``rosbags``.  Writing is
:mod:`cdpr_dq.bags.mcap_writer`.

Every failure that is the input's fault raises :class:`BagError` with a one-line message naming
the path and what is wrong with it.
"""

from __future__ import annotations

import os
import struct
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from cdpr_dq.bags.cdr import (JOINT_STATE, NS, decode_joint_state_rows, joint_state_layout,
                              row_matrix, typestore)

MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagError(ValueError):
    """A bag that cannot be used, with a one-line message naming the path and the problem."""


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


def _deserialize_one(raw: bytes, index: int, path: Path, topic: str):
    try:
        msg = typestore().deserialize_cdr(raw, JOINT_STATE)
    except Exception as error:
        raise BagError(f'{path}: corrupt message {index} on {topic} '
                       f'({_describe(error)})') from None
    return msg


LAYOUTS_PER_SIZE = 16
"""Layouts read in bulk per serialized size; messages of further layouts go one by one (each
layout costs a pass over the messages of its size still left)."""


def _layout_groups(raws: Sequence[bytes], sizes: np.ndarray):
    """
    Yield the messages by layout: (rows, layout, matches, stamps, arrays).

    Within each serialized size, the first message not yet decoded gives a layout and
    :func:`decode_joint_state_rows` reads every message left of that size with it
    (``matches`` tells which); the rest go round again, up to LAYOUTS_PER_SIZE layouts. Rows
    left then, or whose walk fails, come with ``layout`` None, for rosbags to decode or refuse.
    """
    for size in np.unique(sizes):
        rows = np.flatnonzero(sizes == size)
        for _ in range(LAYOUTS_PER_SIZE):
            if not rows.size:
                break
            try:
                layout = joint_state_layout(raws[rows[0]])
            except (ValueError, struct.error, UnicodeDecodeError):
                yield rows[:1], None, None, None, None
                rows = rows[1:]
                continue
            matches, stamps, *arrays = decode_joint_state_rows(
                row_matrix([raws[r] for r in rows], int(size)), layout)
            yield rows, layout, matches, stamps, arrays
            rows = rows[~matches]
        if rows.size:
            yield rows, None, None, None, None


def decode_joint_states(raws: Sequence[bytes], log_times: np.ndarray,
                        path: os.PathLike | str = '<bag>',
                        topic: str = '/cable_states') -> JointStates:
    """
    Decode serialized ``sensor_msgs/msg/JointState`` messages in bulk.

    Messages are grouped by serialized length and, within a length, by layout (names and
    array lengths, :func:`cdpr_dq.bags.cdr.joint_state_layout`); each group is read with
    numpy views. Messages whose layout cannot be walked (big-endian CDR, say) go one by one
    through ``rosbags``.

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
    for rows, layout, matches, group_stamps, arrays in _layout_groups(raws, sizes):
        if layout is None:
            for row in rows:
                per_row[row] = ()
            continue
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

# --------------------------------------------------------------------------------------------
