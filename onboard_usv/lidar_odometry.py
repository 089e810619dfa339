"""LiDAR odometry: the KISS-ICP library, one revolution at a time, with a local map of fixed structure only.

``StaticKissICP`` is KISS-ICP's own ``KissICP.register_frame`` with two changes: the points added to the local map
are those of voxels confirmed static (:mod:`onboard_usv.static_voxels`), so moving boats neither enter the map nor
drag the registration along with them; and the motion that predicts and deskews each scan can be the scan-to-scan
motions averaged over ``motion_time_constant_s`` instead of the last one (``smoothed_motion``). Until the first
voxels are confirmed (``static_confirm_s`` after the first scan) the map takes every point, as plain KISS-ICP's;
those points stay until KISS-ICP drops them for distance. Clearing them then would leave only the confirmed part of
the view (10 s behind it): along a straight seawall that starves the registration of everything that holds it
along the wall.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig
from kiss_icp.kiss_icp import KissICP
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from drivers.velodyne import Scan
from onboard_usv.config import LidarOdometryConfig
from onboard_usv.static_voxels import BoolArray, StaticVoxels


def kiss_config(cfg: LidarOdometryConfig) -> KISSConfig:
    """The KISS-ICP configuration for our settings."""
    return KISSConfig(
        data=DataConfig(max_range=cfg.max_range_m, min_range=cfg.min_range_m, deskew=cfg.deskew),
        mapping=MappingConfig(voxel_size=cfg.voxel_size_m, max_points_per_voxel=cfg.max_points_per_voxel),
        adaptive_threshold=AdaptiveThresholdConfig(initial_threshold=cfg.initial_threshold_m, min_motion_th=cfg.min_motion_m),
        registration=RegistrationConfig(
            max_num_iterations=cfg.max_num_iterations,
            convergence_criterion=cfg.convergence_criterion,
            max_num_threads=cfg.max_num_threads,
        ),
    )


class StaticKissICP:
    """KISS-ICP's ``KissICP.register_frame`` with the local map's update limited to the points of voxels ``static``
    has confirmed (every point when ``static`` is None) and the scans predicted and deskewed by the scan-to-scan
    motion averaged over ``motion_time_constant_s`` (0: the last one, as KISS-ICP); ``kiss`` is the library's object
    whose parts it runs."""

    def __init__(self, config: KISSConfig, static: StaticVoxels | None, motion_time_constant_s: float) -> None:
        self.kiss: Any = KissICP(config)
        self.static = static
        self.bootstrap = True  # nothing confirmed yet: the map takes every point, as plain KISS-ICP's
        self.motion_time_constant_s = motion_time_constant_s
        self.motion: NDArray[np.float64] = np.eye(4)  # the 4x4 motion per scan that predicts the next one
        self._last_stamp_s: float | None = None

    def register_frame(self, frame: NDArray[np.float64], timestamps: NDArray[np.float64], stamp_s: float) -> None:
        """Register one frame (points, per-point times in [0, 1]) taken at ``stamp_s`` (s)."""
        k = self.kiss
        deskewed = k.preprocessor.preprocess(frame, timestamps, self.motion)
        source, frame_downsample = k.voxelize(deskewed)
        sigma = k.adaptive_threshold.get_threshold()
        initial_guess = k.last_pose @ self.motion
        new_pose = k.registration.align_points_to_map(
            points=source,
            voxel_map=k.local_map,
            initial_guess=initial_guess,
            max_correspondance_distance=3 * sigma,
            kernel=sigma,
        )
        k.adaptive_threshold.update_model_deviation(np.linalg.inv(initial_guess) @ new_pose)
        if self.static is not None:
            self.static.observe(transform(frame, new_pose), stamp_s)
            keep = self.static.confirmed(transform(frame_downsample, new_pose), stamp_s)
            self.bootstrap = self.bootstrap and not keep.any()
            if not self.bootstrap:
                frame_downsample = frame_downsample[keep]
        k.local_map.update(frame_downsample, new_pose)
        k.last_delta = np.linalg.inv(k.last_pose) @ new_pose
        k.last_pose = new_pose
        self.motion = self._next_motion(k.last_delta, stamp_s)

    def _next_motion(self, latest: NDArray[np.float64], stamp_s: float) -> NDArray[np.float64]:
        last, self._last_stamp_s = self._last_stamp_s, stamp_s
        if self.motion_time_constant_s <= 0.0 or last is None:
            return latest
        return smoothed_motion(self.motion, latest, 1.0 - math.exp(-max(stamp_s - last, 0.0) / self.motion_time_constant_s))


def smoothed_motion(previous: NDArray[np.float64], latest: NDArray[np.float64], weight: float) -> NDArray[np.float64]:
    """The 4x4 motion ``weight`` (in [0, 1]) of the way from ``previous`` to ``latest``: translation linearly,
    rotation along the geodesic between the two."""
    out = np.eye(4)
    r0 = Rotation.from_matrix(previous[:3, :3])
    out[:3, :3] = (r0 * Rotation.from_rotvec(weight * (r0.inv() * Rotation.from_matrix(latest[:3, :3])).as_rotvec())).as_matrix()
    out[:3, 3] = (1.0 - weight) * previous[:3, 3] + weight * latest[:3, 3]
    return out


def transform(xyz: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) points through a 4x4 pose."""
    return np.asarray(xyz @ pose[:3, :3].T + pose[:3, 3], dtype=np.float64)


class LidarOdometry:
    """Feed scans in order; each ``register`` returns the 4x4 pose of that scan's frame in the first scan's frame.

    ``timings_s`` holds the wall time of every registration.
    """

    def __init__(self, cfg: LidarOdometryConfig | None = None) -> None:
        self.config = cfg or LidarOdometryConfig()
        c = self.config
        static = (
            StaticVoxels(
                c.voxel_size_m,
                c.static_confirm_s,
                c.static_gap_s,
                c.max_range_m,
                margin_m=c.static_face_margin_voxels * c.voxel_size_m,
            )
            if c.static_confirm_s > 0
            else None
        )
        self._kiss = StaticKissICP(kiss_config(c), static, c.motion_time_constant_s)
        self.timings_s: list[float] = []

    @property
    def pose(self) -> NDArray[np.float64]:
        """The latest 4x4 pose (identity before the first scan)."""
        return np.array(self._kiss.kiss.last_pose, dtype=np.float64)

    @property
    def map_points(self) -> NDArray[np.float64]:
        """(N, 3) points of KISS-ICP's local map, in the odometry frame."""
        return np.asarray(self._kiss.kiss.local_map.point_cloud(), dtype=np.float64)

    def register(self, scan: Scan) -> NDArray[np.float64]:
        """Register one scan (per-point times used for deskewing); return its 4x4 pose at the time of its last
        point (KISS-ICP deskews a scan to the end of the span its times cover)."""
        t0 = time.perf_counter()
        xyz = np.ascontiguousarray(scan.points[:, :3], dtype=np.float64)
        times = scan.points[:, 5].astype(np.float64) if scan.points.shape[1] > 5 else np.zeros(len(xyz))
        span = float(times.max() - times.min()) if len(times) else 0.0
        normalised = (times - times.min()) / span if span > 0 else np.zeros_like(times)  # KISS-ICP wants [0, 1]
        self._kiss.register_frame(xyz, normalised, scan.stamp_ns * 1e-9)
        self.timings_s.append(time.perf_counter() - t0)
        return self.pose

    def static_mask(self, xyz: NDArray[np.floating], pose: NDArray[np.float64], stamp_ns: int) -> BoolArray:
        """(N,) True for the points (scan frame, placed by the 4x4 ``pose``) on voxels confirmed static at the
        scan's time; all True when the filter is off or nothing is confirmed yet (the map's first seconds)."""
        static = self._kiss.static
        if static is None or self._kiss.bootstrap:
            return np.ones(len(xyz), dtype=bool)
        return static.confirmed(transform(np.asarray(xyz[:, :3], dtype=np.float64), pose), stamp_ns * 1e-9)
