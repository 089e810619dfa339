"""The contract's ROS 2 schemas (ros2msg text) and fast CDR codecs for the raw channels.

Raw channels carry megabytes per second (VLP-32C: ~1.8 MB/s), so their CDR is packed by hand with ``struct``;
everything else goes through ``mcap_ros2``'s dynamic serialiser.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from drivers.topics import (
    DVL_RAW,
    IMU_RAW,
    MAVLINK_RAW,
    MODEM_RX,
    MODEM_TX,
    OCULUS_RAW,
    VELODYNE_PACKETS,
    VELODYNE_POSITION,
)
from protocol.errors import RecordingError

RAW_PACKET = "waterline_msgs/msg/RawPacket"
VELODYNE_PACKET = "velodyne_msgs/msg/VelodynePacket"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
VELODYNE_PACKET_SIZE = 1206

_SEP = "=" * 80 + "\n"
_TIME = _SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"

SCHEMAS: dict[str, str] = {
    RAW_PACKET: "builtin_interfaces/Time stamp\nuint8[] data\n" + _TIME,
    VELODYNE_PACKET: "builtin_interfaces/Time stamp\nuint8[1206] data\n" + _TIME,
    POSE_STAMPED: (
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
        + _SEP
        + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
        + _SEP
        + "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
        + _SEP
        + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
        + _SEP
        + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
        + _TIME
    ),
}

# Raw channel (after /<robot>/) -> schema name, as docs/RECORDING.md fixes it.
RAW_CHANNELS: dict[str, str] = {
    VELODYNE_PACKETS: VELODYNE_PACKET,
    VELODYNE_POSITION: RAW_PACKET,
    OCULUS_RAW: RAW_PACKET,
    DVL_RAW: RAW_PACKET,
    IMU_RAW: RAW_PACKET,
    MAVLINK_RAW: RAW_PACKET,
    MODEM_TX: RAW_PACKET,
    MODEM_RX: RAW_PACKET,
}

_CDR_LE = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
_RAW_HEAD = struct.Struct("<4siII")
_VELO_HEAD = struct.Struct("<4siI")


def split_ns(t_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a nanosecond time."""
    return t_ns // 1_000_000_000, t_ns % 1_000_000_000


def encode_raw(schema: str, t_ns: int, data: bytes) -> bytes:
    """CDR of a RawPacket or VelodynePacket stamped ``t_ns``."""
    sec, nsec = split_ns(t_ns)
    if schema == VELODYNE_PACKET:
        if len(data) != VELODYNE_PACKET_SIZE:
            raise RecordingError(f"velodyne packet of {len(data)} bytes, the contract wants {VELODYNE_PACKET_SIZE}")
        return _VELO_HEAD.pack(_CDR_LE, sec, nsec) + data
    return _RAW_HEAD.pack(_CDR_LE, sec, nsec, len(data)) + data


def decode_raw(schema: str, cdr: bytes) -> tuple[int, bytes]:
    """(stamp ns, data bytes) of a RawPacket or VelodynePacket CDR."""
    if schema == VELODYNE_PACKET:
        if len(cdr) != _VELO_HEAD.size + VELODYNE_PACKET_SIZE:
            raise RecordingError(f"VelodynePacket CDR of {len(cdr)} bytes")
        _, sec, nsec = _VELO_HEAD.unpack_from(cdr)
        return sec * 1_000_000_000 + nsec, cdr[_VELO_HEAD.size :]
    if len(cdr) < _RAW_HEAD.size:
        raise RecordingError(f"RawPacket CDR of {len(cdr)} bytes")
    _, sec, nsec, n = _RAW_HEAD.unpack_from(cdr)
    if _RAW_HEAD.size + n > len(cdr):
        raise RecordingError(f"RawPacket CDR claims {n} data bytes, has {len(cdr) - _RAW_HEAD.size}")
    return sec * 1_000_000_000 + nsec, cdr[_RAW_HEAD.size : _RAW_HEAD.size + n]


_encoders: dict[str, Callable[[Any], bytes]] = {}
_decoders: dict[str, Callable[[bytes], Any]] = {}


def encode_dynamic(schema: str, schema_text: str, message: dict[str, Any]) -> bytes:
    """CDR of any ros2msg message given as nested dicts (for low-rate topics)."""
    enc = _encoders.get(schema)
    if enc is None:
        enc = _encoders[schema] = serialize_dynamic(schema, schema_text)[schema]
    return enc(message)


def decode_dynamic(schema: str, schema_text: str, cdr: bytes) -> Any:
    """Decode any ros2msg CDR to an attribute object (for low-rate topics)."""
    dec = _decoders.get(schema)
    if dec is None:
        dec = _decoders[schema] = generate_dynamic(schema, schema_text)[schema]
    return dec(cdr)


def pose_stamped(
    t_ns: int, frame_id: str, xyz: tuple[float, float, float], quat_xyzw: tuple[float, float, float, float]
) -> dict[str, Any]:
    """A PoseStamped as the dict ``encode_dynamic`` takes."""
    sec, nsec = split_ns(t_ns)
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id},
        "pose": {
            "position": {"x": xyz[0], "y": xyz[1], "z": xyz[2]},
            "orientation": {"x": quat_xyzw[0], "y": quat_xyzw[1], "z": quat_xyzw[2], "w": quat_xyzw[3]},
        },
    }
