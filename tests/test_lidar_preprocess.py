"""Waterline pre-processing: levelling by roll/pitch and height, waterline cut, slice, range crop."""

from __future__ import annotations

import numpy as np

from drivers.velodyne import Scan
from onboard_usv.config import LidarPreprocessConfig
from onboard_usv.lidar_preprocess import preprocess_points, preprocess_scan, waterline_slice
from protocol.geometry import rotation_rpy


def _scene(rng: np.random.Generator) -> np.ndarray:
    """Level-frame points (z = height above water): a quay wall, the water surface and its mirror image."""
    wall = np.column_stack([np.full(400, 12.0), rng.uniform(-10, 10, 400), rng.uniform(0.3, 4.0, 400)])
    water = np.column_stack([rng.uniform(3, 20, 300), rng.uniform(-10, 10, 300), rng.normal(0, 0.03, 300)])
    mirror = wall * np.array([1.0, 1.0, -1.0])
    return np.vstack([wall, water, mirror])


def test_levelling_recovers_height_above_water() -> None:
    rng = np.random.default_rng(0)
    level = _scene(rng)
    roll, pitch, h = 0.08, -0.05, 1.7
    r = rotation_rpy(roll, pitch, 0.0)
    sensor = level @ r - [0, 0, h]  # the hull turns about its origin on the water: level = R (p + h)
    extra = rng.uniform(size=(len(sensor), 3))
    pts = np.hstack([sensor, extra]).astype(np.float32)
    cfg = LidarPreprocessConfig(lidar_height_m=h, z_min_m=-1e9, min_range_m=0.0, max_range_m=1e9)
    out = preprocess_points(pts, roll, pitch, cfg)
    assert out.dtype == np.float32 and out.shape == pts.shape
    np.testing.assert_allclose(out[:, :3], level, atol=1e-4)
    np.testing.assert_array_equal(out[:, 3:], pts[:, 3:])


def test_a_rolling_hull_leaves_the_scene_where_it_is_relative_to_the_body_origin() -> None:
    """A LiDAR high on a mast swings with the hull's roll and pitch (h sin(tilt) sideways); the levelled points
    are relative to the body origin on the water, so a quay wall stays at its distance from the hull whatever
    the tilt, and a LiDAR mounted off the origin sees it from where it is mounted."""
    wall = np.column_stack([np.full(200, 12.0), np.linspace(-10, 10, 200), np.linspace(0.5, 3.0, 200)])
    mount = np.array([0.8, -0.4, 2.5])
    cfg = LidarPreprocessConfig(lidar_height_m=mount[2], z_min_m=-1e9, min_range_m=0.0, max_range_m=1e9)
    for roll, pitch in [(0.0, 0.0), (0.1, 0.0), (0.0, -0.1), (-0.07, 0.06)]:
        sensor = (wall @ rotation_rpy(roll, pitch, 0.0) - mount).astype(np.float32)
        out = preprocess_points(sensor, roll, pitch, cfg, (float(mount[0]), float(mount[1])))
        np.testing.assert_allclose(out[:, :3], wall, atol=1e-4)
        if (roll, pitch) != (0.0, 0.0):  # turned about the sensor instead, the wall moves by the mast's swing
            wrong = sensor @ rotation_rpy(roll, pitch, 0.0).T + mount
            assert np.abs(wrong - wall).max() > 0.1


def test_waterline_cut_and_slice() -> None:
    level = _scene(np.random.default_rng(1)).astype(np.float32)
    cfg = LidarPreprocessConfig(lidar_height_m=0.0, z_min_m=0.2, min_range_m=0.0, max_range_m=1e9)
    kept = preprocess_points(level, 0.0, 0.0, cfg)
    assert len(kept) == 400 and kept[:, 0].min() == 12.0  # only the wall: water and mirror gone, in input order
    np.testing.assert_array_equal(kept, level[:400])
    sl = waterline_slice(kept, 1.0)
    assert sl.shape[1] == 2 and len(sl) == int((kept[:, 2] <= 1.0).sum()) and 0 < len(sl) < 400


def test_crop_range_and_preprocess_scan() -> None:
    pts = np.array([[0.5, 0, 0, 1, 2, 0.0], [5, 0, 0, 1, 2, 0.01], [150, 0, 0, 1, 2, 0.02], [5, 0, -3, 1, 2, 0.03]], np.float32)
    flat = LidarPreprocessConfig(lidar_height_m=0.0, z_min_m=-1e9, min_range_m=1.0, max_range_m=100.0)
    np.testing.assert_array_equal(preprocess_points(pts, 0.0, 0.0, flat), pts[[1, 3]])  # range crop only
    scan = Scan(pts, 7, 0, 1, 0x28, 0x37)
    out = preprocess_scan(scan, 0.0, 0.0, LidarPreprocessConfig(lidar_height_m=1.5, z_min_m=0.2))
    assert out.stamp_ns == 7 and len(out.points) == 1  # the point 3 m below the sensor is under water
    np.testing.assert_allclose(out.points[0], [5, 0, 1.5, 1, 2, 0.01], atol=1e-6)
