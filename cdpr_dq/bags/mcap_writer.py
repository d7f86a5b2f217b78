"""
Writing rosbag2 bags with MCAP storage, atomically, from matrices of serialized messages.

:class:`BagWriter` builds a rosbag2 directory (``metadata.yaml`` and one ``.mcap``) in a
hidden temporary directory beside its target and renames it into place only when complete
(:mod:`cdpr_dq.staging`), so an interrupted or failed write (a signal, a full disk, another
run that wrote the target first) leaves nothing behind.  Messages come in :class:`Block` s, one
per topic, merged by row into CRC-checked chunks with their message indexes, schemas, channels,
statistics and summary offsets, so that ``rosbags``, the ``mcap`` library and ``ros2 bag`` read
the bag.  Rows that carry one message of every block are laid side by side in one copy.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from cdpr_dq import qos
from cdpr_dq import staging
from cdpr_dq.bags.reader import BagError, MCAP_MAGIC
from cdpr_dq.bags.cdr import row_matrix, typestore

CHUNK_BYTES = 1 << 21
"""Uncompressed size a chunk grows to before the next one starts."""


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
    (including KeyboardInterrupt and a failed write) the temporary directory is removed and
    ``path`` is untouched.

    Raises
    ------
    BagError
        ``path`` exists and ``overwrite`` is false (checked at construction and again, without
        a race, when the bag is moved into place), or it exists and is not a bag or a file;
        or writing failed (an OSError such as a full disk, named with the path).

    """

    def __init__(self, path: os.PathLike | str, overwrite: bool = False,
                 chunk_bytes: int = CHUNK_BYTES) -> None:
        """Check ``path`` (see :func:`check_output_path`); nothing is written before ``with``."""
        self.path = Path(path)
        self.chunk_bytes = int(chunk_bytes)
        check_output_path(self.path, overwrite)
        self.overwrite = overwrite
        self._tmp: Optional[Path] = None
        self._file = None
        self._schemas: Dict[str, Tuple[int, str, str]] = {}
        self._channels: List[Tuple[int, int, str, str, list]] = []
        self._counts: Dict[int, int] = {}
        self._chunk_indexes: List[bytes] = []
        self._start = 2 ** 63 - 1
        self._end = 0
        self._data_crc = 0

    # context management ---------------------------------------------------------------------

    def __enter__(self) -> 'BagWriter':
        """Create the temporary directory and start the MCAP file."""
        self.storage_name = f'{self.path.name}_0.mcap'
        try:
            self._tmp = staging.create(self.path)
            self._file = open(self._tmp / self.storage_name, 'wb')
            self._write(MCAP_MAGIC)
            self._write(_record(0x01, _string('ros2') + _string('cdpr_dq')))
        except BaseException as error:
            self._discard()
            raise self._described(error)
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        """Finish and move the bag into place, or remove it after an exception."""
        try:
            if exc_type is None:
                self._finish()
                staging.place(self._tmp, self.path, self.overwrite)
        except BaseException as error:
            raise self._described(error)
        finally:
            self._discard()

    def _discard(self) -> None:
        """Close the MCAP file, ignoring what a failed write makes it raise, and remove it."""
        if self._file is not None and not self._file.closed:
            try:
                self._file.close()
            except OSError:
                pass  # flushing what a full disk refused fails again; the file goes anyway
        if self._tmp is not None:
            staging.discard(self._tmp)

    def _described(self, error: BaseException) -> BaseException:
        """Return a BagError naming the path for an OSError of the writer, else ``error``."""
        if isinstance(error, staging.OutputExistsError):
            return BagError(f'{error}; use --overwrite to replace it')
        if isinstance(error, OSError):
            return BagError(f'{self.path}: cannot write the bag: {error.strerror or error}')
        return error

    # topics --------------------------------------------------------------------------------

    def add_topic(self, topic: str, msgtype: str, msgdef: Optional[str] = None,
                  encoding: str = 'ros2msg', offers: Optional[Sequence[dict]] = None) -> int:
        """
        Register a topic; return its channel id.

        The message definition comes from the Jazzy typestore unless ``msgdef`` is given
        (e.g. the one stored in an input bag). ``offers`` are the recorded QoS offers of its
        publishers (:mod:`cdpr_dq.qos`); by default those of the package's publisher of the
        topic, as ``ros2 bag record`` would record them, or none for other topics. A failed
        write raises BagError.
        """
        offers = qos.topic_offers(topic) if offers is None else list(offers)
        try:
            return self._add_topic(topic, msgtype, msgdef, encoding, offers)
        except OSError as error:
            raise self._described(error) from error

    def _add_topic(self, topic: str, msgtype: str, msgdef: Optional[str], encoding: str,
                   offers: list) -> int:
        if msgtype not in self._schemas:
            if msgdef is None:
                msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
                encoding = 'ros2msg'
            schema_id = len(self._schemas) + 1
            self._schemas[msgtype] = (schema_id, encoding, msgdef)
            self._write(self._schema_record(msgtype))
        channel_id = len(self._channels) + 1
        self._channels.append((channel_id, self._schemas[msgtype][0], topic, msgtype, offers))
        self._counts[channel_id] = 0
        self._write(self._channel_record(self._channels[-1]))
        return channel_id

    def _schema_record(self, msgtype: str) -> bytes:
        schema_id, encoding, msgdef = self._schemas[msgtype]
        data = msgdef.encode('utf-8')
        return _record(0x03, _u16(schema_id) + _string(msgtype) + _string(encoding)
                       + _u32(len(data)) + data)

    @staticmethod
    def _channel_record(channel: Tuple[int, int, str, str, list]) -> bytes:
        channel_id, schema_id, topic, _, offers = channel
        metadata = _string('offered_qos_profiles') + _string(qos.offers_yaml(offers))
        return _record(0x04, _u16(channel_id) + _u16(schema_id) + _string(topic) + _string('cdr')
                       + _u32(len(metadata)) + metadata)

    # messages ------------------------------------------------------------------------------

    def write_blocks(self, blocks: Sequence[Block]) -> None:
        """Write the messages of ``blocks`` (one per channel) merged by row, in chunks."""
        try:
            self._write_blocks(blocks)
        except OSError as error:
            raise self._described(error) from error

    def _write_blocks(self, blocks: Sequence[Block]) -> None:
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
                                    'offered_qos_profiles': offers,
                                    'type_description_hash': _typehash(msgtype)},
                 'message_count': int(self._counts[channel_id])}
                for channel_id, _, topic, msgtype, offers in self._channels],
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
        return typestore().hash_rihs01(msgtype)
    except Exception:  # a type copied from an input bag that the typestore does not know
        return ''


def block_data(raws: Sequence[bytes]) -> object:
    """Return serialized messages as a matrix when they all have one size, else as they are."""
    sizes = {len(r) for r in raws}
    if len(sizes) == 1:
        return row_matrix(raws, sizes.pop())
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
