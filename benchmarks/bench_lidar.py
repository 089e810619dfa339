"""LiDAR front end throughput: pre-processing + KISS-ICP scans/s on full VLP-32C revolutions (ray-cast scene)."""

from __future__ import annotations

import time

import numpy as np

from benchmarks.lidar_scene import simulate_packets
from drivers.config import VelodyneConfig
from drivers.velodyne import RevolutionAssembler, default_calibration
from onboard_usv.config import LidarOdometryConfig, LidarPreprocessConfig
from onboard_usv.lidar_odometry import LidarOdometry
from onboard_usv.lidar_preprocess import preprocess_scan


def run(n_scans: int = 30, voxel_sizes: tuple[float, ...] = (0.5, 1.0, 1.5), max_range: float = 60.0) -> list[dict[str, object]]:
    """scans/s of preprocess_scan + LidarOdometry.register per voxel size, with the final position error and
    every scan's wall time (``scan_ms``)."""
    velocity, yaw_rate = (1.5, 0.3), np.deg2rad(4.0)
    packets, recv = simulate_packets(default_calibration(), int(150.72 * (n_scans + 1)), velocity=velocity, yaw_rate=yaw_rate)
    scans = RevolutionAssembler(VelodyneConfig(scan_phase_deg=0.0, min_range_m=1.0)).feed_many(packets, recv)[:n_scans]
    pre = LidarPreprocessConfig(lidar_height_m=1.5)
    rows: list[dict[str, object]] = []
    for voxel in voxel_sizes:
        odo = LidarOdometry(LidarOdometryConfig(max_range_m=max_range, voxel_size_m=voxel, deskew=False))
        scan_ms = []
        for s in scans:
            t = time.perf_counter()
            pose = odo.register(preprocess_scan(s, 0.0, 0.0, pre))
            scan_ms.append((time.perf_counter() - t) * 1e3)
        dt = 0.1 * (len(scans) - 1)
        rows.append(
            {
                "voxel_size": voxel,
                "points_per_scan": float(np.mean([len(s.points) for s in scans])),
                "scans_per_s": 1e3 * len(scans) / sum(scan_ms),
                "kiss_ms_mean": 1e3 * float(np.mean(odo.timings_s)),
                "xy_error_m": float(np.linalg.norm(pose[:2, 3] - np.array(velocity) * dt)),
                "distance_m": float(np.hypot(*velocity) * dt),
                "scan_ms": scan_ms,
            }
        )
    return rows


def main() -> None:
    print(f"{'voxel':>6}{'pts/scan':>10}{'scans/s':>9}{'kiss ms':>9}{'err m':>8}{'dist m':>8}")
    for r in run():
        print(
            f"{r['voxel_size']:>6.2f}{r['points_per_scan']:>10,.0f}{r['scans_per_s']:>9.1f}{r['kiss_ms_mean']:>9.1f}{r['xy_error_m']:>8.3f}{r['distance_m']:>8.2f}"
        )


if __name__ == "__main__":
    main()
