"""Submaps for loop closure: a window of keyframe clouds in the last keyframe's frame, voxel-downsampled, with the
direction each point was seen from, and the keyframe of the window its closures attach to."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocol.errors import WaterlineError
from protocol.geometry import FloatArray, Pose2, se2_between, transform_points_2d

_DENSE_CELLS_PER_POINT = 4  # a voxel filter counts cells in place while they are at most this many per point


def voxel_downsample_2d(points: FloatArray, cell: float) -> FloatArray:
    """One point per occupied square cell of side `cell`: the centroid of the points in it."""
    return voxel_means(points, cell)[0]


def voxel_means(points: FloatArray, cell: float, values: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """One point per occupied square cell of side `cell`, the centroid of the points in it, and the mean of
    `values` (N, V; none: V = 0) over them."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    vals = np.zeros((len(pts), 0)) if values is None else np.asarray(values, dtype=np.float64)
    if vals.ndim != 2 or len(vals) != len(pts):
        raise WaterlineError(f"voxel values must be one row per point, got {vals.shape} for {len(pts)} points")
    if len(pts) == 0:
        return pts.copy(), vals.copy()
    if cell <= 0.0:
        raise WaterlineError(f"voxel cell must be positive, got {cell}")
    cells = np.floor(pts / cell).astype(np.int64)
    cells -= cells.min(axis=0)
    keys = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    span = int(keys.max()) + 1
    columns = np.column_stack((pts, vals))
    if span <= _DENSE_CELLS_PER_POINT * len(keys):
        # few cells in the points' extent: count them in place instead of sorting the keys (the same cells, in
        # the same order, with the same sums)
        counts = np.bincount(keys, minlength=span)
        occupied = np.flatnonzero(counts)
        sums = [np.bincount(keys, weights=col, minlength=span)[occupied] for col in columns.T]
        counts = counts[occupied]
    else:
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
        sums = [np.bincount(inverse, weights=col, minlength=len(counts)) for col in columns.T]
    means: FloatArray = np.column_stack(sums) / counts[:, None]
    return means[:, :2], means[:, 2:]


@dataclass(frozen=True)
class Submap:
    """A submap's points (N, 2) in its frame and, per point, the unit vector toward where its sensor stood when it
    saw it (the mean over the returns the point stands for; (0, 0) where they cancel): the side of a surface the
    point was seen from."""

    points: FloatArray
    views: FloatArray

    @property
    def nbytes(self) -> int:
        return int(self.points.nbytes + self.views.nbytes)


def unit_rows(v: FloatArray) -> FloatArray:
    """Each row of `v` (N, 2) scaled to unit length; rows of zero length stay zero."""
    n = np.hypot(v[:, 0], v[:, 1])
    out: FloatArray = np.divide(v, n[:, None], out=np.zeros_like(v), where=n[:, None] > 1e-9)
    return out


def build_submap(poses: list[tuple[float, float, float]], clouds: list[FloatArray], i: int, window: int, cell: float) -> Submap:
    """Keyframes max(0, i-window)..i stacked in keyframe i's frame, then voxel-downsampled to `cell`; each point's
    view toward its keyframe's body origin."""
    if len(poses) != len(clouds):
        raise WaterlineError(f"submap: {len(poses)} poses but {len(clouds)} clouds")
    if not 0 <= i < len(poses):
        raise WaterlineError(f"submap: keyframe {i} out of range 0..{len(poses) - 1}")
    anchor = poses[i]
    parts, views = [], []
    for k in range(max(0, i - window), i + 1):
        rel = se2_between(anchor, poses[k])
        pts = transform_points_2d(rel, np.asarray(clouds[k], dtype=np.float64).reshape(-1, 2))
        parts.append(pts)
        views.append(unit_rows(np.array(rel[:2]) - pts))
    points, mean_views = voxel_means(np.concatenate(parts), cell, np.concatenate(views))
    return Submap(points, unit_rows(mean_views))


def window_anchor(poses: list[tuple[float, float, float]], anchor: Literal["last", "middle"]) -> tuple[int, Pose2]:
    """Of a submap's window (the poses it was stacked with, oldest first, its own frame's last), the position of the
    keyframe its closures attach to and the submap's frame in that keyframe's frame."""
    if not poses:
        raise WaterlineError("submap anchor: an empty window")
    k = len(poses) - 1 if anchor == "last" else (len(poses) - 1) // 2
    return k, se2_between(poses[k], poses[-1])
