"""What a USV estimate looks like drawn in its merged frame: trajectories at depth, maps, closure markers.

One pure function of a ``UsvResult`` shared by ``map.png``, ``closures.json``, ``results.mcap`` and the live
view, so every output draws the same thing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard_usv.auv_chains import AuvKeyframe
from onboard_usv.outputs import ClosureMarker
from onboard_usv.pipeline import UsvResult
from onboard_usv.submaps import voxel_downsample_2d
from protocol.geometry import FloatArray, transform_points_2d
from protocol.trajectory import Trajectory
from tools.config import OutputsConfig


@dataclass(frozen=True, slots=True)
class EstimateView:
    """``trajectories``: every robot of the estimate (AUVs at their keyframes' z, minus the depth); ``merged``: robots in the USV's frame;
    ``pose_of``: (x, y, yaw) per robot and keyframe index; ``lidar_map`` (N x 2) and ``sonar_map`` (per AUV,
    N x 2) voxel-filtered; ``sonar_points`` (per AUV, N x 3: each keyframe's filtered contacts at its depth);
    ``markers``: gated closures between merged robots, ``marker_z``: the depth (z) of each one's AUV end."""

    usv: str
    trajectories: dict[str, Trajectory]
    merged: frozenset[str]
    pose_of: dict[str, dict[int, tuple[float, float, float]]]
    lidar_map: FloatArray
    sonar_map: dict[str, FloatArray]
    sonar_points: dict[str, FloatArray]
    markers: list[ClosureMarker]
    marker_z: list[float]

    @property
    def unmerged(self) -> list[str]:
        return [r for r in self.trajectories if r not in self.merged]


def estimate_view(res: UsvResult, o: OutputsConfig, filtered: dict[tuple[str, int], FloatArray] | None = None) -> EstimateView:
    """Draw ``res`` (cheap enough to call at every snapshot: the estimate is cached per graph update). Each AUV
    keyframe's contacts are voxel-filtered in the keyframe's own frame, once per keyframe when ``filtered`` (a
    dict the caller keeps between calls, keyed by segment and keyframe index) is given."""
    memo: dict[tuple[str, int], FloatArray] = {} if filtered is None else filtered

    def contacts(robot: str, k: AuvKeyframe) -> FloatArray:
        pts = memo.get((robot, k.index))
        if pts is None:
            pts = memo[(robot, k.index)] = voxel_downsample_2d(k.points, o.sonar_map_voxel_m)
        return pts

    usv, auvs = res.usv, list(res.auv_keyframes)
    z_of = {r: {k.index: k.z for k in res.auv_keyframes[r]} for r in auvs}
    trajectories: dict[str, Trajectory] = {}
    pose_of: dict[str, dict[int, tuple[float, float, float]]] = {}
    for robot, tr in res.estimate.items():
        z = z_of.get(robot, {})
        trajectories[robot] = tr.with_z(np.array([z.get(int(i), 0.0) for i in tr.index]))
        pose_of[robot] = {int(i): (float(x), float(y), float(th)) for i, (x, y, th) in zip(tr.index, tr.se2, strict=True)}
    usv_pose = pose_of.get(usv, {})
    lidar = [transform_points_2d(usv_pose[k.index], k.map_points) for k in res.usv_keyframes if k.index in usv_pose]
    lidar_map = voxel_downsample_2d(np.vstack(lidar), o.lidar_map_voxel_m) if lidar else np.zeros((0, 2))
    sonar_map: dict[str, FloatArray] = {}
    sonar_points: dict[str, FloatArray] = {}
    for robot in auvs:
        own = pose_of.get(robot, {})
        per_kf = [
            (transform_points_2d(own[k.index], contacts(robot, k)), k.z)
            for k in res.auv_keyframes[robot]
            if k.index in own and len(k.points)
        ]
        xy = np.vstack([p for p, _ in per_kf]) if per_kf else np.zeros((0, 2))
        sonar_map[robot] = voxel_downsample_2d(xy, o.sonar_map_voxel_m) if len(xy) else xy
        sonar_points[robot] = (
            np.vstack([np.column_stack((p, np.full(len(p), z))) for p, z in per_kf]) if per_kf else np.zeros((0, 3))
        )
    markers, marker_z = [], []
    for att in res.attempts:
        src, tgt = att.source, att.target
        a, b = pose_of.get(src.robot, {}).get(src.index), usv_pose.get(tgt.index)
        if att.gate and a is not None and b is not None and src.robot in res.merged:
            markers.append(ClosureMarker(a[:2], b[:2], att in res.kept_attempts))
            marker_z.append(z_of[src.robot].get(src.index, 0.0))
    return EstimateView(usv, trajectories, res.merged, pose_of, lidar_map, sonar_map, sonar_points, markers, marker_z)
