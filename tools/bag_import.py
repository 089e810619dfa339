"""``waterline import BAG... --out MISSION.mcap [--map MAP.yaml]``: ROS 1 / ROS 2 bags to a recording per the contract.

Bags are read with ``rosbags``: a ROS 1 ``.bag``, a ROS 2 bag directory (``metadata.yaml`` and its storage
files), or a lone ROS 2 ``.db3`` or ``.mcap`` file. A map (YAML, :class:`BagMap`) says which bag topic is which
robot's which raw channel, the robots' roles and the sensors' extrinsics; without one, :data:`DEFAULT_MAP`
names the common driver topics. Per mapped topic, by message type:

- ``velodyne_msgs/msg/VelodyneScan`` (ROS 1 ``velodyne_msgs/VelodyneScan``): every packet becomes one
  ``VelodynePacket`` unit, its 1206 bytes unchanged, at the packet's own stamp (the driver's receive time);
- ``velodyne_msgs/msg/VelodynePacket``, ``waterline_msgs/msg/RawPacket``: one unit at its stamp;
- ``std_msgs/msg/UInt8MultiArray``, ``std_msgs/msg/ByteMultiArray``: one unit (its ``data``) at the bag's log time;
- ``geometry_msgs/msg/PoseStamped`` mapped to ``/<robot>/ground_truth``: ground truth at its stamp.

Bags are merged by time (units of a scan are held in a short reorder window so the recording stays in
log-time order). Any mapped topic of another type is an error that lists them all, before anything is
written; the recording is written to a temporary file and renamed only once it is complete.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from drivers.record import Recorder
from drivers.ros2_schemas import RAW_CHANNELS, VELODYNE_PACKET, VELODYNE_PACKET_SIZE
from drivers.source import RawMessage
from protocol.errors import ConfigError, RecordingError, WaterlineError
from protocol.geometry import Extrinsic
from tools.config import RecordingConfig

VELODYNE_SCAN = "velodyne_msgs/msg/VelodyneScan"
RAW_PACKET = "waterline_msgs/msg/RawPacket"
BYTE_ARRAYS = ("std_msgs/msg/UInt8MultiArray", "std_msgs/msg/ByteMultiArray")
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
SUPPORTED_TYPES = (VELODYNE_SCAN, VELODYNE_PACKET, RAW_PACKET, *BYTE_ARRAYS, POSE_STAMPED)
REORDER_WINDOW_NS = 2_000_000_000  # a VelodyneScan's packets reach back one revolution (0.1 s) before its log time

# message definitions for bags that carry none (ROS 2 .db3 before Iron); ROS 1 bags and MCAP always carry them
_MSGDEFS = {
    VELODYNE_PACKET: "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    VELODYNE_SCAN: "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    RAW_PACKET: "builtin_interfaces/Time stamp\nuint8[] data\n",
}


class BagMap(BaseModel):
    """Which bag topic is which robot's which channel, the robots' roles and the sensors' extrinsics."""

    model_config = ConfigDict(extra="forbid")
    robots: dict[str, Literal["usv", "auv"]] = Field(description="Robot id -> role.", min_length=1)
    topics: dict[str, str] = Field(
        description="Bag topic -> recording topic: /<robot>/<raw channel> (velodyne/packets, oculus/raw, dvl/raw, "
        "imu/raw, mavlink/raw, modem/tx, modem/rx, velodyne/position) or /<robot>/ground_truth.",
        min_length=1,
    )
    extrinsics: dict[str, str] = Field(default_factory=dict, description="<robot>.<sensor> -> 'x y z roll pitch yaw' (m, rad).")

    @field_validator("extrinsics")
    @classmethod
    def _parse_extrinsics(cls, v: dict[str, str]) -> dict[str, str]:
        for key, text in v.items():
            Extrinsic.parse(text)
            if "." not in key:
                raise ValueError(f"extrinsic key {key!r}: want <robot>.<sensor>")
        return v

    def target(self, bag_topic: str) -> tuple[str, str] | None:
        """(recording topic, robot) of a bag topic, None if the map leaves it out."""
        topic = self.topics.get(bag_topic)
        return None if topic is None else (topic, topic.split("/")[1])

    def check(self) -> None:
        """Every target names a known robot and a contract channel (ConfigError otherwise)."""
        for src, dst in self.topics.items():
            parts = dst.split("/", 2)
            if len(parts) != 3 or parts[0] != "" or parts[1] not in self.robots:
                raise ConfigError(
                    f"map: {src} -> {dst}: want /<robot>/<channel> with a robot of robots: ({', '.join(self.robots)})"
                )
            if parts[2] not in RAW_CHANNELS and parts[2] != "ground_truth":
                raise ConfigError(
                    f"map: {src} -> {dst}: {parts[2]!r} is not a raw channel ({', '.join(RAW_CHANNELS)}) or ground_truth"
                )
        for key in self.extrinsics:
            if key.split(".")[0] not in self.robots:
                raise ConfigError(f"map: extrinsic {key!r} of an unknown robot")


DEFAULT_MAP = BagMap(
    robots={"usv": "usv"},
    topics={
        "/velodyne_packets": "/usv/velodyne/packets",  # ROS 1 and ROS 2 velodyne_driver
        "/velodyne/velodyne_packets": "/usv/velodyne/packets",  # the same driver launched in a 'velodyne' namespace
    },
)


def load_map(path: Path | None) -> BagMap:
    """The map in a YAML file (``None``: :data:`DEFAULT_MAP`), validated."""
    if path is None:
        return DEFAULT_MAP
    if not path.is_file():
        raise ConfigError(f"{path}: no such map file")
    try:
        m = BagMap.model_validate(yaml.safe_load(path.read_text()) or {})
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {str(e).splitlines()[0]}") from None
    except ValidationError as e:
        first = e.errors()[0]
        raise ConfigError(f"{path}: {'.'.join(str(p) for p in first['loc'])}: {first['msg']}") from None
    try:
        m.check()
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    return m


def bag_typestore() -> Typestore:
    """ROS 2 Humble's types plus the velodyne and waterline packet types (for bags without definitions)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in _MSGDEFS.items():
        types |= get_types_from_msg(text, name)
    store.register(types)
    return store


@dataclass(slots=True)
class ImportStats:
    """Units written per recording topic and bag topics the map leaves out (with their message counts)."""

    units: dict[str, int] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class _Unit:
    t_ns: int
    topic: str
    data: bytes = b""
    pose: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _open(path: Path, store: Typestore) -> AnyReader:
    if not path.exists():
        raise WaterlineError(f"{path}: no such bag")
    if not (path.is_dir() or path.suffix in (".bag", ".db3", ".mcap")):
        raise WaterlineError(f"{path}: not a bag (want a ROS 1 .bag, a ROS 2 bag directory, or a .db3 / .mcap file)")
    try:
        reader = AnyReader([path], default_typestore=store)
        reader.open()
    except Exception as e:  # noqa: BLE001 - rosbags raises its own error classes, sqlite3 and OS errors alike
        raise WaterlineError(f"{path}: cannot read the bag: {type(e).__name__}: {e}") from None
    return reader


def _check_types(readers: Mapping[Path, AnyReader], bag_map: BagMap) -> None:
    """Raise one error listing every mapped topic of a type this importer cannot turn into units."""
    bad, mapped = [], False
    for path, reader in readers.items():
        for c in reader.connections:
            target = bag_map.target(c.topic)
            if target is None:
                continue
            mapped = True
            wanted = (POSE_STAMPED,) if target[0].endswith("/ground_truth") else SUPPORTED_TYPES[:-1]
            if c.msgtype not in wanted:
                bad.append(f"{path}: {c.topic} ({c.msgtype}) -> {target[0]}")
    if bad:
        raise WaterlineError(
            "cannot import these topics (supported: "
            + ", ".join(SUPPORTED_TYPES)
            + "; PoseStamped only as ground_truth): "
            + "; ".join(bad)
        )
    if not mapped:
        topics = sorted({f"{c.topic} ({c.msgtype})" for r in readers.values() for c in r.connections})
        raise WaterlineError("no topic of the bag(s) is in the map; the bag(s) hold: " + (", ".join(topics) or "nothing"))


def _units(reader: AnyReader, bag_map: BagMap, stats: ImportStats) -> Iterator[_Unit]:
    """The units of one bag in the bag's log-time order (a scan's packets at their own stamps)."""
    for conn, t_ns, raw in reader.messages():
        target = bag_map.target(conn.topic)
        if target is None:
            stats.ignored[conn.topic] = stats.ignored.get(conn.topic, 0) + 1
            continue
        topic = target[0]
        msg: Any = reader.deserialize(raw, conn.msgtype)
        if conn.msgtype == VELODYNE_SCAN:
            for p in msg.packets:
                t = _stamp_ns(p.stamp) or t_ns
                yield _Unit(t, topic, _packet_bytes(p.data, conn.topic))
        elif conn.msgtype in (VELODYNE_PACKET, RAW_PACKET):
            data = (
                _packet_bytes(msg.data, conn.topic)
                if conn.msgtype == VELODYNE_PACKET
                else np.asarray(msg.data, dtype=np.uint8).tobytes()
            )
            yield _Unit(_stamp_ns(msg.stamp) or t_ns, topic, data)
        elif conn.msgtype in BYTE_ARRAYS:
            yield _Unit(t_ns, topic, np.asarray(msg.data).astype(np.uint8).tobytes())
        else:  # PoseStamped ground truth (checked before reading)
            p, q = msg.pose.position, msg.pose.orientation
            yield _Unit(_stamp_ns(msg.header.stamp) or t_ns, topic, pose=((p.x, p.y, p.z), (q.x, q.y, q.z, q.w)))


def _packet_bytes(data: Any, topic: str) -> bytes:
    b = np.asarray(data, dtype=np.uint8).tobytes()
    if len(b) != VELODYNE_PACKET_SIZE:
        raise RecordingError(f"{topic}: a velodyne packet of {len(b)} bytes, want {VELODYNE_PACKET_SIZE}")
    return b


def _reordered(units: Iterator[_Unit], window_ns: int) -> Iterator[_Unit]:
    """Units in time order, given that each arrives at most ``window_ns`` after units stamped later."""
    heap: list[tuple[int, int, _Unit]] = []
    seq = 0
    for u in units:
        heapq.heappush(heap, (u.t_ns, seq, u))
        seq += 1
        while heap and heap[0][0] < u.t_ns - window_ns:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def import_bags(bags: Sequence[Path], out: Path, bag_map: BagMap, recording: RecordingConfig) -> ImportStats:
    """Write the mapped topics of ``bags`` as one recording at ``out``; nothing is left at ``out`` on failure."""
    if not bags:
        raise WaterlineError("no bag given")
    store = bag_typestore()
    readers: dict[Path, AnyReader] = {}
    tmp = out.with_name(out.name + ".partial")
    stats = ImportStats()
    try:
        for p in bags:
            readers[p] = _open(p, store)
        _check_types(readers, bag_map)
        extrinsics = {k: Extrinsic.parse(v) for k, v in bag_map.extrinsics.items()}
        streams = [_reordered(_units(r, bag_map, stats), REORDER_WINDOW_NS) for r in readers.values()]
        with Recorder(
            tmp,
            bag_map.robots,
            extrinsics,
            config=recording,
            extra_metadata={"waterline.import": {str(i): str(p) for i, p in enumerate(bags)}},
        ) as rec:
            for u in heapq.merge(*streams, key=lambda u: u.t_ns):
                if u.pose is not None:
                    rec.write_ground_truth(u.topic.split("/")[1], u.t_ns, *u.pose)
                else:
                    rec.write(RawMessage(u.topic, u.data, u.t_ns))
                stats.units[u.topic] = stats.units.get(u.topic, 0) + 1
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        for r in readers.values():
            r.close()
    return stats
