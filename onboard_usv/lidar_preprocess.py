"""Pure functions that put a LiDAR scan on the water plane and cut the waterline slice.

Points are (N, >=3) arrays whose first three columns are x y z (extra columns such as intensity, ring and
time ride along untouched). After ``level_points`` the frame is the LiDAR's yaw with z measured up from the
water plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from drivers.velodyne import Scan
from onboard_usv.config import LidarPreprocessConfig
from protocol.geometry import rotation_rpy

Points = NDArray[np.floating]


def crop_range(points: Points, min_range: float, max_range: float) -> Points:
    """Keep points whose distance from the sensor origin lies in [min_range, max_range]."""
    r2: Points = np.einsum("ij,ij->i", points[:, :3], points[:, :3])
    return points[(r2 >= min_range * min_range) & (r2 <= max_range * max_range)]


def level_points(points: Points, roll: float, pitch: float, height: float) -> Points:
    """Undo the LiDAR's roll and pitch (IMU, rad) and lift by its height above water: z becomes height above the
    water plane. Roll/pitch are the LiDAR frame's attitude w.r.t. level (R = Ry(pitch) Rx(roll))."""
    out = np.array(points, copy=True)
    r = rotation_rpy(roll, pitch, 0.0).astype(out.dtype)
    out[:, :3] = points[:, :3] @ r.T
    out[:, 2] += height
    return out


def above_waterline(points: Points, z_min: float) -> Points:
    """Keep points with z > z_min (drops the water surface and the mirror images of structures below it)."""
    return points[points[:, 2] > z_min]


def waterline_slice(points: Points, h_max: float) -> NDArray[np.floating]:
    """(N, 2) x y of the points no higher than h_max: the 2-D cloud near the waterline for loop closure."""
    return np.ascontiguousarray(points[points[:, 2] <= h_max, :2])


def preprocess_points(points: Points, roll: float, pitch: float, cfg: LidarPreprocessConfig) -> Points:
    """Range crop (sensor frame), level onto the water plane, keep what is above the waterline."""
    cropped = crop_range(points, cfg.min_range_m, cfg.max_range_m)
    return above_waterline(level_points(cropped, roll, pitch, cfg.lidar_height_m), cfg.z_min_m)


def preprocess_scan(scan: Scan, roll: float, pitch: float, cfg: LidarPreprocessConfig) -> Scan:
    """``preprocess_points`` on a scan's points; stamp and metadata kept."""
    return dataclasses.replace(scan, points=preprocess_points(scan.points, roll, pitch, cfg))
