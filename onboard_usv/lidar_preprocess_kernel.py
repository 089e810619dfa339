"""Compiled loop of the LiDAR pre-processing (numba): range crop, levelling and waterline cut in one pass.

:func:`onboard_usv.lidar_preprocess.preprocess_points` defines the steps; numpy needed a copy of the scan per step,
this loop reads each point once and writes only those it keeps.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def crop_level_cut(
    points: NDArray[np.float32],
    rotation: NDArray[np.float64],
    offset_m: NDArray[np.float64],
    min_range_m: float,
    max_range_m: float,
    z_min_m: float,
) -> NDArray[np.float32]:
    """The points (N, C >= 3; x y z first, the rest carried along) whose distance from the sensor lies in
    [``min_range_m``, ``max_range_m``], turned by ``rotation`` and moved by ``offset_m`` (x y z), that end up
    higher than ``z_min_m``; in input order. The arithmetic is float64, each coordinate rounded once to float32."""
    n, cols = points.shape
    lo, hi = min_range_m * min_range_m, max_range_m * max_range_m
    keep = np.zeros(n, np.bool_)
    level = np.empty((n, 3), np.float32)
    count = 0
    for i in range(n):
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        r2 = x * x + y * y + z * z
        if r2 < lo or r2 > hi:
            continue
        lz = np.float32(rotation[2, 0] * x + rotation[2, 1] * y + rotation[2, 2] * z + offset_m[2])
        if not lz > z_min_m:
            continue
        level[i, 0] = np.float32(rotation[0, 0] * x + rotation[0, 1] * y + rotation[0, 2] * z + offset_m[0])
        level[i, 1] = np.float32(rotation[1, 0] * x + rotation[1, 1] * y + rotation[1, 2] * z + offset_m[1])
        level[i, 2] = lz
        keep[i] = True
        count += 1
    out = np.empty((count, cols), np.float32)
    k = 0
    for i in range(n):
        if keep[i]:
            out[k, 0], out[k, 1], out[k, 2] = level[i, 0], level[i, 1], level[i, 2]
            for c in range(3, cols):
                out[k, c] = points[i, c]
            k += 1
    return out
