"""Pure functions that put a LiDAR scan on the water plane and cut the waterline slice.

Points are (N, >=3) arrays whose first three columns are x y z (extra columns such as intensity, ring and
time ride along untouched). After ``preprocess_points`` the frame is the body's yaw about the body origin, which
for a USV lies on the water plane (docs/RECORDING.md), so z is measured up from the water plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from drivers.velodyne import Scan
from onboard_usv.config import LidarPreprocessConfig
from onboard_usv.lidar_preprocess_kernel import crop_level_cut
from protocol.geometry import rotation_rpy

Points = NDArray[np.floating]


def waterline_slice(points: Points, h_max: float) -> NDArray[np.floating]:
    """(N, 2) x y of the points no higher than h_max: the 2-D cloud near the waterline for loop closure."""
    return np.ascontiguousarray(points[points[:, 2] <= h_max, :2])


def preprocess_points(
    points: Points, roll: float, pitch: float, cfg: LidarPreprocessConfig, mount_xy_m: tuple[float, float] = (0.0, 0.0)
) -> NDArray[np.float32]:
    """Range crop (sensor frame: distance in [min_range, max_range]), levelling onto the water plane (points in
    the body's axes at the LiDAR, mounted at ``mount_xy_m`` and ``cfg.lidar_height_m`` above the body origin on
    the water plane, turned by the body's roll and pitch, IMU rad, R = Ry(pitch) Rx(roll), about that origin:
    R (p + mount), so z becomes the height above the water plane and x y are relative to the body origin however
    the hull rolls), then keep what is above the waterline (z > z_min: drops the water surface and the mirror
    images of structures below it). Extra columns ride along; the result is float32."""
    rotation = rotation_rpy(roll, pitch, 0.0)
    return crop_level_cut(
        np.ascontiguousarray(points, dtype=np.float32),
        rotation,
        rotation @ np.array([mount_xy_m[0], mount_xy_m[1], cfg.lidar_height_m]),
        cfg.min_range_m,
        cfg.max_range_m,
        cfg.z_min_m,
    )


def preprocess_scan(
    scan: Scan, roll: float, pitch: float, cfg: LidarPreprocessConfig, mount_xy_m: tuple[float, float] = (0.0, 0.0)
) -> Scan:
    """``preprocess_points`` on a scan's points; stamp and metadata kept."""
    return dataclasses.replace(scan, points=preprocess_points(scan.points, roll, pitch, cfg, mount_xy_m))
