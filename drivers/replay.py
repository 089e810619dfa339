"""Replay: any number of MCAP recordings as one ``Source``, merged by ``log_time``.

A complete file is read through its index. A file without a footer (a recorder that was killed) is
streamed record by record: every complete chunk is recovered and the reader says how much it skipped.
With ``follow_s`` > 0, a footer-less file is taken to be still growing (a recorder or simulator writing it):
the reader waits for each chunk, and ends at the footer or once the file has not grown for ``follow_s`` seconds.
"""

from __future__ import annotations

import copy
import heapq
import logging
import os
import struct
import time
from collections.abc import Callable, Container, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, BinaryIO, TypeGuard, cast

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from mcap.summary import Summary

from drivers.record import EXTRINSICS_METADATA, ROBOTS_METADATA
from drivers.ros2_schemas import POSE_STAMPED, RAW_PACKET, VELODYNE_PACKET, decode_dynamic, decode_raw
from drivers.source import RawMessage, RobotInfo, Role
from drivers.topics import GROUND_TRUTH, robot_topic, split_topic
from protocol.errors import RecordingError, WaterlineError
from protocol.geometry import Extrinsic

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
RAW_SCHEMAS = frozenset({RAW_PACKET, VELODYNE_PACKET})


@dataclass(frozen=True, slots=True)
class GroundTruthPose:
    """A ground-truth pose from ``/<robot>/ground_truth``: time (ns), position, quaternion (x, y, z, w)."""

    t_ns: int
    xyz: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


TruthSink = Callable[[str, GroundTruthPose], None]


@dataclass(slots=True)
class FileReport:
    """What reading one file found: complete or recovered, and how much was skipped."""

    path: Path
    complete: bool = True
    messages: int = 0
    skipped_bytes: int = 0
    error: str = ""


@dataclass(frozen=True, slots=True)
class _Item:
    schema: str
    schema_text: str
    topic: str
    log_time: int
    data: bytes


@dataclass(frozen=True, slots=True)
class _ChunkRead:
    chunk: Chunk
    start: int  # its offset in the file


def _check_file(path: Path) -> int:
    """Size of ``path`` after checking it exists and starts with the MCAP magic."""
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (bad magic)")
    return path.stat().st_size


def _has_footer(f: BinaryIO, size: int) -> bool:
    if size < 2 * len(MCAP_MAGIC) + 20:
        return False
    f.seek(size - len(MCAP_MAGIC))
    ok = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    f.seek(0)
    return ok


class _GrowingFile:
    """A file still being written: ``read(n)`` waits for its n bytes until the file stops growing for ``idle_s``."""

    def __init__(self, f: BinaryIO, idle_s: float, poll_s: float = 0.2) -> None:
        self._f, self._idle_s, self._poll_s = f, idle_s, poll_s

    def read(self, n: int = -1) -> bytes:
        buf = self._f.read(n)
        idle = 0.0
        while 0 <= n and len(buf) < n and idle < self._idle_s:
            time.sleep(self._poll_s)
            more = self._f.read(n - len(buf))
            buf += more
            idle = 0.0 if more else idle + self._poll_s
        return buf


@dataclass(frozen=True, slots=True)
class RobotTopics:
    """Every topic of some robots (``/<robot>/...``), those a growing file defines later included."""

    robots: frozenset[str]

    def __contains__(self, topic: object) -> bool:
        return isinstance(topic, str) and split_topic(topic)[0] in self.robots


class McapFile:
    """One recording: its metadata, and its messages in log-time order (recovering a truncated file)."""

    def __init__(self, path: str | Path, follow_s: float = 0.0) -> None:
        self.path = Path(path)
        self.follow_s = follow_s
        self.size = _check_file(self.path)
        with open(self.path, "rb") as f:
            self.complete = _has_footer(f, self.size)
        self.report = FileReport(self.path, complete=self.complete)
        self.metadata: dict[str, dict[str, str]] = {}
        self._ordered = False  # complete, and its chunks follow each other in log time: stream it whole
        self._index: Summary | None = None  # read on the first indexed pass, then shared by every pass
        self._topics: set[str] | None = None
        if self.complete:
            try:
                with open(self.path, "rb") as f:
                    reader = make_reader(f)
                    self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                    summary = reader.get_summary()
                    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset) if summary else []
                    self._topics = {c.topic for c in summary.channels.values()} if summary else None
                    self._ordered = all(a.message_end_time <= b.message_start_time for a, b in zip(chunks, chunks[1:]))
            except Exception as e:  # noqa: BLE001 - a footer but a broken summary (any library error): stream it
                log.debug("%s: index unreadable (%s), streaming instead", self.path, e)
                self.complete = self.report.complete = False
        if not self.complete:
            for rec in self._stream_records(count=False):
                if isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message):  # the recorder writes metadata before any chunk
                    break

    def items(self, topics: Iterable[str] | RobotTopics | None = None) -> Iterator[_Item]:
        """Messages (optionally of some topics) in log-time order.

        Some topics of a complete file whose chunks are in time order (any waterline recording): chunk by chunk
        through its index, only the wanted messages parsed (``_indexed``; the index, about 100 MB for a 16 GB,
        1-hour mission, is held while it is read, once for every selection). All of such a file: streamed, holding
        one chunk at a time. A truncated or growing file: streamed, a chunk's message indexes picking the wanted
        messages (``_streamed``). Otherwise (chunks overlapping in time) the library's index reader orders them."""
        wanted: Container[str] | None
        if isinstance(topics, RobotTopics):  # a complete file knows every topic it has; a growing one, not yet
            wanted = {t for t in self.topics() if t in topics} if self.complete else topics
        else:
            wanted = set(topics) if topics is not None else None
        if self.complete and self._ordered and isinstance(wanted, set):
            yield from self._indexed(wanted)
            return
        if self.complete and not (self._ordered and wanted is None):
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                try:
                    for schema, channel, msg in reader.iter_messages(
                        topics=list(cast(set[str], wanted)) if wanted is not None else None, log_time_order=True
                    ):
                        self.report.messages += 1
                        yield _Item(
                            schema.name if schema else "",
                            schema.data.decode() if schema else "",
                            channel.topic,
                            msg.log_time,
                            msg.data,
                        )
                except Exception as e:  # noqa: BLE001 - zstd, struct and memory errors of a damaged chunk alike
                    raise RecordingError(f"{self.path}: damaged chunk: {type(e).__name__}: {e}") from None
            return
        yield from self._streamed(wanted)

    def topics(self) -> set[str]:
        """The file's topics: from its summary, or (a truncated file) from the channel records read from the start,
        which decompresses only the chunks that define channels (once; of a file still growing, those written so
        far: read what is there, never waiting for more)."""
        if self._topics is None:
            channels: dict[int, Channel] = {}
            for _ in self._streamed(set(), channels, follow=False):
                pass
            self._topics = {c.topic for c in channels.values()}
        return self._topics

    def _streamed(
        self, wanted: Container[str] | None, channels: dict[int, Channel] | None = None, *, follow: bool = True
    ) -> Iterator[_Item]:
        """Messages (of ``wanted`` topics, or all) read from the start record by record, chunk by chunk in log-time
        order. A chunk whose message indexes follow it whole and name only known channels gives just the wanted
        messages, and is not even decompressed without one; any other chunk is read through. A damaged chunk ends
        the file there, as a torn record does. ``channels``: filled with the channels read. Without ``follow`` a
        growing file is read to its present end, and where it ends is not reported as damage."""
        schemas: dict[int, Schema] = {}
        channels = {} if channels is None else channels
        chunk: _ChunkRead | None = None  # the last chunk read, released once its message indexes are complete
        index: dict[int, list[tuple[int, int]]] = {}

        def release(indexed: bool) -> list[_Item]:
            assert chunk is not None
            items = []
            if wanted is not None and indexed and index and index.keys() <= channels.keys():
                offsets = sorted(e for cid, entries in index.items() if channels[cid].topic in wanted for e in entries)
                if offsets:
                    items = _messages_at(_chunk_records(chunk.chunk), offsets, channels, schemas)
            else:  # a chunk without (complete) indexes, or one that defines channels: read it through
                for rec in breakup_chunk(chunk.chunk, validate_crc=True):
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is not None and (wanted is None or ch.topic in wanted):
                            items.append(_item(ch, schemas, rec))
                items.sort(key=lambda it: it.log_time)
            self.report.messages += len(items)
            return items

        try:
            for rec in self._stream_records(count=follow, emit_chunks=True, follow=follow):
                if isinstance(rec, MessageIndex):
                    index[rec.channel_id] = rec.records
                    continue
                if chunk is not None:  # any other record follows a chunk's last message index
                    yield from release(indexed=True)
                    chunk, index = None, {}
                if isinstance(rec, _ChunkRead):
                    chunk = rec
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
            if chunk is not None:  # the file ends (or breaks) after it: its indexes may be cut short
                yield from release(indexed=False)
        except Exception as e:  # noqa: BLE001 - zstd, CRC, struct and memory errors of a damaged chunk alike
            assert chunk is not None
            if follow:
                self._broken(chunk.start, e)

    def first_log_times(self) -> dict[str, int]:
        """Each robot's first log time (ns) in this file, over its units (its ground truth left out). A complete file
        answers from its index; a truncated one is read from the start until every robot of its
        ``waterline.robots`` record has logged (robots whose clocks run ahead appear later in the file)."""
        first: dict[str, int] = {}
        if self.complete:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                for ch in summary.channels.values() if summary else []:
                    robot, channel = split_topic(ch.topic)
                    if channel != GROUND_TRUTH:
                        msg = next((m for _, _, m in reader.iter_messages(topics=[ch.topic], log_time_order=True)), None)
                        if msg is not None:
                            first[robot] = min(first.get(robot, msg.log_time), msg.log_time)
            return first
        robots = set(self.metadata.get(ROBOTS_METADATA, {}))
        for it in self.items():
            robot, channel = split_topic(it.topic)
            if channel != GROUND_TRUTH:
                first[robot] = min(first.get(robot, it.log_time), it.log_time)
                if robots and robots <= first.keys():
                    break
        return first

    def _indexed(self, topics: set[str]) -> Iterator[_Item]:
        """Messages of some topics of a complete file whose chunks are in time order, chunk by chunk: the chunks'
        message indexes say where each wanted message lies, so only those are parsed (a sparse topic such as the
        ground truth costs the decompression of its chunks, not the parsing of every message beside it)."""
        with open(self.path, "rb") as f:
            try:
                summary = self._index = self._index or make_reader(f).get_summary()
                if summary is None:
                    return
                ids = {cid for cid, ch in summary.channels.items() if ch.topic in topics}
                for index in sorted(summary.chunk_indexes, key=lambda c: c.message_start_time):
                    if ids & index.message_index_offsets.keys():
                        items = _chunk_messages(f, summary, index, ids)
                        self.report.messages += len(items)
                        yield from items
            except Exception as e:  # noqa: BLE001 - zstd, struct and memory errors of a damaged chunk alike
                raise RecordingError(f"{self.path}: damaged chunk: {type(e).__name__}: {e}") from None

    def _stream_records(self, *, count: bool, emit_chunks: bool = False, follow: bool = True) -> Iterator[object]:
        """Every complete record (with ``emit_chunks`` each chunk whole, as a ``_ChunkRead``, else its records);
        stops at the first broken one, noting what was skipped (with ``count``). A growing file (``follow_s``) is
        waited for unless ``follow`` is False."""
        with open(self.path, "rb") as f:
            # the reader only calls read; its annotation asks for a full IO
            stream = cast(IO[bytes], _GrowingFile(f, self.follow_s)) if self.follow_s > 0 and follow else f
            reader = StreamReader(
                stream,
                emit_chunks=emit_chunks,
                validate_crcs=True,
                record_size_limit=4 << 30 if self.follow_s > 0 else self.size,
            )
            good_end = 0
            try:
                for rec in reader.records:
                    if isinstance(rec, Chunk):  # emitted whole (decompressed, and checked, only when read)
                        rec = _ChunkRead(rec, good_end)
                    good_end = f.tell()
                    yield rec
            except Exception as e:  # noqa: BLE001 - any failure inside a torn record ends recovery
                if count:
                    self.size = os.fstat(f.fileno()).st_size  # a followed file grew while it was read
                    self._broken(good_end, e)

    def _broken(self, good_end: int, e: Exception) -> None:
        """Note that the file is torn or damaged from byte ``good_end`` on."""
        self.report.skipped_bytes = self.size - good_end
        self.report.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        log.warning(
            "%s: truncated or damaged after byte %d; recovered every complete chunk, skipped %d bytes",
            self.path,
            good_end,
            self.size - good_end,
        )


def _chunk_messages(f: BinaryIO, summary: Summary, index: ChunkIndex, ids: set[int]) -> list[_Item]:
    """The messages of channels ``ids`` in one chunk of an indexed file, in log-time order."""
    entries: list[tuple[int, int]] = []
    for cid in ids & index.message_index_offsets.keys():
        f.seek(index.message_index_offsets[cid] + 1 + 8)  # past the record's opcode and length
        entries += MessageIndex.read(ReadDataStream(f)).records
    f.seek(index.chunk_start_offset + 1 + 8)
    return _messages_at(_chunk_records(Chunk.read(ReadDataStream(f))), sorted(entries), summary.channels, summary.schemas)


def _chunk_records(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed and checked against its CRC."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    return stream.read(size)


_MESSAGE = struct.Struct("<BQHIQQ")  # a Message record: opcode, length, channel id, sequence, log time, publish time


def _messages_at(
    records: bytes, entries: list[tuple[int, int]], channels: Mapping[int, Channel], schemas: Mapping[int, Schema]
) -> list[_Item]:
    """The messages at a chunk's message-index ``entries`` ((log time, offset), in order) of its ``records``: each
    record's fixed fields read in place, its data sliced out."""
    names: dict[int, tuple[str, str, str]] = {}  # per channel id: schema name, schema text, topic
    items = []
    for _, offset in entries:
        if offset + _MESSAGE.size > len(records):
            raise RecordingError(f"message index points past the chunk's records (offset {offset})")
        opcode, length, cid, _, log_time, _ = _MESSAGE.unpack_from(records, offset)
        end = offset + 9 + length
        if opcode != Opcode.MESSAGE or end > len(records) or length < _MESSAGE.size - 9:
            raise RecordingError(f"message index points at no message record (offset {offset})")
        named = names.get(cid)
        if named is None:
            named = names[cid] = _names(channels[cid], schemas)
        items.append(_Item(*named, log_time, records[offset + _MESSAGE.size : end]))
    return items


def _names(channel: Channel, schemas: Mapping[int, Schema]) -> tuple[str, str, str]:
    schema = schemas.get(channel.schema_id)
    return (schema.name if schema else "", schema.data.decode() if schema else "", channel.topic)


def _item(channel: Channel, schemas: Mapping[int, Schema], msg: Message) -> _Item:
    return _Item(*_names(channel, schemas), msg.log_time, msg.data)


def _ground_truth_pose(item: _Item) -> GroundTruthPose:
    m = decode_dynamic(POSE_STAMPED, item.schema_text, item.data)
    p, q = m.pose.position, m.pose.orientation
    return GroundTruthPose(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))


def _is_role(value: str) -> TypeGuard[Role]:
    return value in ("usv", "auv")


def _robot_info(files: list[McapFile]) -> RobotInfo:
    roles: dict[str, Role] = {}
    extrinsics: dict[str, Extrinsic] = {}
    for f in files:
        for rid, role in f.metadata.get(ROBOTS_METADATA, {}).items():
            if not _is_role(role):
                raise RecordingError(f"{f.path}: robot {rid!r} has role {role!r}, want 'usv' or 'auv'")
            if roles.setdefault(rid, role) != role:
                raise RecordingError(f"{f.path}: robot {rid!r} is {role!r} here but {roles[rid]!r} elsewhere")
        for key, text in f.metadata.get(EXTRINSICS_METADATA, {}).items():
            try:
                extrinsics[key] = Extrinsic.parse(text)
            except WaterlineError as e:
                raise RecordingError(f"{f.path}: {e}") from None
    return RobotInfo(roles=roles, extrinsics=extrinsics)


@dataclass
class ReplaySource:
    """A ``Source`` over MCAP recordings: raw units of every file merged by ``log_time``."""

    paths: list[Path]
    topics: list[str] | RobotTopics | None = None
    truth: TruthSink | None = None
    files: list[McapFile] = field(init=False)
    info: RobotInfo = field(init=False)

    def __init__(
        self,
        paths: Iterable[str | Path],
        topics: Iterable[str] | None = None,
        follow_s: float = 0.0,
        truth: TruthSink | None = None,
    ) -> None:
        """``truth``: called with each ground-truth pose the iteration passes (robot, pose), in the order read;
        the poses are never yielded as units."""
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise RecordingError("no recording given")
        self.topics = list(topics) if topics is not None else None
        self.truth = truth
        self.files = [McapFile(p, follow_s) for p in self.paths]
        self.info = _robot_info(self.files)

    def __iter__(self) -> Iterator[RawMessage]:
        streams = [self._raw(i, f) for i, f in enumerate(self.files)]
        for _, _, msg in heapq.merge(*streams):
            yield msg

    def select(self, topics: Iterable[str] | RobotTopics) -> ReplaySource:
        """The same files, their indexes read once for all selections, with only ``topics`` (or every topic of
        some robots: ``RobotTopics``)."""
        sub = copy.copy(self)
        sub.topics = topics if isinstance(topics, RobotTopics) else list(topics)
        return sub

    def _raw(self, index: int, f: McapFile) -> Iterator[tuple[int, int, RawMessage]]:
        for it in f.items(self.topics):
            if it.schema in RAW_SCHEMAS:
                _, data = decode_raw(it.schema, it.data)
                yield it.log_time, index, RawMessage(it.topic, data, it.log_time)
            elif self.truth is not None and it.schema == POSE_STAMPED:
                robot, channel = split_topic(it.topic)
                if channel == GROUND_TRUTH:
                    self.truth(robot, _ground_truth_pose(it))

    def ground_truth(self, robot: str) -> list[GroundTruthPose]:
        """Ground truth of ``robot`` from every file, by time. For evaluation and link simulation only."""
        return self.ground_truths([robot])[robot]

    def ground_truths(self, robots: Iterable[str]) -> dict[str, list[GroundTruthPose]]:
        """Ground truth of each robot, by time, read in one pass over the files (empty lists without any)."""
        topics = {robot_topic(r, GROUND_TRUTH): r for r in robots}
        out: dict[str, list[GroundTruthPose]] = {r: [] for r in topics.values()}
        for f in self.files:
            for it in f.items(list(topics)):
                out[topics[it.topic]].append(_ground_truth_pose(it))
        for poses in out.values():
            poses.sort(key=lambda g: g.t_ns)
        return out

    def recorded_topics(self) -> set[str]:
        """Topics of all files (see ``McapFile.topics``)."""
        return set().union(*(f.topics() for f in self.files))

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic over all files (reads every file once)."""
        counts: dict[str, int] = {}
        for f in self.files:
            for it in f.items():
                counts[it.topic] = counts.get(it.topic, 0) + 1
        return counts

    @property
    def reports(self) -> list[FileReport]:
        return [f.report for f in self.files]

    def close(self) -> None:
        """Files are opened per pass; nothing stays open."""
