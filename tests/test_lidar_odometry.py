"""KISS-ICP odometry on encoder-made VLP-32C packets from a moving sensor in a ray-cast scene."""

from __future__ import annotations

import numpy as np
import pytest
from kiss_icp.preprocess import get_preprocessor

from benchmarks.lidar_scene import simulate_packets
from drivers.config import VelodyneConfig
from drivers.velodyne import RevolutionAssembler, default_calibration
from onboard_usv.config import LidarOdometryConfig, LidarPreprocessConfig
from onboard_usv.lidar_odometry import LidarOdometry, StaticKissICP, kiss_config, smoothed_motion
from onboard_usv.lidar_preprocess import preprocess_scan
from protocol.geometry import rotation_rpy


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


def test_the_smoothed_motion_moves_part_of_the_way_along_translation_and_rotation() -> None:
    previous = np.eye(4)
    previous[:3, 3] = [0.1, 0.0, 0.0]
    latest = np.eye(4)
    latest[:3, :3] = rotation_rpy(0.0, 0.0, 0.04)
    latest[:3, 3] = [0.1, 0.3, 0.0]  # one registration 0.3 m off sideways
    for weight in (0.0, 0.25, 1.0):
        out = smoothed_motion(previous, latest, weight)
        np.testing.assert_allclose(out[:3, 3], [0.1, 0.3 * weight, 0.0], atol=1e-12)
        np.testing.assert_allclose(out[:3, :3], rotation_rpy(0.0, 0.0, 0.04 * weight), atol=1e-12)
        np.testing.assert_allclose(out[3], [0.0, 0.0, 0.0, 1.0])


def test_a_registration_error_does_not_become_the_next_prediction_with_a_motion_time_constant() -> None:
    """KISS-ICP predicts each scan with the last scan's motion, so one registration 0.3 m off sideways predicts
    the next scan 0.3 m off too; averaged over a 1 s time constant at 10 scans/s it predicts under 0.03 m off."""
    for tau_s, worst_m in ((0.0, 0.3), (1.0, 0.03)):
        icp = StaticKissICP(kiss_config(LidarOdometryConfig()), None, tau_s)
        forward = np.eye(4)
        forward[0, 3] = 0.1
        for i in range(20):
            icp.motion = icp._next_motion(forward, 0.1 * i)
        off = forward.copy()
        off[1, 3] = 0.3
        icp.motion = icp._next_motion(off, 2.0)
        assert icp.motion[1, 3] == pytest.approx(worst_m, rel=0.1) and icp.motion[0, 3] == pytest.approx(0.1)
