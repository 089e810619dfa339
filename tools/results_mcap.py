"""The estimate as ROS 2 messages, snapshot by snapshot: written to ``results.mcap`` and served to a live view.

Every snapshot (``outputs.snapshot_s`` of log time, and once at the end) publishes, in frame ``map``:

- ``/tf`` (tf2_msgs/TFMessage): ``map -> <robot>/base_link`` at every keyframe not yet published; an AUV not
  (yet) merged is in its own frame, ``<robot>/own -> <robot>/base_link``, and once it merges its whole history
  follows in ``map``; ``/tf_static`` once: the sensor extrinsics ``<robot>/base_link -> <robot>/<sensor>`` of the
  recording;
- ``/<robot>/path`` (nav_msgs/Path): the current estimate of each robot, AUV poses at -depth;
- ``/map/lidar`` and ``/map/sonar/<auv>`` (sensor_msgs/PointCloud2, x y z rgba): the LiDAR map at z = 0 and each
  AUV's sonar contacts at its keyframes' depth, one colour per robot;
- ``/loop_closures`` (visualization_msgs/MarkerArray): gated closures, kept ones green, rejected red;
- ``/stats/<auv>`` and ``/stats/link`` (``waterline_msgs/msg/AuvStats``, ``waterline_msgs/msg/LinkUse``): messages,
  keyframes and closures per AUV, frames and bytes heard on the modem, for plots.

The final snapshot adds ``/<robot>/odom`` (nav_msgs/Odometry, one per keyframe of the final estimate, header
stamp = keyframe time) for evo. ``ResultsMcap`` writes to a temporary
name and renames to ``results.mcap`` when closed; ``LiveView`` (tools.live_view) serves the same messages.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from drivers.record import McapWriter
from drivers.ros2_schemas import split_ns
from drivers.source import RawMessage, RobotInfo
from drivers.topics import MODEM_RX
from onboard_usv.outputs import ClosureMarker
from onboard_usv.pipeline import UsvResult
from protocol.geometry import FloatArray
from protocol.trajectory import Trajectory
from tools.config import OutputsConfig
from tools.estimate_view import EstimateView, estimate_view
from tools.foxglove.render import CLOUD_POINT

log = logging.getLogger(__name__)

MAP_FRAME = "map"
AUV_STATS = "waterline_msgs/msg/AuvStats"
LINK_USE = "waterline_msgs/msg/LinkUse"
_AUV_STATS_MSG = """builtin_interfaces/Time stamp
string robot
bool merged
uint32 messages_received
uint32 keyframes_received
uint32 closures_gated
uint32 closures_kept
uint64 link_bytes_sent
uint32 link_frames_sent
uint32 link_frames_delivered
"""
_LINK_USE_MSG = """builtin_interfaces/Time stamp
uint32 frames_heard
uint64 bytes_heard
uint32 frames_accepted
uint32 frames_rejected
uint32 messages
"""
# One colour per robot (tab10), RGBA 0..1: the USV first, then the AUVs in order.
_PALETTE = [
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
]


def _typestore() -> Any:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(_AUV_STATS_MSG, AUV_STATS) | get_types_from_msg(_LINK_USE_MSG, LINK_USE))
    return ts


_TS = _typestore()
_T = _TS.types


@dataclass(frozen=True, slots=True)
class RosMessage:
    """One serialised message: topic, type name, its ros2msg definition, CDR bytes, log time (ns)."""

    topic: str
    typename: str
    msgdef: str
    cdr: bytes
    log_time: int


class MessageOut(Protocol):
    """Where snapshot messages go: an MCAP file or a live WebSocket."""

    def put(self, msg: RosMessage) -> None: ...

    def close(self) -> None: ...


def _msg(topic: str, typename: str, msg: Any, t_ns: int) -> RosMessage:
    text, _ = _TS.generate_msgdef(typename, ros_version=2)
    return RosMessage(topic, typename, text, bytes(_TS.serialize_cdr(msg, typename)), t_ns)


def _time(t_ns: int) -> Any:
    sec, nsec = split_ns(t_ns)
    return _T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def _header(t_ns: int, frame: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=_time(t_ns), frame_id=frame)


def _quat(roll: float, pitch: float, yaw: float) -> Any:
    """The quaternion of extrinsic x-y-z (roll, pitch, yaw) rotations, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return _T["geometry_msgs/msg/Quaternion"](
        x=sr * cp * cy - cr * sp * sy,
        y=cr * sp * cy + sr * cp * sy,
        z=cr * cp * sy - sr * sp * cy,
        w=cr * cp * cy + sr * sp * sy,
    )


@dataclass(frozen=True, slots=True)
class _At:
    """One pose of a trajectory, as the messages need it."""

    stamp: float
    x: float
    y: float
    z: float
    yaw: float


def _poses(tr: Trajectory) -> list[_At]:
    return [
        _At(float(t), float(x), float(y), float(z), float(yaw))
        for t, (x, y, z), yaw in zip(tr.stamp, tr.xyz, tr.yaw, strict=True)
    ]


def _pose(p: _At) -> Any:
    return _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=p.x, y=p.y, z=p.z), orientation=_quat(0.0, 0.0, p.yaw)
    )


def _transform(t_ns: int, parent: str, child: str, xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> Any:
    return _T["geometry_msgs/msg/TransformStamped"](
        header=_header(t_ns, parent),
        child_frame_id=child,
        transform=_T["geometry_msgs/msg/Transform"](
            translation=_T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]), rotation=_quat(*rpy)
        ),
    )


def base_link(robot: str) -> str:
    return f"{robot}/base_link"


def frame_of(view: EstimateView, robot: str) -> str:
    """``map`` for robots in the merged frame; ``<robot>/own`` (the AUV's own start frame) for one not merged."""
    return MAP_FRAME if robot in view.merged else f"{robot}/own"


def _cloud(t_ns: int, frame: str, pts: NDArray[np.float64], rgb: tuple[float, float, float]) -> Any:
    """x y z (float32) and rgba (uint32 packed, as Foxglove and RViz read it) per point."""
    n = len(pts)
    rec = np.zeros(n, dtype=CLOUD_POINT)
    if n:
        rec["x"], rec["y"] = pts[:, 0], pts[:, 1]
        rec["z"] = pts[:, 2] if pts.shape[1] > 2 else 0.0
    r, g, b = (int(round(c * 255)) for c in rgb)
    rec["rgba"] = (r << 24) | (g << 16) | (b << 8) | 255
    field_t = _T["sensor_msgs/msg/PointField"]
    fields = [field_t(name=n_, offset=4 * i, datatype=7, count=1) for i, n_ in enumerate("xyz")]
    fields.append(field_t(name="rgba", offset=12, datatype=6, count=1))
    return _T["sensor_msgs/msg/PointCloud2"](
        header=_header(t_ns, frame),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * n,
        data=np.frombuffer(rec.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def _markers(t_ns: int, closures: Sequence[ClosureMarker], auv_z: Sequence[float]) -> Any:
    """Kept closures green, rejected red: lines from the AUV keyframe (at its depth) to the USV keyframe."""
    markers = []
    pt = _T["geometry_msgs/msg/Point"]
    for ok in (True, False):
        pts = [
            p
            for c, z in zip(closures, auv_z, strict=True)
            if c.accepted == ok
            for p in (pt(x=float(c.a[0]), y=float(c.a[1]), z=float(z)), pt(x=float(c.b[0]), y=float(c.b[1]), z=0.0))
        ]
        markers.append(
            _T["visualization_msgs/msg/Marker"](
                header=_header(t_ns, MAP_FRAME),
                ns="accepted" if ok else "rejected",
                id=0 if ok else 1,
                type=5,  # LINE_LIST
                action=0,
                pose=_pose(_At(0.0, 0.0, 0.0, 0.0, 0.0)),
                scale=_T["geometry_msgs/msg/Vector3"](x=0.15, y=0.0, z=0.0),
                color=_T["std_msgs/msg/ColorRGBA"](r=0.0 if ok else 1.0, g=0.8 if ok else 0.0, b=0.0, a=1.0),
                lifetime=_T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                frame_locked=False,
                points=pts,
                colors=[],
                text="",
                texture_resource="",
                texture=_T["sensor_msgs/msg/CompressedImage"](
                    header=_header(t_ns, MAP_FRAME), format="", data=np.zeros(0, dtype=np.uint8)
                ),
                uv_coordinates=[],
                mesh_resource="",
                mesh_file=_T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, dtype=np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )
    return _T["visualization_msgs/msg/MarkerArray"](markers=markers)


def _odometry(p: _At, robot: str, frame: str) -> Any:
    cov = np.zeros(36, dtype=np.float64)
    zero = _T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return _T["nav_msgs/msg/Odometry"](
        header=_header(int(round(p.stamp * 1e9)), frame),
        child_frame_id=base_link(robot),
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(p), covariance=cov),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](
            twist=_T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov.copy()
        ),
    )


@dataclass(slots=True)
class LinkUse:
    """Modem frames the USV heard so far (counted from every ``/<usv>/modem/rx`` unit)."""

    frames: int = 0
    bytes: int = 0


@dataclass
class SnapshotPublisher:
    """Turns ``UsvResult`` snapshots into ROS 2 messages for every ``MessageOut``; remembers what ``/tf`` holds."""

    info: RobotInfo
    cfg: OutputsConfig
    outs: list[MessageOut]
    _tf_until: dict[str, float] = field(default_factory=dict)
    _tf_frame: dict[str, str] = field(default_factory=dict)
    _static_sent: bool = False
    _contacts: dict[tuple[str, int], FloatArray] = field(default_factory=dict)  # AUV keyframes' filtered contacts
    last_ns: int | None = None

    def _colour(self, robot: str, usv: str, auvs: Sequence[str]) -> tuple[float, float, float]:
        order = [usv, *sorted(a for a in auvs)]
        return _PALETTE[order.index(robot) % len(_PALETTE)] if robot in order else _PALETTE[-1]

    def _put(self, msgs: Sequence[RosMessage]) -> None:
        for m in msgs:
            for o in self.outs:
                o.put(m)

    def snapshot(
        self,
        res: UsvResult,
        t_ns: int,
        link: LinkUse,
        link_stats: Mapping[str, Mapping[str, int]] | None = None,
        *,
        final: bool = False,
    ) -> EstimateView:
        """Publish the estimate ``res`` at log time ``t_ns`` (never before the previous snapshot)."""
        t_ns = max(t_ns, self.last_ns or 0)
        self.last_ns = t_ns
        view = estimate_view(res, self.cfg, self._contacts)
        self._put(self.messages(view, res, t_ns, link, link_stats or {}, final=final))
        return view

    def messages(
        self,
        view: EstimateView,
        res: UsvResult,
        t_ns: int,
        link: LinkUse,
        link_stats: Mapping[str, Mapping[str, int]],
        *,
        final: bool,
    ) -> list[RosMessage]:
        auvs = list(res.auv_keyframes)
        out: list[RosMessage] = []
        if not self._static_sent:
            self._static_sent = True
            tfs = [
                _transform(
                    t_ns, base_link(key.split(".", 1)[0]), "/".join(key.split(".", 1)), (e.x, e.y, e.z), (e.roll, e.pitch, e.yaw)
                )
                for key, e in sorted(self.info.extrinsics.items())
                if "." in key
            ]
            out.append(_msg("/tf_static", "tf2_msgs/msg/TFMessage", _T["tf2_msgs/msg/TFMessage"](transforms=tfs), t_ns))
        robots = sorted(view.trajectories)
        tfs = []
        for robot in robots:
            if self._tf_frame.get(robot) != frame_of(view, robot):  # merged since: its whole history, in map
                self._tf_frame[robot] = frame_of(view, robot)
                self._tf_until.pop(robot, None)
            since = self._tf_until.get(robot, -math.inf)
            new = [p for p in _poses(view.trajectories[robot]) if p.stamp > since]
            tfs += [
                _transform(int(round(p.stamp * 1e9)), frame_of(view, robot), base_link(robot), (p.x, p.y, p.z), (0.0, 0.0, p.yaw))
                for p in new
            ]
            if new:
                self._tf_until[robot] = new[-1].stamp
        if tfs:
            tfs.sort(key=lambda m: (m.header.stamp.sec, m.header.stamp.nanosec))
            out.append(_msg("/tf", "tf2_msgs/msg/TFMessage", _T["tf2_msgs/msg/TFMessage"](transforms=tfs), t_ns))
        ps = _T["geometry_msgs/msg/PoseStamped"]
        for robot in robots:
            frame = frame_of(view, robot)
            poses = [
                ps(header=_header(int(round(p.stamp * 1e9)), frame), pose=_pose(p)) for p in _poses(view.trajectories[robot])
            ]
            out.append(
                _msg(
                    f"/{robot}/path", "nav_msgs/msg/Path", _T["nav_msgs/msg/Path"](header=_header(t_ns, frame), poses=poses), t_ns
                )
            )
        out.append(
            _msg(
                "/map/lidar",
                "sensor_msgs/msg/PointCloud2",
                _cloud(t_ns, MAP_FRAME, view.lidar_map, self._colour(res.usv, res.usv, auvs)),
                t_ns,
            )
        )
        for robot in auvs:
            out.append(
                _msg(
                    f"/map/sonar/{robot}",
                    "sensor_msgs/msg/PointCloud2",
                    _cloud(t_ns, frame_of(view, robot), view.sonar_points[robot], self._colour(robot, res.usv, auvs)),
                    t_ns,
                )
            )
        out.append(
            _msg("/loop_closures", "visualization_msgs/msg/MarkerArray", _markers(t_ns, view.markers, view.marker_z), t_ns)
        )
        for robot in auvs:
            ls = link_stats.get(robot, {})
            out.append(
                _msg(
                    f"/stats/{robot}",
                    AUV_STATS,
                    _T[AUV_STATS](
                        stamp=_time(t_ns),
                        robot=robot,
                        merged=robot in view.merged,
                        messages_received=res.chains.messages.get(robot, 0),
                        keyframes_received=len(res.auv_keyframes[robot]),
                        closures_gated=res.gated.get(robot, 0),
                        closures_kept=len(res.kept.get(robot, [])),
                        link_bytes_sent=ls.get("bytes_sent", 0),
                        link_frames_sent=ls.get("sent", 0),
                        link_frames_delivered=ls.get("delivered", 0),
                    ),
                    t_ns,
                )
            )
        fs = res.frames
        out.append(
            _msg(
                "/stats/link",
                LINK_USE,
                _T[LINK_USE](
                    stamp=_time(t_ns),
                    frames_heard=link.frames,
                    bytes_heard=link.bytes,
                    frames_accepted=fs.accepted,
                    frames_rejected=fs.rejected,
                    messages=fs.messages,
                ),
                t_ns,
            )
        )
        if final:
            for robot in robots:
                out += [
                    _msg(f"/{robot}/odom", "nav_msgs/msg/Odometry", _odometry(p, robot, frame_of(view, robot)), t_ns)
                    for p in _poses(view.trajectories[robot])
                ]
        return out

    def close(self) -> None:
        for o in self.outs:
            o.close()


class ResultsMcap:
    """A ``MessageOut`` into ``<path>.part``, renamed to ``path`` on ``close`` (readable in Foxglove, rosbags, mcap)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._part = path.with_name(path.name + ".part")
        self._out = McapWriter(self._part)

    def put(self, msg: RosMessage) -> None:
        self._out.add(self._out.channel(msg.topic, msg.typename, msg.msgdef), msg.log_time, msg.cdr)

    def close(self) -> None:
        self._out.close()
        if self._part.exists():
            os.replace(self._part, self.path)


class Snapshots:
    """A run-loop ``Sink`` that publishes ``result()`` every ``outputs.snapshot_s`` of the USV's log time (its
    own units' clock; longer apart once the estimate outgrows ``outputs.snapshot_poses``) and counts the modem
    frames the USV hears; ``finish(res)`` publishes the final state and closes the outputs."""

    def __init__(
        self,
        usv: str,
        result: Callable[[], UsvResult],
        publisher: SnapshotPublisher,
        link_stats: Callable[[], Mapping[str, Mapping[str, int]]] | None = None,
    ) -> None:
        self.usv = usv
        self.result = result
        self.publisher = publisher
        self.link_stats = link_stats or dict
        self.link = LinkUse()
        self._period_ns = int(round(publisher.cfg.snapshot_s * 1e9))
        self._next_ns: int | None = None
        self.last_ns: int | None = None  # the USV's latest log time

    def write(self, msg: RawMessage) -> None:
        if msg.robot != self.usv:
            return
        self.last_ns = msg.log_time
        if msg.channel == MODEM_RX:
            self.link.frames += 1
            self.link.bytes += len(msg.data)
        if self._next_ns is None:
            self._next_ns = msg.log_time + self._period_ns
        elif msg.log_time >= self._next_ns:
            view = self.publisher.snapshot(self.result(), msg.log_time, self.link, self.link_stats())
            self._next_ns = msg.log_time + self.period_ns(sum(len(t.stamp) for t in view.trajectories.values()))

    def period_ns(self, poses: int) -> int:
        """Log time to the next snapshot after one of ``poses`` keyframe poses: ``outputs.snapshot_s``, stretched in
        proportion beyond ``outputs.snapshot_poses``."""
        return int(round(self._period_ns * max(1.0, poses / self.publisher.cfg.snapshot_poses)))

    def finish(self, res: UsvResult, t_ns: int) -> EstimateView:
        try:
            return self.publisher.snapshot(res, t_ns, self.link, self.link_stats(), final=True)
        finally:
            self.publisher.close()

    def close(self) -> None:
        """Closing as a sink does nothing: the run's outputs call ``finish`` with the final result."""
