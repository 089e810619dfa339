"""A 2-D harbour scene and the submaps robots at given poses see of it, for loop-closure tests."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from benchmarks.bench_registration import make_scene
from onboard_usv.submaps import Submap, unit_rows, voxel_downsample_2d
from protocol.geometry import FloatArray


def scene_points(seed: int = 3) -> FloatArray:
    """The structure outlines of one random scene (100 m across), voxelised at 0.25 m."""
    rng = np.random.default_rng(seed)
    pts = np.concatenate(make_scene(rng))
    return voxel_downsample_2d(pts + rng.normal(0.0, 0.03, pts.shape), 0.25)


def submap_at(world: FloatArray, pose: gtsam.Pose2, radius_m: float = 25.0) -> Submap:
    """The structure within ``radius_m`` of a keyframe, in that keyframe's frame, seen from the keyframe."""
    near = world[np.hypot(world[:, 0] - pose.x(), world[:, 1] - pose.y()) < radius_m]
    c, s = math.cos(pose.theta()), math.sin(pose.theta())
    d = near - np.array([pose.x(), pose.y()])
    return seen_from_keyframe(np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1))


def seen_from_keyframe(points: FloatArray) -> Submap:
    """A submap of `points` that its keyframe (the frame's origin) saw."""
    return Submap(points, unit_rows(-points))
