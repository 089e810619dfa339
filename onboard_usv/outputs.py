"""What a run writes under its output folder (docs/RECORDING.md "Results"), and how it is read back.

``trajectories/<robot>.tum``, ``metrics.json``, ``map.png`` and ``results.mcap`` with derived ROS 2 topics
Foxglove shows: ``/<robot>/path`` (nav_msgs/Path), ``/map/lidar`` and ``/map/sonar`` (PointCloud2) and
``/loop_closures`` (MarkerArray).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_typestore

from drivers.record import McapWriter
from drivers.ros2_schemas import split_ns
from protocol.errors import WaterlineError

_TS = get_typestore(Stores.ROS2_HUMBLE)


@dataclass(frozen=True, slots=True)
class TrajectoryPose:
    """One keyframe pose of a final estimate: stamp (s, UNIX) and x, y, z, yaw in the merged frame."""

    stamp: float
    x: float
    y: float
    z: float
    yaw: float


@dataclass(frozen=True, slots=True)
class ClosureMarker:
    """An accepted (or rejected) inter-robot loop closure drawn between two estimated positions."""

    a: tuple[float, float]
    b: tuple[float, float]
    accepted: bool


def write_tum(path: Path, poses: Sequence[TrajectoryPose], comment: str | None = None) -> None:
    """``t x y z qx qy qz qw`` per line, full precision (repr of floats), after an optional ``#`` comment line."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [] if comment is None else [comment if comment.startswith("#") else f"# {comment}"]
    for p in poses:
        qz, qw = math.sin(p.yaw / 2.0), math.cos(p.yaw / 2.0)
        lines.append(" ".join(repr(float(v)) for v in (p.stamp, p.x, p.y, p.z, 0.0, 0.0, qz, qw)))
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def read_tum(path: Path) -> list[TrajectoryPose]:
    """Read a TUM file (yaw from the quaternion)."""
    if not path.is_file():
        raise WaterlineError(f"{path}: no such trajectory file")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        v = line.split()
        if len(v) != 8:
            raise WaterlineError(f"{path}:{n}: want 8 columns 't x y z qx qy qz qw', got {len(v)}")
        t, x, y, z, qx, qy, qz, qw = (float(a) for a in v)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        out.append(TrajectoryPose(t, x, y, z, yaw))
    return out


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: object) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def timing_summary(samples_ms: Mapping[str, Sequence[float]]) -> dict[str, dict[str, float]]:
    """calls, mean, median, p90, p99 and max ms per module."""
    out = {}
    for k, v in samples_ms.items():
        a = np.asarray(v, dtype=np.float64)
        if a.size:
            out[k] = {"calls": int(a.size), "mean_ms": float(a.mean()), "median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}
    return out


def plot_map(
    path: Path,
    trajectories: Mapping[str, Sequence[TrajectoryPose]],
    lidar_points: NDArray[np.float64],
    sonar_points: Mapping[str, NDArray[np.float64]],
    closures: Sequence[ClosureMarker] = (),
    title: str = "merged estimate",
    truth: Mapping[str, NDArray[np.float64]] | None = None,
) -> None:
    """LiDAR and sonar maps and all trajectories in the merged frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    if len(lidar_points):
        ax.scatter(lidar_points[:, 0], lidar_points[:, 1], s=0.3, c="0.55", label="LiDAR map", rasterized=True)
    colours = plt.get_cmap("tab10")
    robots = sorted(set(trajectories) | set(sonar_points))
    colour = {r: colours(k % 10) for k, r in enumerate(robots)}
    for robot, pts in sorted(sonar_points.items()):
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], s=0.6, color=colour[robot], alpha=0.5, label=f"{robot} sonar", rasterized=True)
    for c in closures:
        ax.plot([c.a[0], c.b[0]], [c.a[1], c.b[1]], color="tab:green" if c.accepted else "tab:red", lw=0.6, alpha=0.7)
    for robot, poses in sorted(trajectories.items()):
        xy = np.array([(p.x, p.y) for p in poses]) if poses else np.zeros((0, 2))
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], "-", color=colour[robot], lw=1.6, label=f"{robot} estimate")
        if truth is not None and robot in truth and len(truth[robot]):
            ax.plot(truth[robot][:, 0], truth[robot][:, 1], "--", color=colour[robot], lw=0.9, alpha=0.8, label=f"{robot} truth")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=7, markerscale=8)
    ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def _header(t_ns: int, frame: str) -> Any:
    sec, nsec = split_ns(t_ns)
    return _TS.types["std_msgs/msg/Header"](stamp=_TS.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame)


def _pose_msg(x: float, y: float, z: float, yaw: float) -> Any:
    t = _TS.types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


def _cloud_msg(t_ns: int, frame: str, pts: NDArray[np.float64]) -> Any:
    t = _TS.types
    xyz = np.zeros((len(pts), 3), dtype=np.float32)
    xyz[:, : pts.shape[1] if len(pts) else 2] = pts[:, :3] if len(pts) else pts
    field = t["sensor_msgs/msg/PointField"]
    return t["sensor_msgs/msg/PointCloud2"](
        header=_header(t_ns, frame),
        height=1,
        width=len(xyz),
        fields=[field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")],
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(xyz),
        data=np.frombuffer(xyz.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def _closure_markers(t_ns: int, frame: str, closures: Sequence[ClosureMarker]) -> Any:
    t = _TS.types
    markers = []
    for ok in (True, False):
        pts = [t["geometry_msgs/msg/Point"](x=float(v[0]), y=float(v[1]), z=0.0) for c in closures if c.accepted == ok for v in (c.a, c.b)]
        markers.append(
            t["visualization_msgs/msg/Marker"](
                header=_header(t_ns, frame),
                ns="accepted" if ok else "rejected",
                id=0 if ok else 1,
                type=5,  # LINE_LIST
                action=0,
                pose=_pose_msg(0.0, 0.0, 0.0, 0.0),
                scale=t["geometry_msgs/msg/Vector3"](x=0.15, y=0.0, z=0.0),
                color=t["std_msgs/msg/ColorRGBA"](r=0.0 if ok else 1.0, g=0.8 if ok else 0.0, b=0.0, a=1.0),
                lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                frame_locked=False,
                points=pts,
                colors=[],
                text="",
                texture_resource="",
                texture=t["sensor_msgs/msg/CompressedImage"](header=_header(t_ns, frame), format="", data=np.zeros(0, dtype=np.uint8)),
                uv_coordinates=[],
                mesh_resource="",
                mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, dtype=np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )
    return t["visualization_msgs/msg/MarkerArray"](markers=markers)


def write_results_mcap(
    path: Path,
    trajectories: Mapping[str, Sequence[TrajectoryPose]],
    lidar_points: NDArray[np.float64],
    sonar_points: Mapping[str, NDArray[np.float64]],
    closures: Sequence[ClosureMarker],
    frame: str = "map",
) -> None:
    """Derived ROS 2 topics of a run, readable in Foxglove, rosbags and the mcap ROS 2 decoder."""
    t_end = max((int(p[-1].stamp * 1e9) for p in trajectories.values() if p), default=0)
    with McapWriter(path) as out:

        def put(topic: str, typename: str, msg: Any, t_ns: int) -> None:
            text, _ = _TS.generate_msgdef(typename, ros_version=2)
            out.add(out.channel(topic, typename, text), t_ns, bytes(_TS.serialize_cdr(msg, typename)))

        path_t = _TS.types["nav_msgs/msg/Path"]
        ps_t = _TS.types["geometry_msgs/msg/PoseStamped"]
        for robot, poses in sorted(trajectories.items()):
            stamped = [ps_t(header=_header(int(p.stamp * 1e9), frame), pose=_pose_msg(p.x, p.y, p.z, p.yaw)) for p in poses]
            for p in poses:
                put(f"/{robot}/pose", "geometry_msgs/msg/PoseStamped", ps_t(header=_header(int(p.stamp * 1e9), frame), pose=_pose_msg(p.x, p.y, p.z, p.yaw)), int(p.stamp * 1e9))
            put(f"/{robot}/path", "nav_msgs/msg/Path", path_t(header=_header(t_end, frame), poses=stamped), t_end)
        put("/map/lidar", "sensor_msgs/msg/PointCloud2", _cloud_msg(t_end, frame, lidar_points), t_end)
        for robot, pts in sorted(sonar_points.items()):
            put(f"/map/sonar/{robot}", "sensor_msgs/msg/PointCloud2", _cloud_msg(t_end, frame, pts), t_end)
        put("/loop_closures", "visualization_msgs/msg/MarkerArray", _closure_markers(t_end, frame, closures), t_end)
