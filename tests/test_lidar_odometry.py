"""KISS-ICP odometry on encoder-made VLP-32C packets from a moving sensor in a ray-cast scene."""

from __future__ import annotations

import numpy as np
from kiss_icp.preprocess import get_preprocessor

from benchmarks.lidar_scene import simulate_packets
from drivers.config import VelodyneConfig
from drivers.velodyne import RevolutionAssembler, default_calibration
from onboard_usv.config import LidarOdometryConfig, LidarPreprocessConfig
from onboard_usv.lidar_odometry import LidarOdometry, kiss_config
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


def test_a_scan_pose_refers_to_the_time_of_its_last_point() -> None:
    """KISS-ICP deskews every point to the end of the span the scan's times cover: the front end stamps each
    LiDAR keyframe with that time. The same point seen at the start, middle and end of a scan during a 1 m motion
    lands 1 m, 0.5 m and 0 m short of where it is at the end."""
    pre = get_preprocessor(kiss_config(LidarOdometryConfig(max_range_m=100.0, min_range_m=0.0, deskew=True)))
    delta = np.eye(4)
    delta[0, 3] = 1.0  # the motion over one scan
    pts = np.tile([10.0, 0.0, 0.0], (3, 1))
    out = pre.preprocess(pts, np.array([0.0, 0.5, 1.0]), delta)
    np.testing.assert_allclose(out[:, 0], [9.0, 9.5, 10.0], atol=1e-9)
