"""LiDAR odometry: a thin wrapper over the KISS-ICP library, one revolution at a time."""

from __future__ import annotations

import time

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig
from kiss_icp.kiss_icp import KissICP
from numpy.typing import NDArray

from drivers.velodyne import Scan
from onboard_usv.config import LidarOdometryConfig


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


class LidarOdometry:
    """Feed scans in order; each ``register`` returns the 4x4 pose of that scan's frame in the first scan's frame.

    ``timings_s`` holds the wall time of every registration.
    """

    def __init__(self, cfg: LidarOdometryConfig | None = None) -> None:
        self.config = cfg or LidarOdometryConfig()
        self._kiss = KissICP(kiss_config(self.config))
        self.timings_s: list[float] = []

    @property
    def pose(self) -> NDArray[np.float64]:
        """The latest 4x4 pose (identity before the first scan)."""
        return np.array(self._kiss.last_pose, dtype=np.float64)

    def register(self, scan: Scan) -> NDArray[np.float64]:
        """Register one scan (per-point times used for deskewing); return its 4x4 pose."""
        t0 = time.perf_counter()
        xyz = np.ascontiguousarray(scan.points[:, :3], dtype=np.float64)
        times = scan.points[:, 5].astype(np.float64) if scan.points.shape[1] > 5 else np.zeros(len(xyz))
        span = float(times.max() - times.min()) if len(times) else 0.0
        normalised = (times - times.min()) / span if span > 0 else np.zeros_like(times)  # KISS-ICP wants [0, 1]
        self._kiss.register_frame(xyz, normalised)
        self.timings_s.append(time.perf_counter() - t0)
        return self.pose
