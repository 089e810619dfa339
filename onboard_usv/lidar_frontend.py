"""The USV's LiDAR front end: VLP-32C packets and VN-100 attitude in, keyframes with their LiDAR submaps out.

packets -> revolutions -> body frame -> levelled, waterline-cropped scans -> KISS-ICP -> keyframes, each with a
2-D slice near the waterline of the points on voxels confirmed static (moving boats left out); the newest
keyframe's submap stacks the slices of the ``submaps.lidar_window`` keyframes before it. The LiDAR's height above
the water is its extrinsic's z: a USV's body origin lies on the water plane (docs/RECORDING.md).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from drivers import vectornav
from drivers.source import RawMessage, RobotInfo
from drivers.topics import IMU_RAW, VELODYNE_PACKETS
from drivers.velodyne import RevolutionAssembler, Scan
from onboard_usv.config import LidarPreprocessConfig, UsvConfig
from onboard_usv.gyro_heading import GyroYaw, fuse_step
from onboard_usv.lidar_odometry import LidarOdometry
from onboard_usv.lidar_preprocess import preprocess_scan, waterline_slice
from onboard_usv.submaps import Submap, build_submap, voxel_downsample_2d
from protocol.geometry import Extrinsic, FloatArray, Pose2, se2_between, se2_compose
from protocol.keyframes import KeyframeSelector
from protocol.timings import Timings

log = logging.getLogger(__name__)


@dataclass(slots=True)
class UsvKeyframe:
    """One LiDAR keyframe: its odometry pose, the voxelised waterline slice kept for the map, the compass yaw
    (ENU) of the body when the USV has an IMU, the submap loop closure matches against, and the sigmas (x, y m,
    theta rad) of the odometry step from the previous keyframe (theta fused with the gyro's)."""

    index: int
    stamp: float
    odom: Pose2
    map_points: FloatArray
    heading: float | None
    submap: Submap
    step_sigmas: tuple[float, float, float]


def lidar_preprocess_config(robot: str, info: RobotInfo, cfg: LidarPreprocessConfig) -> LidarPreprocessConfig:
    """The pre-processing config with the LiDAR's height above water taken from the recording's extrinsic.

    The body origin of a USV lies on the water plane, so the extrinsic's z is the height; a configured
    ``lidar_height_m`` is only used without an extrinsic, and a disagreeing one is reported.
    """
    key = f"{robot}.velodyne"
    if key not in info.extrinsics:
        return cfg
    z = info.extrinsics[key].z
    if "lidar_height_m" in cfg.model_fields_set and not math.isclose(cfg.lidar_height_m, z, abs_tol=1e-3):
        log.warning(
            "%s: lidar_preprocess.lidar_height_m is %.3f m but the %s extrinsic puts the LiDAR %.3f m above the "
            "water plane (the USV's body origin); using the extrinsic",
            robot,
            cfg.lidar_height_m,
            key,
            z,
        )
    return cfg.model_copy(update={"lidar_height_m": z})


def to_body_axes(scan: Scan, e: Extrinsic) -> Scan:
    """Sensor-frame points turned into the body's axes by the mounting rotation, still about the sensor (its
    offset from the body origin is applied by levelling, after the hull's roll and pitch)."""
    if (e.roll, e.pitch, e.yaw) == (0.0, 0.0, 0.0):
        return scan
    pts = scan.points.copy()
    pts[:, :3] = (pts[:, :3].astype(np.float64) @ e.rotation().T).astype(pts.dtype)
    return dataclasses.replace(scan, points=pts)


class LidarFrontEnd:
    """``feed`` the USV's ``velodyne/packets`` and ``imu/raw`` units; it returns the keyframes they complete."""

    def __init__(self, robot: str, info: RobotInfo, cfg: UsvConfig, timings: Timings) -> None:
        self.cfg = cfg
        self.timings = timings
        self.assembler = RevolutionAssembler(cfg.velodyne)
        self.lidar_extrinsic = info.extrinsic(robot, "velodyne")
        self.imu_extrinsic = info.extrinsic(robot, "imu")
        self.preprocess_cfg = lidar_preprocess_config(robot, info, cfg.lidar_preprocess)
        self.odometry = LidarOdometry(cfg.odometry)
        self.selector = KeyframeSelector(cfg.keyframes)
        self.keyframes: list[UsvKeyframe] = []
        self.scans = 0
        # full-resolution slices of the newest keyframes only: what the next submap needs
        self._recent_slices: deque[FloatArray] = deque(maxlen=cfg.submaps.lidar_window + 1)
        self._roll_pitch = (0.0, 0.0)
        self._heading: float | None = None
        self.gyro = GyroYaw(cfg.odometry.gyro_max_gap_s, cfg.odometry.compass_time_constant_s)
        # at the last keyframe: the LiDAR odometry's pose, the gyro's (angle, run), the time both refer to
        self._last_step: tuple[Pose2, tuple[float, int] | None, float] | None = None
        self._packets: list[bytes] = []
        self._packet_times: list[int] = []

    def feed(self, msg: RawMessage) -> list[UsvKeyframe]:
        channel = msg.channel
        if channel == VELODYNE_PACKETS:
            # packets are decoded in small batches (vectorised); a batch spans ~20 ms of a 100 ms revolution
            self._packets.append(msg.data)
            self._packet_times.append(msg.log_time)
            if len(self._packets) >= self.cfg.velodyne_batch:
                return self._decode_packets()
        elif channel == IMU_RAW:
            rec = vectornav.decode_unit(msg.data)
            att = vectornav.attitude_from(rec) if rec is not None else None
            if att is not None:
                body = vectornav.body_attitude(att, self.imu_extrinsic)
                self._roll_pitch = (body.roll, body.pitch)
                self._heading = body.yaw
                if body.angular_rate is not None and self.cfg.odometry.gyro_heading:
                    self.gyro.feed(msg.log_time * 1e-9, body.roll, body.pitch, body.yaw, body.angular_rate)
        return []

    def finish(self) -> list[UsvKeyframe]:
        """End of input: the keyframes of the packets still buffered."""
        return self._decode_packets() if self._packets else []

    def _decode_packets(self) -> list[UsvKeyframe]:
        packets, times = self._packets, self._packet_times
        self._packets, self._packet_times = [], []
        return [kf for scan in self.assembler.feed_many(packets, times) if (kf := self._scan(scan)) is not None]

    def _scan(self, scan: Scan) -> UsvKeyframe | None:
        t0 = time.perf_counter()
        mount_xy_m = (self.lidar_extrinsic.x, self.lidar_extrinsic.y)
        scan = preprocess_scan(to_body_axes(scan, self.lidar_extrinsic), *self._roll_pitch, self.preprocess_cfg, mount_xy_m)
        pose4 = self.odometry.register(scan)
        # the time the pose, and so a keyframe made of it, refers to: the scan's last point (LidarOdometry.register)
        pose_after_s = float(scan.points[:, 5].max()) if len(scan.points) else 0.0
        self.timings.add("lidar_odometry", (time.perf_counter() - t0) * 1e3)
        self.scans += 1
        lidar = (float(pose4[0, 3]), float(pose4[1, 3]), math.atan2(pose4[1, 0], pose4[0, 0]))
        stamp = scan.stamp_ns * 1e-9 + pose_after_s
        if not self.selector.offer(stamp, lidar):
            return None
        odom, step_sigmas = self._gyro_aided(lidar, stamp)
        static = scan.points[self.odometry.static_mask(scan.points, pose4, scan.stamp_ns)]
        cut = waterline_slice(static, self.preprocess_cfg.h_max_m).astype(np.float64)
        self._recent_slices.append(cut)
        slices = list(self._recent_slices)
        poses = [k.odom for k in self.keyframes[len(self.keyframes) + 1 - len(slices) :]] + [odom]
        cell = self.cfg.submaps.cell_m
        submap = build_submap(poses, slices, len(slices) - 1, self.cfg.submaps.lidar_window, cell)
        kf = UsvKeyframe(len(self.keyframes), stamp, odom, voxel_downsample_2d(cut, cell), self._heading, submap, step_sigmas)
        self.keyframes.append(kf)
        return kf

    def _gyro_aided(self, lidar: Pose2, t_s: float) -> tuple[Pose2, tuple[float, float, float]]:
        """The keyframe's odometry pose and its step's sigmas: the previous pose composed with the LiDAR odometry's
        step (``graph.odometry_sigmas``), its heading change fused with the gyro's over the same step (the poses
        refer to ``t_s``) when both ends lie in one run of rate samples."""
        sx, sy, stheta = self.cfg.graph.odometry_sigmas
        gyro = self.gyro.angle_at(t_s)
        last, self._last_step = self._last_step, (lidar, gyro, t_s)
        if last is None:  # the first keyframe
            return lidar, (sx, sy, stheta)
        step = se2_between(last[0], lidar)
        if gyro is not None and last[1] is not None and gyro[1] == last[1][1]:
            sigma = math.radians(self.cfg.odometry.gyro_bias_deg_per_h / 3600.0) * max(t_s - last[2], 0.0)
            step, stheta = fuse_step(step, gyro[0] - last[1][0], stheta, sigma)
        return se2_compose(self.keyframes[-1].odom, step), (sx, sy, stheta)

    def held_bytes(self) -> dict[str, int]:
        """Bytes of point data held, by store."""
        return {**keyframe_bytes(self.keyframes), "usv_recent_slices": int(sum(a.nbytes for a in self._recent_slices))}


def keyframe_bytes(keyframes: Iterable[UsvKeyframe]) -> dict[str, int]:
    """Bytes of point data the keyframes hold: their submaps and their slices kept for the map."""
    submaps = map_points = 0
    for k in keyframes:
        submaps, map_points = submaps + k.submap.nbytes, map_points + k.map_points.nbytes
    return {"usv_submaps": int(submaps), "usv_map_points": int(map_points)}
