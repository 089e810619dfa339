"""Which places an evaluated run's global registrations matched: ``python -m benchmarks.closure_hypotheses RUN_DIR...``.

Each global registration (no initial guess) in ``closures.json`` places an AUV keyframe in a USV keyframe's
frame, and ``eval.json`` holds its error against the truth (x, y in the true AUV keyframe's frame, theta).
Rotated into the world frame by the AUV's true heading, the errors of the registrations that matched one alias
of a repeated structure share one offset (the shift from where the AUV was to the repeated place it was matched
to), whatever the AUV's heading; correct registrations gather at the origin. Per AUV this prints the offsets
supported by the most distinct source keyframes (greedy clusters of ``--radius`` m), with their registrations,
the registrations that passed the run's gates, and their median overlap and ambiguity: how much of the evidence
a run's registrations found was for the truth, and what the aliases were.

With the run's ``results.mcap`` it also tests each hypothesis at the scale of the AUV's whole track: the frame
offset its registrations imply (the AUV's estimated frame in the USV's, their median, refined by ICP of the AUV's
final sonar map on the USV's final LiDAR map) carries the one onto the other, and two shares are printed: the
sonar points within ``--near-m`` of a LiDAR point, and the LiDAR points inside the sonar's fan (``--fan-deg``
wide, ``--range-m`` deep) at some AUV keyframe that have a sonar point that near (the structure the AUV should
have seen under that offset), with their harmonic mean F. A frame offset that every place of the track agrees
with scores high on both; an alias of one stretch, low on the rest.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from scipy.spatial import cKDTree

from benchmarks.acceptance_sweep import keyframe_row
from benchmarks.field_table import machine
from onboard_usv.icp2d import TargetModel, refine
from onboard_usv.outputs import read_tum
from protocol.geometry import FloatArray, se2_compose, se2_inverse, transform_points_2d
from protocol.trajectory import Trajectory
from tools.foxglove.render import cloud_points

RADIUS_M = 3.0  # cluster radius of the world-frame errors, and how near the origin the truth's cluster lies


@dataclass(frozen=True, slots=True)
class TrackAgreement:
    """How well one frame offset carries an AUV's whole sonar map onto the USV's LiDAR map, both ways."""

    sonar_on_lidar: float  # share of the sonar points with a LiDAR point near
    lidar_seen: float  # share of the LiDAR points inside the sonar's fans with a sonar point near
    lidar_in_fans: int

    @property
    def f_score(self) -> float:
        total = self.sonar_on_lidar + self.lidar_seen
        return 2.0 * self.sonar_on_lidar * self.lidar_seen / total if total > 0 else 0.0


@dataclass(frozen=True, slots=True)
class Hypothesis:
    """One cluster of registrations' world-frame errors: its mean offset (m) and what supports it."""

    offset_m: tuple[float, float]
    registrations: int
    sources: int  # distinct AUV keyframes
    gated: int
    overlap_median: float
    ambiguity_median: float
    track: TrackAgreement | None = None

    @property
    def truth(self) -> bool:
        return bool(np.hypot(*self.offset_m) <= RADIUS_M)


def world_errors(closures: Sequence[Mapping[str, Any]], errors: Sequence[Sequence[float]], truth: Trajectory) -> FloatArray:
    """(N, 2) position error of each closure rotated from its true AUV keyframe's frame into the world frame (the
    truth's heading interpolated at the closure's AUV stamp, as `tools.evaluate.truth_at` does)."""
    if not closures:
        return np.zeros((0, 2))
    stamps = np.array([c["auv_stamp"] for c in closures], dtype=float)
    yaw = np.interp(stamps, truth.stamp, np.unwrap(truth.yaw))
    e = np.asarray(errors, dtype=float)[:, :2]
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * e[:, 0] - s * e[:, 1], s * e[:, 0] + c * e[:, 1]])


def clusters(offsets: FloatArray, radius_m: float) -> list[np.ndarray]:
    """Greedy clusters of 2-D points: the point with the most unassigned neighbours within ``radius_m`` takes
    them all, until none is left; largest first."""
    left = np.arange(len(offsets))
    out = []
    while len(left):
        d = np.hypot(*(offsets[left, None, :] - offsets[None, left, :]).transpose(2, 0, 1))
        near = d <= radius_m
        best = int(np.argmax(near.sum(axis=1)))
        out.append(left[near[best]])
        left = left[~near[best]]
    return out


def final_maps(results: Path) -> dict[str, FloatArray]:
    """The last ``/map/lidar`` and ``/map/sonar/<auv>`` clouds of a run's ``results.mcap`` (x, y), by topic."""
    last: dict[str, tuple[Any, bytes]] = {}
    with AnyReader([results]) as reader:
        conns = [c for c in reader.connections if c.topic.startswith("/map/")]
        for conn, _, raw in reader.messages(connections=conns):
            last[conn.topic] = (conn, raw)
        out = {}
        for topic, (conn, raw) in last.items():
            rec = cloud_points(reader.deserialize(raw, conn.msgtype))
            out[topic] = np.column_stack([rec["x"], rec["y"]]).astype(np.float64)
    return out


def _pose_at(traj: Trajectory, stamp: float) -> tuple[float, float, float]:
    x, y, yaw = traj.se2[keyframe_row(traj, stamp)]
    return float(x), float(y), float(yaw)


def frame_offset(closures: Sequence[Mapping[str, Any]], usv: Trajectory, auv: Trajectory) -> tuple[float, float, float]:
    """The AUV's estimated frame in the USV's that registrations imply: each one's USV keyframe pose, times the
    registered pose, times its AUV keyframe pose inverted; the median of x and y and the mean direction of yaw."""
    each = np.array(
        [
            se2_compose(se2_compose(_pose_at(usv, c["usv_stamp"]), tuple(c["pose"])), se2_inverse(_pose_at(auv, c["auv_stamp"])))
            for c in closures
        ]
    )
    yaw = float(np.angle(np.exp(1j * each[:, 2]).mean()))
    return float(np.median(each[:, 0])), float(np.median(each[:, 1])), yaw


def track_agreement(
    sonar_xy: FloatArray,
    lidar: TargetModel,
    track: FloatArray,
    offset: tuple[float, float, float],
    near_m: float,
    range_m: float,
    half_fan_rad: float,
) -> TrackAgreement:
    """``sonar_xy`` and ``track`` ((N, 3) x, y, yaw of the AUV's keyframes) in the AUV's frame, the LiDAR map
    (``lidar``, its grid at least ``near_m`` wide) in the USV's; ``offset`` the AUV's frame in the USV's, first
    refined by ICP of the whole sonar map on the LiDAR map (pairs closer than twice ``near_m``): the registrations
    of one hypothesis scatter by a metre or more."""
    if len(sonar_xy) < 3 or len(lidar.points) < 3:
        return TrackAgreement(0.0, 0.0, 0)
    offset = refine(sonar_xy, lidar, offset, 30, 1e-4, 2.0 * near_m, 0.3).pose
    dist, _ = lidar.grid.query(transform_points_2d(offset, sonar_xy), near_m)
    lidar_own = transform_points_2d(se2_inverse(offset), lidar.points)
    inside = np.zeros(len(lidar_own), dtype=bool)
    for x, y, yaw in track:
        d = lidar_own - (x, y)
        bearing = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - yaw)))
        inside |= (np.hypot(d[:, 0], d[:, 1]) <= range_m) & (np.abs(bearing) <= half_fan_rad)
    seen = 0.0
    if inside.any():
        back, _ = cKDTree(sonar_xy).query(lidar_own[inside], distance_upper_bound=near_m)
        seen = float(np.mean(np.isfinite(back)))
    return TrackAgreement(float(np.mean(np.isfinite(dist))), seen, int(inside.sum()))


def hypotheses(
    run: Path, radius_m: float = RADIUS_M, near_m: float = 1.0, range_m: float = 30.0, fan_deg: float = 130.0
) -> dict[str, list[Hypothesis]]:
    """Per AUV of an evaluated run, its global registrations' hypotheses, most distinct source keyframes first (each
    with its whole-track agreement when the run has its ``results.mcap``)."""
    closures = json.loads((run / "closures.json").read_text())
    errors = json.loads((run / "eval.json").read_text())["loop_closures"]["errors"]
    maps = final_maps(run / "results.mcap") if (run / "results.mcap").is_file() else None
    if maps is not None:
        lidar = TargetModel.build(maps.get("/map/lidar", np.zeros((0, 2))), 8, 2.0 * near_m)
        usv = read_tum(run / "trajectories" / f"{json.loads((run / 'metrics.json').read_text())['usv']}.tum")
    out = {}
    for robot in sorted({c["robot"] for c in closures}):
        rows = [k for k, c in enumerate(closures) if c["robot"] == robot and not c["guided"]]
        mine = [closures[k] for k in rows]
        off = world_errors(mine, [errors[k] for k in rows], read_tum(run / "truth" / f"{robot}.tum"))
        if maps is not None:
            auv = read_tum(run / "trajectories" / f"{robot}.tum")
            sonar = maps.get(f"/map/sonar/{robot}", np.zeros((0, 2)))
        found = []
        for members in clusters(off, radius_m):
            cs = [mine[k] for k in members]
            track = None
            if maps is not None:
                offset = frame_offset(cs, usv, auv)
                track = track_agreement(sonar, lidar, auv.se2, offset, near_m, range_m, np.radians(fan_deg) / 2.0)
            found.append(
                Hypothesis(
                    (float(off[members, 0].mean()), float(off[members, 1].mean())),
                    len(cs),
                    len({c["auv_index"] for c in cs}),
                    sum(bool(c["gate"]) for c in cs),
                    float(np.median([c["overlap"] for c in cs])),
                    float(np.median([c["ambiguity"] or 0.0 for c in cs])),
                    track,
                )
            )
        out[robot] = sorted(found, key=lambda h: (-h.sources, -h.registrations))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluated replay folders (closures.json, eval.json, truth/)")
    ap.add_argument("--radius", type=float, default=RADIUS_M, help="cluster radius of the world-frame errors (m)")
    ap.add_argument("--most", type=int, default=4, help="hypotheses printed per AUV")
    ap.add_argument("--near-m", type=float, default=1.0, help="whole-track agreement: a point this near agrees (m)")
    ap.add_argument("--range-m", type=float, default=30.0, help="whole-track agreement: the sonar's range (m)")
    ap.add_argument("--fan-deg", type=float, default=130.0, help="whole-track agreement: the sonar's fan (degrees)")
    args = ap.parse_args(argv)
    print(
        "| run | AUV | world offset (m) | registrations | source keyframes | gated | overlap median | ambiguity median "
        "| sonar on LiDAR | LiDAR seen | F |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for run in args.runs:
        for robot, hs in hypotheses(run, args.radius, args.near_m, args.range_m, args.fan_deg).items():
            for h in hs[: args.most]:
                where = "truth" if h.truth else f"({h.offset_m[0]:.1f}, {h.offset_m[1]:.1f})"
                t = h.track
                track = "- | - | -" if t is None else f"{t.sonar_on_lidar:.2f} | {t.lidar_seen:.2f} | {t.f_score:.2f}"
                print(
                    f"| {run.name} | {robot} | {where} | {h.registrations} | {h.sources} | {h.gated} | "
                    f"{h.overlap_median:.2f} | {h.ambiguity_median:.2f} | {track} |"
                )
    print(f"\nprinted on: {machine()}")


if __name__ == "__main__":
    main()
