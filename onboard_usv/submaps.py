"""Submaps for loop closure: a window of keyframe clouds in the last keyframe's frame, voxel-downsampled, and the
keyframe of the window its closures attach to."""

from __future__ import annotations

from typing import Literal

import numpy as np

from protocol.errors import WaterlineError
from protocol.geometry import FloatArray, Pose2, se2_between, transform_points_2d

_DENSE_CELLS_PER_POINT = 4  # a voxel filter counts cells in place while they are at most this many per point


def voxel_downsample_2d(points: FloatArray, cell: float) -> FloatArray:
    """One point per occupied square cell of side `cell`: the centroid of the points in it."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return pts.copy()
    if cell <= 0.0:
        raise WaterlineError(f"voxel cell must be positive, got {cell}")
    cells = np.floor(pts / cell).astype(np.int64)
    cells -= cells.min(axis=0)
    keys = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    span = int(keys.max()) + 1
    if span <= _DENSE_CELLS_PER_POINT * len(keys):
        # few cells in the points' extent: count them in place instead of sorting the keys (the same cells, in
        # the same order, with the same sums)
        counts = np.bincount(keys, minlength=span)
        occupied = np.flatnonzero(counts)
        sx = np.bincount(keys, weights=pts[:, 0], minlength=span)[occupied]
        sy = np.bincount(keys, weights=pts[:, 1], minlength=span)[occupied]
        counts = counts[occupied]
    else:
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        sx = np.bincount(inverse, weights=pts[:, 0], minlength=len(counts))
        sy = np.bincount(inverse, weights=pts[:, 1], minlength=len(counts))
    centroids: FloatArray = np.column_stack((sx, sy)) / counts[:, None]
    return centroids


def build_submap(
    poses: list[tuple[float, float, float]], clouds: list[FloatArray], i: int, window: int, cell: float
) -> FloatArray:
    """Keyframes max(0, i-window)..i stacked in keyframe i's frame, then voxel-downsampled to `cell`."""
    if len(poses) != len(clouds):
        raise WaterlineError(f"submap: {len(poses)} poses but {len(clouds)} clouds")
    if not 0 <= i < len(poses):
        raise WaterlineError(f"submap: keyframe {i} out of range 0..{len(poses) - 1}")
    anchor = poses[i]
    parts = [
        transform_points_2d(se2_between(anchor, poses[k]), np.asarray(clouds[k], dtype=np.float64).reshape(-1, 2))
        for k in range(max(0, i - window), i + 1)
    ]
    return voxel_downsample_2d(np.concatenate(parts), cell)


def window_anchor(poses: list[tuple[float, float, float]], anchor: Literal["last", "middle"]) -> tuple[int, Pose2]:
    """Of a submap's window (the poses it was stacked with, oldest first, its own frame's last), the position of the
    keyframe its closures attach to and the submap's frame in that keyframe's frame."""
    if not poses:
        raise WaterlineError("submap anchor: an empty window")
    k = len(poses) - 1 if anchor == "last" else (len(poses) - 1) // 2
    return k, se2_between(poses[k], poses[-1])
