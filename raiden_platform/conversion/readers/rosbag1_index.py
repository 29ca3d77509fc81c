"""The index of a ROS1 bag (format 2.0): messages per topic without reading a message.

The format (http://wiki.ros.org/Bags/Format/2.0): `#ROSBAG V2.0\\n`, then records, each
`<header_len u32><header><data_len u32><data>` (little endian); a header is a run of
`<field_len u32><name>=<value>` fields, and its `op` field (1 byte) says what the record is.

- 0x03 bag header, first, padded to 4 KiB: `index_pos` (u64, where the index starts),
  `conn_count` and `chunk_count` (u32). The recorder writes `index_pos` 0 and sets it when it
  closes the bag, so a bag whose recorder never closed it is unindexed.
- 0x05 chunk: `compression` (none, bz2, lz4) and `size` (u32, uncompressed); its data holds
  the connection (0x07) and message data (0x02) records. After each chunk, one 0x04 index
  data record per connection in it: `ver` 1, `conn` and `count` (u32); data `count` x
  (time u64, offset u32).
- At `index_pos`: a 0x07 connection record per connection (`conn` u32, `topic`) and a 0x06
  chunk info record per chunk: `ver` 1, `chunk_pos` (u64), `start_time`, `end_time` (u64),
  `count` (u32); data `count` x (conn u32, messages u32).

`read_bag_index` reads only the bag header and the index at the end (the chunk info records
give the counts); `chunk_problems` also walks every chunk's and index data record's header
(seeking past their data) and compares the two accounts of each chunk. Neither decompresses a
chunk, so damage inside a chunk's compressed data shows only when it is played back.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from raiden_platform.errors import EpisodeDataError

MAGIC = b"#ROSBAG V2.0\n"
OP_BAG_HEADER = 0x03
OP_INDEX_DATA = 0x04
OP_CHUNK = 0x05
OP_CHUNK_INFO = 0x06
OP_CONNECTION = 0x07
_COMPRESSIONS = (b"none", b"bz2", b"lz4")
_MAX_HEADER = 1 << 20  # a record header is field names and small values; more is damage
_INDEX_ENTRY = 12  # an index data entry: time (u64) and offset (u32)
_CHUNK_INFO_ENTRY = 8  # a chunk info entry: conn (u32) and message count (u32)


class BagFormatError(ValueError):
    """The bytes at some position are not what format 2.0 puts there."""


@dataclass(frozen=True, slots=True)
class _Record:
    pos: int
    fields: dict[str, bytes]
    data_pos: int
    data_len: int

    @property
    def end(self) -> int:
        return self.data_pos + self.data_len

    @property
    def op(self) -> int:
        return self.uint("op", 1)

    def uint(self, name: str, size: int) -> int:
        value = self.fields.get(name)
        if value is None:
            raise BagFormatError(f"the record at byte {self.pos} has no {name!r} field")
        if len(value) != size:
            raise BagFormatError(
                f"the record at byte {self.pos}: {name!r} has {len(value)} bytes, not {size}"
            )
        return int.from_bytes(value, "little")


class _Records:
    """Record headers read from an open bag, each at a given position; data on request."""

    def __init__(self, file: BinaryIO, size: int) -> None:
        self._file, self.size = file, size

    def read(self, pos: int, n: int, what: str) -> bytes:
        if pos + n > self.size:
            raise BagFormatError(
                f"{what} at byte {pos} runs past the end of the file ({self.size} bytes)"
            )
        self._file.seek(pos)
        data = self._file.read(n)
        if len(data) != n:
            raise BagFormatError(f"{what} at byte {pos}: read {len(data)} of {n} bytes")
        return data

    def at(self, pos: int) -> _Record:
        (header_len,) = struct.unpack("<I", self.read(pos, 4, "a record"))
        if header_len > _MAX_HEADER:
            raise BagFormatError(f"the record at byte {pos} claims a {header_len}-byte header")
        header = self.read(pos + 4, header_len, "a record header")
        fields: dict[str, bytes] = {}
        i = 0
        while i < header_len:
            if i + 4 > header_len:
                raise BagFormatError(f"the record header at byte {pos} ends inside a field")
            (field_len,) = struct.unpack_from("<I", header, i)
            field = header[i + 4 : i + 4 + field_len]
            name, equals, value = field.partition(b"=")
            if len(field) != field_len or not equals:
                raise BagFormatError(f"the record header at byte {pos} has a malformed field")
            fields[name.decode("ascii", "replace")] = value
            i += 4 + field_len
        data_pos = pos + 4 + header_len + 4
        (data_len,) = struct.unpack("<I", self.read(data_pos - 4, 4, "a record's data length"))
        record = _Record(pos, fields, data_pos, data_len)
        if "op" not in fields:
            raise BagFormatError(f"the record at byte {pos} has no op")
        if record.end > self.size:
            raise BagFormatError(
                f"the record at byte {pos} (op 0x{record.op:02x}) runs past the end of the"
                f" file ({self.size} bytes)"
            )
        return record

    def data(self, record: _Record) -> bytes:
        return self.read(record.data_pos, record.data_len, "record data")


@dataclass(frozen=True, slots=True)
class ChunkInfo:
    """One chunk info record: where the chunk is and how many messages of each connection."""

    chunk_pos: int
    counts: dict[int, int]  # conn id -> messages in the chunk


@dataclass(frozen=True, slots=True)
class BagIndex:
    first_record_pos: int  # just after the bag header record: where the first chunk is
    index_pos: int
    connections: dict[int, str]  # conn id -> topic
    chunks: tuple[ChunkInfo, ...]

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic (0 for a connection without messages)."""
        counts: Counter[str] = Counter(dict.fromkeys(self.connections.values(), 0))
        for chunk in self.chunks:
            for conn, n in chunk.counts.items():
                counts[self.connections[conn]] += n
        return dict(counts)


def _error(path: Path, message: str) -> EpisodeDataError:
    return EpisodeDataError(f"{path}: {message}", path=str(path))


def _chunk_info(records: _Records, record: _Record) -> ChunkInfo:
    if (version := record.uint("ver", 4)) != 1:
        raise BagFormatError(f"the chunk info at byte {record.pos} is version {version}, not 1")
    n = record.uint("count", 4)
    data = records.data(record)
    if len(data) != n * _CHUNK_INFO_ENTRY:
        raise BagFormatError(
            f"the chunk info at byte {record.pos} lists {n} connections in {len(data)} bytes"
        )
    counts: Counter[int] = Counter()
    for conn, messages in struct.iter_unpack("<II", data):
        counts[conn] += messages
    return ChunkInfo(record.uint("chunk_pos", 8), dict(counts))


def _read_index(records: _Records) -> BagIndex:
    if records.size < len(MAGIC):
        raise BagFormatError(f"{records.size} bytes, too short for a bag")
    if records.read(0, len(MAGIC), "the version line") != MAGIC:
        raise BagFormatError("not a ROS bag version 2.0 (no '#ROSBAG V2.0' line)")
    header = records.at(len(MAGIC))
    if header.op != OP_BAG_HEADER:
        raise BagFormatError(f"the first record is op 0x{header.op:02x}, not a bag header")
    index_pos = header.uint("index_pos", 8)
    conn_count, chunk_count = header.uint("conn_count", 4), header.uint("chunk_count", 4)
    if index_pos == 0:
        raise BagFormatError("unindexed (index_pos is 0: the recorder did not close the bag)")
    if not header.end <= index_pos < records.size:
        raise BagFormatError(
            f"the index is said to start at byte {index_pos}, outside the file's"
            f" {records.size} bytes (truncated?)"
        )
    connections: dict[int, str] = {}
    chunks: list[ChunkInfo] = []
    pos = index_pos
    while pos < records.size:
        record = records.at(pos)
        if record.op == OP_CONNECTION:
            topic = record.fields.get("topic")
            if topic is None:
                raise BagFormatError(f"the connection record at byte {pos} has no topic")
            connections[record.uint("conn", 4)] = topic.decode("utf-8", "replace")
        elif record.op == OP_CHUNK_INFO:
            chunks.append(_chunk_info(records, record))
        else:
            raise BagFormatError(f"a record of op 0x{record.op:02x} in the index at byte {pos}")
        pos = record.end
    if len(connections) != conn_count or len(chunks) != chunk_count:
        raise BagFormatError(
            f"the index holds {len(connections)} of {conn_count} connections and"
            f" {len(chunks)} of {chunk_count} chunks"
        )
    for chunk in chunks:
        if not header.end <= chunk.chunk_pos < index_pos:
            raise BagFormatError(f"a chunk is said to be at byte {chunk.chunk_pos}, off the data")
        if unknown := set(chunk.counts) - set(connections):
            raise BagFormatError(
                f"the chunk at byte {chunk.chunk_pos} counts unknown connections {sorted(unknown)}"
            )
    ordered = tuple(sorted(chunks, key=lambda c: c.chunk_pos))
    return BagIndex(header.end, index_pos, connections, ordered)


def read_bag_index(path: Path) -> BagIndex:
    """The connections and chunk infos of the bag at `path`; EpisodeDataError naming it when
    the bag is unindexed, truncated or its index unreadable."""
    try:
        with path.open("rb") as file:
            return _read_index(_Records(file, path.stat().st_size))
    except FileNotFoundError as exc:
        raise _error(path, "no such file") from exc
    except OSError as exc:
        raise _error(path, f"unreadable ({exc.strerror or exc})") from exc
    except BagFormatError as exc:
        raise _error(path, f"not a readable ROS1 bag: {exc}") from exc


def _check_chunks(records: _Records, index: BagIndex, problems: list[str]) -> None:
    pos = index.first_record_pos
    for number, chunk in enumerate(index.chunks, 1):
        where = f"chunk {number} of {len(index.chunks)} (byte {chunk.chunk_pos})"
        if chunk.chunk_pos != pos:
            problems.append(f"{where}: the records before it end at byte {pos}")
            pos = chunk.chunk_pos
        record = records.at(pos)
        if record.op != OP_CHUNK:
            raise BagFormatError(f"{where} is a record of op 0x{record.op:02x}, not a chunk")
        compression = record.fields.get("compression")
        if compression not in _COMPRESSIONS:
            problems.append(f"{where}: unknown compression {compression!r}")
        record.uint("size", 4)
        end = index.chunks[number].chunk_pos if number < len(index.chunks) else index.index_pos
        pos = record.end
        indexed: Counter[int] = Counter()
        while pos < end:
            entry = records.at(pos)
            if entry.op != OP_INDEX_DATA:
                raise BagFormatError(f"{where} is followed by op 0x{entry.op:02x} at byte {pos}")
            count = entry.uint("count", 4)
            if entry.uint("ver", 4) != 1 or entry.data_len != count * _INDEX_ENTRY:
                problems.append(f"{where}: a malformed index data record at byte {pos}")
            indexed[entry.uint("conn", 4)] += count
            pos = entry.end
        if pos != end:
            problems.append(f"{where}: its records run to byte {pos}, past the next at {end}")
        if dict(indexed) != chunk.counts:
            topics = index.connections
            differ = sorted(set(indexed) | set(chunk.counts))
            problems.append(f"{where}: messages in its index data records differ from the"
                            " bag's index: " + ", ".join(
                f"{topics.get(c, f'connection {c}')} {indexed[c]}, not {chunk.counts.get(c, 0)}"
                for c in differ if indexed[c] != chunk.counts.get(c, 0)))  # fmt: skip


def chunk_problems(path: Path, index: BagIndex) -> list[str]:
    """What is wrong with the chunks `index` lists: every chunk record and the index data
    records after it, read header by header, must be where the index says, contiguous up
    to the index, and count the messages the index does. Empty when nothing is."""
    problems: list[str] = []
    try:
        with path.open("rb") as file:
            _check_chunks(_Records(file, path.stat().st_size), index, problems)
    except OSError as exc:
        problems.append(f"unreadable ({exc.strerror or exc})")
    except BagFormatError as exc:
        problems.append(str(exc))
    return problems
