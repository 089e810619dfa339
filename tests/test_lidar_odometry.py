"""KISS-ICP odometry on encoder-made VLP-32C packets from a moving sensor in a ray-cast scene."""

from __future__ import annotations

import numpy as np

from benchmarks.lidar_scene import simulate_packets
from drivers.config import VelodyneConfig
from drivers.velodyne import RevolutionAssembler, default_calibration
from onboard_usv.config import LidarOdometryConfig, LidarPreprocessConfig
from onboard_usv.lidar_odometry import LidarOdometry
from onboard_usv.lidar_preprocess import preprocess_scan


def test_odometry_recovers_a_known_motion() -> None:
    velocity, yaw_rate = (1.0, 0.2), np.deg2rad(5.0)
    packets, recv = simulate_packets(default_calibration(), 151 * 6 + 5, velocity=velocity, yaw_rate=yaw_rate)
    asm = RevolutionAssembler(VelodyneConfig(scan_phase_deg=0.0, min_range_m=1.0))
    scans = asm.feed_many(packets, recv)
    assert len(scans) == 6 and all(len(s.points) > 30000 for s in scans)
    pre = LidarPreprocessConfig(lidar_height_m=1.5)  # the floor of the scene plays the water surface
    odo = LidarOdometry(LidarOdometryConfig(max_range_m=60.0, voxel_size_m=0.5, deskew=False, max_num_threads=1))
    for s in scans:
        pose = odo.register(preprocess_scan(s, 0.0, 0.0, pre))
    assert len(odo.timings_s) == 6
    dt = 0.5  # five revolutions at 600 rpm
    expect_xy = np.array(velocity) * dt  # the frames' yaw differs by < 0.3 deg over one scan: ignore
    assert np.linalg.norm(pose[:2, 3] - expect_xy) < 0.03
    assert abs(pose[2, 3]) < 0.02
    assert abs(np.arctan2(pose[1, 0], pose[0, 0]) - yaw_rate * dt) < np.deg2rad(0.3)
