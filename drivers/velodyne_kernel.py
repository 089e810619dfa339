"""Compiled loop of the Velodyne decoder (numba): the points of packets whose calibration has no offsets.

:func:`drivers.velodyne.decode_packets` defines the arithmetic (the ROS velodyne driver's); numpy needs a dozen
passes over the (packets, 12, 32) arrays for it, this loop one, with the same float32 operations in the same
order, so the points are bit for bit those of the numpy formulation.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def plain_points(
    distance: NDArray[np.uint16],
    reflectivity: NDArray[np.uint8],
    resolution_m: np.float32,
    ca: NDArray[np.float32],
    sa: NDArray[np.float32],
    cb: NDArray[np.float32],
    sb: NDArray[np.float32],
    cos_w: NDArray[np.float32],
    sin_w: NDArray[np.float32],
    ring: NDArray[np.float32],
    block_us: NDArray[np.float64],
    firing_us: NDArray[np.float64],
    out: NDArray[np.float32],
    dist: NDArray[np.float32],
) -> None:
    """Fill ``out`` (P, 12, 32, 6: x y z intensity ring time) and ``dist`` (P, 12, 32, metres) from the raw
    ``distance`` and ``reflectivity`` (P, 12, 32); the heading of block k, channel j of packet p is
    ``(ca, sa)[p, k]`` turned by ``(cb, sb)[p, j]``, its elevation ``(cos_w, sin_w)[j]``; times (s after the
    packet's timestamp) are ``block_us[p, k] + firing_us[p, j]`` µs."""
    n = distance.shape[0]
    for p in range(n):
        for k in range(12):
            a_c = ca[p, k]
            a_s = sa[p, k]
            t_block = block_us[p, k]
            for j in range(32):
                d = np.float32(distance[p, k, j]) * resolution_m
                cos_th = a_c * cb[p, j] - a_s * sb[p, j]
                sin_th = a_s * cb[p, j] + a_c * sb[p, j]
                dxy = d * cos_w[j]
                dist[p, k, j] = d
                out[p, k, j, 0] = dxy * cos_th
                out[p, k, j, 1] = -(dxy * sin_th)
                out[p, k, j, 2] = d * sin_w[j]
                out[p, k, j, 3] = np.float32(reflectivity[p, k, j])
                out[p, k, j, 4] = ring[j]
                out[p, k, j, 5] = np.float32((t_block + firing_us[p, j]) * 1e-6)


@numba.njit(cache=True)
def select_points(
    points: NDArray[np.float32], mask: NDArray[np.bool_], offset_s: NDArray[np.float32], out: NDArray[np.float32]
) -> None:
    """Copy the points (P, 12, 32, 6) where ``mask`` (P, 12, 32) holds into ``out`` (one row each, in order), their
    time column moved by their block's ``offset_s`` (P, 12) and kept non-negative (as ``np.maximum(t, 0)``)."""
    i = 0
    for p in range(mask.shape[0]):
        for k in range(12):
            shift = offset_s[p, k]
            for j in range(mask.shape[2]):
                if mask[p, k, j]:
                    for c in range(5):
                        out[i, c] = points[p, k, j, c]
                    t = points[p, k, j, 5] + shift
                    out[i, 5] = t if (t >= 0.0 or np.isnan(t)) else np.float32(0.0)
                    i += 1
