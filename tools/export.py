"""``waterline export MISSION.mcap --out DECODED.mcap``: the raw channels decoded into standard ROS 2 messages.

Every robot's raw channels go through the same streaming decoders the pipeline uses and come out as messages
Foxglove, ``ros2 bag`` and ``kiss_icp_pipeline`` read (``log_time`` of each is the receive time of the raw
unit that completed it; ``header.stamp`` the same):

| raw topic | exported topic | type |
| --- | --- | --- |
| ``/<r>/velodyne/packets`` | ``/<r>/velodyne/points`` | ``sensor_msgs/msg/PointCloud2`` per revolution: x y z intensity (float32), ring (uint16), time (float32, s after the stamp), the ROS velodyne driver's packed layout |
| ``/<r>/oculus/raw`` | ``/<r>/oculus/image`` | ``sensor_msgs/msg/Image`` per ping, polar: row = range sample, column = beam; ``mono8`` / ``mono16`` |
| | ``/<r>/oculus/axes`` | ``std_msgs/msg/Float32MultiArray`` with the same stamp: the image's axis coordinates, dim 0 ``bearing_rad`` (one per column, positive to starboard as the sonar reports them), dim 1 ``range_m`` (one per row); ``data`` holds the bearings then the ranges |
| ``/<r>/imu/raw`` | ``/<r>/imu/data`` | ``sensor_msgs/msg/Imu``: orientation of the IMU (FLU) in ENU, angular rate and acceleration in FLU |
| ``/<r>/dvl/raw`` | ``/<r>/dvl/twist`` | ``geometry_msgs/msg/TwistWithCovarianceStamped``: valid bottom-track velocity in the DVL frame, FOM² on the linear diagonal |
| ``/<r>/mavlink/raw`` | ``/<r>/depth/pressure`` | ``sensor_msgs/msg/FluidPressure`` (Pa) of each depth message (``SCALED_PRESSURE2`` from the Bar02) |

Ground truth (``PoseStamped``) and other non-raw topics are copied unchanged. ``frame_id`` is ``<robot>/<sensor>``; the recording's metadata
(robots, extrinsics, clock offsets) is copied, so the sensor frames can be placed from ``waterline.extrinsics``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from drivers import mavlink_depth, nortek, vectornav
from drivers.oculus import OculusPing, decode_message
from drivers.record import McapWriter
from drivers.replay import RAW_SCHEMAS, McapFile
from drivers.ros2_schemas import decode_raw, split_ns
from drivers.velodyne import PACKET_SIZE, RevolutionAssembler, Scan
from protocol.errors import DecodeError
from tools.config import RecordingConfig

POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
FLOAT32_ARRAY = "std_msgs/msg/Float32MultiArray"
IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/TwistWithCovarianceStamped"
FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"

# the ROS velodyne driver's XYZIRT layout (packed, 22 bytes a point)
POINT_FIELDS = ("x", "y", "z", "intensity", "ring", "time")
POINT_OFFSETS = (0, 4, 8, 12, 16, 18)
POINT_DTYPE = np.dtype(
    {
        "names": list(POINT_FIELDS),
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": list(POINT_OFFSETS),
        "itemsize": 22,
    }
)
_FLOAT32, _UINT16 = 7, 4  # sensor_msgs/msg/PointField datatypes
_IMAGE_ENCODING = {1: "mono8", 2: "mono16"}
VELODYNE_BATCH = 128  # packets decoded at once (about 70 ms of a VLP-32C, 170 ms of a VLP-16)
_UNKNOWN_COVARIANCE = np.array([-1.0] + [0.0] * 8)  # REP 145: element 0 = -1 means "not provided"

_store = get_typestore(Stores.ROS2_HUMBLE)


@dataclass(slots=True)
class ExportStats:
    """Counts of what was exported per output topic, and raw units that decoded to nothing exportable."""

    messages: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)

    def count(self, topic: str) -> None:
        self.messages[topic] = self.messages.get(topic, 0) + 1

    def skip(self, topic: str, n: int = 1) -> None:
        self.skipped[topic] = self.skipped.get(topic, 0) + n


def _header(t_ns: int, frame_id: str) -> Any:
    sec, nsec = split_ns(t_ns)
    return _store.types["std_msgs/msg/Header"](
        stamp=_store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
    )


def _vector3(v: Any) -> Any:
    return _store.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def point_cloud(scan: Scan, frame_id: str) -> Any:
    """A revolution as a ``PointCloud2`` (one row, the velodyne driver's XYZIRT fields)."""
    pts = np.zeros(len(scan.points), dtype=POINT_DTYPE)
    for i, name in enumerate(("x", "y", "z", "intensity")):
        pts[name] = scan.points[:, i]
    pts["ring"] = scan.points[:, 4].astype(np.uint16)
    pts["time"] = scan.points[:, 5]
    field_type = _store.types["sensor_msgs/msg/PointField"]
    fields = [
        field_type(name=n, offset=o, datatype=_UINT16 if n == "ring" else _FLOAT32, count=1)
        for n, o in zip(POINT_FIELDS, POINT_OFFSETS, strict=True)
    ]
    return _store.types[POINT_CLOUD2](
        header=_header(scan.stamp_ns, frame_id),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=POINT_DTYPE.itemsize,
        row_step=POINT_DTYPE.itemsize * len(pts),
        data=np.frombuffer(pts.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def sonar_image(ping: OculusPing, t_ns: int, frame_id: str) -> Any:
    """A ping's polar image as an ``Image`` (rows = ranges, columns = beams); DecodeError for 32-bit samples."""
    encoding = _IMAGE_ENCODING.get(ping.sample_bytes)
    if encoding is None:
        raise DecodeError(f"Oculus ping of {8 * ping.sample_bytes}-bit samples has no sensor_msgs/Image encoding")
    img = np.ascontiguousarray(ping.image, dtype="<u2" if ping.sample_bytes == 2 else np.uint8)
    return _store.types[IMAGE](
        header=_header(t_ns, frame_id),
        height=ping.n_ranges,
        width=ping.n_beams,
        encoding=encoding,
        is_bigendian=0,
        step=ping.n_beams * ping.sample_bytes,
        data=np.frombuffer(img.tobytes(), dtype=np.uint8),
    )


def sonar_axes(ping: OculusPing) -> Any:
    """The image's column bearings (rad) and row ranges (m) as a ``Float32MultiArray``."""
    dim = _store.types["std_msgs/msg/MultiArrayDimension"]
    layout = _store.types["std_msgs/msg/MultiArrayLayout"](
        dim=[
            dim(label="bearing_rad", size=ping.n_beams, stride=ping.n_beams),
            dim(label="range_m", size=ping.n_ranges, stride=ping.n_ranges),
        ],
        data_offset=0,
    )
    data = np.concatenate([ping.bearings_rad, ping.ranges_m]).astype(np.float32)
    return _store.types[FLOAT32_ARRAY](layout=layout, data=data)


def imu_message(record: vectornav.VnBinary | vectornav.VnAscii, t_ns: int, frame_id: str) -> Any | None:
    """A VN-100 record as an ``Imu`` (None when it carries no attitude)."""
    att = vectornav.attitude_from(record)
    if att is None:
        return None
    q = Rotation.from_euler("ZYX", [att.yaw, att.pitch, att.roll]).as_quat()
    if isinstance(record, vectornav.VnAscii):
        accel = record.accel
    else:
        accel = record.fields.get("common.accel", record.fields.get("imu.accel"))
    rate = att.angular_rate
    return _store.types[IMU](
        header=_header(t_ns, frame_id),
        orientation=_store.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        orientation_covariance=np.zeros(9),
        angular_velocity=_vector3(rate if rate is not None else (0.0, 0.0, 0.0)),
        angular_velocity_covariance=np.zeros(9) if rate is not None else _UNKNOWN_COVARIANCE,
        linear_acceleration=_vector3(vectornav.rates_frd_to_flu(accel) if accel is not None else (0.0, 0.0, 0.0)),
        linear_acceleration_covariance=np.zeros(9) if accel is not None else _UNKNOWN_COVARIANCE,
    )


def dvl_twist(record: nortek.BottomTrack | nortek.PnorSentence, t_ns: int, frame_id: str) -> Any | None:
    """A valid velocity record as a ``TwistWithCovarianceStamped`` in the DVL frame (None otherwise)."""
    if isinstance(record, nortek.BottomTrack):
        vel, fom = record.vel_xyz, record.fom_xyzz[:3]
    elif isinstance(record, nortek.PnorVelocity):
        vel, fom = np.asarray(record.vel_xyz), np.full(3, record.fom)
    else:
        return None
    if not record.valid:
        return None
    cov = np.zeros((6, 6))
    cov[[0, 1, 2], [0, 1, 2]] = np.where(np.isfinite(fom), np.asarray(fom, dtype=np.float64) ** 2, 0.0)
    twist = _store.types["geometry_msgs/msg/Twist"](linear=_vector3(vel), angular=_vector3((0.0, 0.0, 0.0)))
    return _store.types[TWIST](
        header=_header(t_ns, frame_id),
        twist=_store.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.ravel()),
    )


def fluid_pressure(reading: mavlink_depth.DepthReading, t_ns: int, frame_id: str) -> Any:
    """A depth reading's absolute pressure as a ``FluidPressure`` (Pa; variance unknown = 0)."""
    return _store.types[FLUID_PRESSURE](header=_header(t_ns, frame_id), fluid_pressure=reading.pressure_hpa * 100.0, variance=0.0)


Emit = Callable[[str, str, int, Any], None]


class _Channel:
    """Decodes one raw topic's units and emits the exported messages."""

    def __init__(self, robot: str, sensor: str, emit: Emit, stats: ExportStats) -> None:
        self.robot, self.sensor, self.emit, self.stats = robot, sensor, emit, stats
        self.frame_id = f"{robot}/{sensor}"
        self.velodyne = RevolutionAssembler() if sensor == "velodyne" else None
        self.imu = vectornav.VectorNavFramer() if sensor == "imu" else None
        self.dvl = nortek.NortekFramer() if sensor == "dvl" else None
        self.mavlink = mavlink_depth.MavlinkFramer() if sensor == "mavlink" else None
        self._packets: list[bytes] = []
        self._times: list[int] = []

    def feed(self, data: bytes, t_ns: int) -> None:
        r = self.robot
        if self.velodyne is not None:
            if len(data) == PACKET_SIZE:
                self._packets.append(data)
                self._times.append(t_ns)
                if len(self._packets) == VELODYNE_BATCH:
                    self._drain()
            return
        if self.sensor == "oculus":
            msg = decode_message(data)
            if not isinstance(msg, OculusPing):
                self.stats.skip(f"/{r}/oculus/raw")
                return
            try:
                self.emit(f"/{r}/oculus/image", IMAGE, t_ns, sonar_image(msg, t_ns, self.frame_id))
            except DecodeError:
                self.stats.skip(f"/{r}/oculus/raw")
                return
            self.emit(f"/{r}/oculus/axes", FLOAT32_ARRAY, t_ns, sonar_axes(msg))
        elif self.imu is not None:
            for unit in self.imu.feed(data):
                out = _decoded(lambda u: imu_message(vectornav.decode_unit(u), t_ns, self.frame_id), unit)
                self._emit_or_skip(f"/{r}/imu/data", IMU, t_ns, out, f"/{r}/imu/raw")
        elif self.dvl is not None:
            for unit in self.dvl.feed(data):
                rec = nortek.decode_unit(unit)
                out = None if rec is None else dvl_twist(rec, t_ns, self.frame_id)
                self._emit_or_skip(f"/{r}/dvl/twist", TWIST, t_ns, out, f"/{r}/dvl/raw")
        elif self.mavlink is not None:
            for frame in self.mavlink.feed(data):
                reading = _decoded(mavlink_depth.depth_from_frame, frame)
                out = None if reading is None else fluid_pressure(reading, t_ns, f"{r}/depth")
                self._emit_or_skip(f"/{r}/depth/pressure", FLUID_PRESSURE, t_ns, out, f"/{r}/mavlink/raw")

    def _emit_or_skip(self, topic: str, schema: str, t_ns: int, msg: Any | None, raw_topic: str) -> None:
        if msg is None:
            self.stats.skip(raw_topic)
        else:
            self.emit(topic, schema, t_ns, msg)

    def _scan(self, scan: Scan) -> None:
        self.emit(f"/{self.robot}/velodyne/points", POINT_CLOUD2, scan.stamp_ns, point_cloud(scan, self.frame_id))

    def _drain(self) -> None:
        """Decode the buffered packets together (vectorised), emitting the revolutions they complete."""
        if self.velodyne is not None and self._packets:
            for scan in self.velodyne.feed_many(self._packets, self._times):
                self._scan(scan)
        self._packets, self._times = [], []

    def flush(self) -> None:
        if self.velodyne is not None:
            self._drain()
            for scan in self.velodyne.flush():
                self._scan(scan)
            s = self.velodyne.stats
            if s.rejected:
                self.stats.skip(f"/{self.robot}/velodyne/packets", s.rejected)


def _decoded(fn: Callable[[bytes], Any], unit: bytes) -> Any | None:
    try:
        return fn(unit)
    except DecodeError:
        return None


EXPORTED_SENSORS = ("velodyne/packets", "oculus/raw", "imu/raw", "dvl/raw", "mavlink/raw")


def _raw_channel(topic: str) -> tuple[str, str] | None:
    """(robot, sensor) of an exported raw topic, else None."""
    parts = topic.split("/", 2)
    if len(parts) == 3 and parts[0] == "" and parts[2] in EXPORTED_SENSORS:
        return parts[1], parts[2].split("/")[0]
    return None


def export_recording(mission: Path, out: Path, recording: RecordingConfig) -> ExportStats:
    """Decode ``mission``'s raw channels into ``out`` (written to a temporary file, renamed when complete).

    Messages that are not raw units (ground truth, GPS fixes) are copied unchanged; raw channels without a
    decoded form here (``modem/*``, ``velodyne/position``) are left out."""
    src = McapFile(mission)
    stats = ExportStats()
    tmp = out.with_name(out.name + ".partial")
    writer = McapWriter(tmp, config=recording)
    channels: dict[str, int] = {}

    def emit(topic: str, schema: str, t_ns: int, msg: Any) -> None:
        cid = channels.get(topic)
        if cid is None:
            cid = channels[topic] = writer.channel(topic, schema, _store.generate_msgdef(schema, ros_version=2)[0])
        writer.add(cid, t_ns, bytes(_store.serialize_cdr(msg, schema)))
        stats.count(topic)

    try:
        for name, data in src.metadata.items():
            writer.add_metadata(name, data)
        decoders: dict[str, _Channel] = {}
        for it in src.items():
            if it.schema not in RAW_SCHEMAS:
                writer.add(writer.channel(it.topic, it.schema, it.schema_text), it.log_time, it.data)
                stats.count(it.topic)
                continue
            rc = _raw_channel(it.topic)
            if rc is None:
                stats.skip(it.topic)
                continue
            ch = decoders.get(it.topic)
            if ch is None:
                ch = decoders[it.topic] = _Channel(rc[0], rc[1], emit, stats)
            ch.feed(decode_raw(it.schema, it.data)[1], it.log_time)
        for ch in decoders.values():
            ch.flush()
        writer.close()
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)
    return stats
