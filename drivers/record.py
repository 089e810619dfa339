"""The MCAP recorder: raw units in, a contract-conforming ``ros2`` MCAP file out, crash-safe.

Chunks are zstd-compressed and small; the file is unbuffered, so every chunk the writer finishes is in
the OS the moment it is written and survives a SIGKILL of the recorder. A chunk is also closed when it has
spanned ``chunk_seconds`` of log time, so a slow robot loses at most that much on a crash.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any, cast

from mcap.writer import CompressionType, Writer

from drivers.config import RecordingConfig
from drivers.ros2_schemas import (
    POSE_STAMPED,
    RAW_CHANNELS,
    SCHEMAS,
    encode_dynamic,
    encode_raw,
    pose_stamped,
)
from drivers.source import RawMessage, Role
from drivers.topics import GROUND_TRUTH, robot_topic
from protocol.errors import RecordingError
from protocol.geometry import Extrinsic

ROBOTS_METADATA = "waterline.robots"
EXTRINSICS_METADATA = "waterline.extrinsics"
LIBRARY = "waterline"


class _WriteThrough:
    """A file the mcap Writer writes straight to the OS (it would wrap a raw file in a BufferedWriter)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


class McapWriter:
    """A thin owner of an ``mcap`` Writer on an unbuffered file: schemas and channels registered on demand.

    ``config`` (chunk size, chunk span, fsync) is the ``recording:`` section; None takes its defaults."""

    def __init__(self, path: str | Path, config: RecordingConfig | None = None) -> None:
        cfg = config or RecordingConfig()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _WriteThrough(self.path)
        # the Writer only calls write, tell and flush; its annotation asks for a full IO
        self._writer = Writer(cast(IO[bytes], self._file), chunk_size=cfg.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._chunk_ns = int(cfg.chunk_seconds * 1e9)
        self._chunk_start: int | None = None
        self._fsync = cfg.fsync
        self._lock = threading.Lock()
        self._closed = False
        self.messages = 0

    def channel(self, topic: str, schema: str, schema_text: str) -> int:
        """The channel id of ``topic``, registering schema and channel the first time."""
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self._writer.register_schema(schema, "ros2msg", schema_text.encode())
            cid = self._channels[topic] = self._writer.register_channel(topic, "cdr", sid)
        return cid

    def add(self, channel_id: int, log_time: int, cdr: bytes) -> None:
        """Add one CDR message (thread-safe), closing the chunk when it has spanned ``chunk_seconds``."""
        with self._lock:
            if self._closed:
                raise RecordingError(f"{self.path}: recorder already closed")
            self._writer.add_message(channel_id, log_time, cdr, log_time, self.messages)
            self.messages += 1
            if self._chunk_start is None:
                self._chunk_start = log_time
            elif abs(log_time - self._chunk_start) >= self._chunk_ns:
                self._writer.flush()
                self._chunk_start = None
                if self._fsync:
                    self._file.fsync()

    def add_dynamic(self, topic: str, schema: str, schema_text: str, log_time: int, message: dict[str, Any]) -> None:
        """Add a message of any ros2msg schema, given as nested dicts."""
        self.add(self.channel(topic, schema, schema_text), log_time, encode_dynamic(schema, schema_text, message))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        with self._lock:
            self._writer.add_metadata(name, dict(data))

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Recorder:
    """A ``Sink`` that records raw units per docs/RECORDING.md, plus robot roles, extrinsics and ground truth.

    ``config`` is the ``recording:`` section of the config (None: its defaults)."""

    def __init__(
        self,
        path: str | Path,
        robots: Mapping[str, Role],
        extrinsics: Mapping[str, Extrinsic] | None = None,
        *,
        config: RecordingConfig | None = None,
        extra_metadata: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        self._out = McapWriter(path, config)
        self.path = self._out.path
        self._robots = dict(robots)
        self._out.add_metadata(ROBOTS_METADATA, self._robots)
        if extrinsics:
            self._out.add_metadata(EXTRINSICS_METADATA, {k: e.format() for k, e in extrinsics.items()})
        for name, data in (extra_metadata or {}).items():
            self._out.add_metadata(name, data)
        self._raw: dict[str, tuple[int, str]] = {}

    def write(self, msg: RawMessage) -> None:
        """Record one raw unit exactly as it arrived; ``log_time`` = ``publish_time`` = stamp."""
        entry = self._raw.get(msg.topic)
        if entry is None:
            entry = self._raw[msg.topic] = self._register_raw(msg.topic)
        cid, schema = entry
        if not msg.data:
            raise RecordingError(f"{msg.topic}: empty raw unit")
        self._out.add(cid, msg.log_time, encode_raw(schema, msg.log_time, msg.data))

    def _register_raw(self, topic: str) -> tuple[int, str]:
        parts = topic.split("/", 2)
        if len(parts) != 3 or parts[0] != "" or parts[1] not in self._robots or parts[2] not in RAW_CHANNELS:
            raise RecordingError(f"{topic}: not a raw channel of a known robot ({sorted(self._robots)})")
        schema = RAW_CHANNELS[parts[2]]
        return self._out.channel(topic, schema, SCHEMAS[schema]), schema

    def write_ground_truth(
        self, robot: str, t_ns: int, xyz: tuple[float, float, float], quat_xyzw: tuple[float, float, float, float]
    ) -> None:
        """A ground-truth body pose in the shared ``world`` frame, stamped with the time it holds for."""
        self._out.add_dynamic(
            robot_topic(robot, GROUND_TRUTH),
            POSE_STAMPED,
            SCHEMAS[POSE_STAMPED],
            t_ns,
            pose_stamped(t_ns, "world", xyz, quat_xyzw),
        )

    @property
    def messages(self) -> int:
        return self._out.messages

    def close(self) -> None:
        self._out.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
