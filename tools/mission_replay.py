"""Replay a mission from raw recordings: every AUV half and the USV half, with the acoustic link simulated.

Messages from all files are merged by log time. Each AUV's units go to its ``AuvPipeline``; the frames it sends
cross an ``AcousticLink`` (bandwidth, latency, loss, duplication, reordering, bit flips) and reach the
``UsvPipeline`` as ``/<usv>/modem/rx`` at their arrival time. Modem frames recorded in the files (from a live
run) are not replayed: the link is simulated afresh. Ground truth is never read here.
"""

from __future__ import annotations

import json
import logging
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.outputs import (
    ClosureMarker,
    TrajectoryPose,
    plot_map,
    timing_summary,
    write_metrics,
    write_results_mcap,
    write_tum,
)
from onboard_usv.pipeline import UsvPipeline
from onboard_usv.sonar_slam import SonarSlam
from onboard_usv.submaps import voxel_downsample_2d
from protocol.errors import WaterlineError
from protocol.geometry import transform_points_2d
from tools.config import WaterlineConfig
from tools.link import AcousticLink

log = logging.getLogger(__name__)
Progress = Callable[[float], None]


def robot_ids(auvs: Sequence[str], configured: dict[str, int]) -> dict[str, int]:
    """Modem ids of the AUVs: configured ones, else the number in the name (``auv3`` -> 3), else by order."""
    ids: dict[str, int] = {}
    for name in auvs:
        if name in configured:
            ids[name] = configured[name]
            continue
        m = re.search(r"(\d+)$", name)
        ids[name] = int(m.group(1)) if m and 0 < int(m.group(1)) < 256 else 0
    taken = set(v for v in ids.values() if v)
    free = (i for i in range(1, 256) if i not in taken)
    for name in auvs:
        if ids[name] == 0:
            ids[name] = next(free)
    if len(set(ids.values())) != len(ids):
        raise WaterlineError(f"AUV modem ids collide: {ids}")
    return ids


def mission_duration(paths: Sequence[Path]) -> float:
    """Seconds between the first and last message of the recordings (0 when no summary tells)."""
    from mcap.reader import make_reader

    starts, ends = [], []
    for p in paths:
        try:
            with open(p, "rb") as f:
                st = make_reader(f).get_summary().statistics  # type: ignore[union-attr]
            starts.append(st.message_start_time)
            ends.append(st.message_end_time)
        except Exception:  # noqa: BLE001 - a truncated file has no summary; the bar just has no total
            continue
    return (max(ends) - min(starts)) * 1e-9 if starts else 0.0


@dataclass
class ReplayResult:
    """What a replay produced: final estimates, the pipelines (for their statistics) and where it wrote."""

    out_dir: Path
    usv: str
    trajectories: dict[str, list[TrajectoryPose]]
    unmerged: list[str]
    metrics: dict[str, Any]
    usv_pipe: UsvPipeline
    auv_pipes: dict[str, AuvPipeline]
    links: dict[str, AcousticLink]


def run_replay(paths: Sequence[Path], out_dir: Path, cfg: WaterlineConfig, progress: Progress | None = None) -> ReplayResult:
    """Run the whole mission and write RECORDING.md's results under ``out_dir``."""
    wall0 = time.perf_counter()
    src = ReplaySource(paths, follow_s=cfg.replay.follow_s)
    usvs = src.info.robots("usv")
    if len(usvs) != 1:
        raise WaterlineError(f"a replay needs exactly one USV in waterline.robots, found {usvs or 'none'}")
    usv = usvs[0]
    auvs = src.info.robots("auv")
    ids = robot_ids(auvs, cfg.team.robot_ids)
    auv_pipes = {r: AuvPipeline(r, ids[r], src.info, cfg.auv, cfg.frames) for r in auvs}
    usv_pipe = UsvPipeline(usv, src.info, cfg.usv, cfg.frames, {i: r for r, i in ids.items()})
    rng = np.random.default_rng(cfg.replay.seed)
    links = {r: AcousticLink(cfg.replay.link, rng) for r in auvs}
    rx_topic = f"/{usv}/modem/rx"
    t_first: float | None = None
    t_last = 0.0

    def deliver(t: float) -> None:
        for link in links.values():
            for t_arr, frame in link.deliver_until(t):
                usv_pipe.process(RawMessage(rx_topic, frame, int(round(t_arr * 1e9))))

    for msg in src:
        t = msg.log_time * 1e-9
        t_first = t if t_first is None else t_first
        t_last = t
        deliver(t)
        channel = msg.channel
        if channel.startswith("modem/"):
            continue
        if msg.robot == usv:
            usv_pipe.process(msg)
        elif msg.robot in auv_pipes:
            for frame in auv_pipes[msg.robot].process(msg):
                links[msg.robot].send(frame.data, t)
        if progress is not None:
            progress(t - t_first)
    deliver(float("inf"))
    usv_pipe.finish()
    wall = time.perf_counter() - wall0
    duration = (t_last - t_first) if t_first is not None else 0.0
    return write_outputs(out_dir, usv_pipe, wall, duration, auv_pipes, links, single_robot=cfg.replay.single_robot_baseline)


def write_outputs(
    out_dir: Path,
    usv_pipe: UsvPipeline,
    wall: float,
    duration: float,
    auv_pipes: dict[str, AuvPipeline] | None = None,
    links: dict[str, AcousticLink] | None = None,
    *,
    single_robot: bool = True,
) -> ReplayResult:
    """Write RECORDING.md's results of a finished USV half (replay or live) under ``out_dir``.

    ``auv_pipes`` and ``links`` (replay only) add what the AUVs sent; without them the dead-reckoning baselines
    and per-AUV metrics come from the keyframes the USV received. ``single_robot`` runs the single-robot sonar
    SLAM baseline on each AUV's own keyframe messages (replay only: it needs them all).
    """
    auv_pipes, links = auv_pipes or {}, links or {}
    usv = usv_pipe.robot
    out_dir.mkdir(parents=True, exist_ok=True)
    est = {r: tr.rows() for r, tr in usv_pipe.graph.estimate().items()}
    trajectories: dict[str, list[TrajectoryPose]] = {}
    auvs = list(usv_pipe.auv)
    unmerged = [r for r in auvs if not usv_pipe.graph.is_merged(r)]
    depth = {r: {k.index: k.depth for k in usv_pipe.auv[r]} for r in auvs}
    for robot, rows in est.items():
        trajectories[robot] = [TrajectoryPose(stamp, x, y, -depth.get(robot, {}).get(idx, 0.0), th) for idx, stamp, x, y, th in rows]
        write_tum(out_dir / "trajectories" / f"{robot}.tum", trajectories[robot])
    for robot in auvs:
        pipe = auv_pipes.get(robot)
        if pipe is not None:
            dr = [TrajectoryPose(k.message.stamp, k.message.pose[0], k.message.pose[1], -k.message.pose[2], k.message.pose[5]) for k in pipe.keyframes]
        else:
            dr = [TrajectoryPose(k.stamp, k.own[0], k.own[1], -k.depth, k.own[2]) for k in usv_pipe.auv[robot]]
        write_tum(out_dir / "baselines" / f"{robot}.dead_reckoning.tum", dr)
        if single_robot and pipe is not None:
            slam = SonarSlam(robot, usv_pipe.cfg)
            for k in pipe.keyframes:
                slam.add(k.message)
            depth_of = {k.message.keyframe_index: k.message.pose[2] for k in pipe.keyframes}
            rows = slam.estimate()
            write_tum(out_dir / "baselines" / f"{robot}.single_robot.tum", [TrajectoryPose(t, x, y, -depth_of.get(i, 0.0), th) for i, t, x, y, th in rows])
    # maps in the merged frame
    pose_of = {robot: {idx: (x, y, th) for idx, _, x, y, th in rows} for robot, rows in est.items()}
    lidar = [transform_points_2d(pose_of[usv][k.index], k.map_points) for k in usv_pipe.usv if k.index in pose_of.get(usv, {})]
    lidar_map = voxel_downsample_2d(np.vstack(lidar), 0.3) if lidar else np.zeros((0, 2))
    sonar_map = {}
    for robot in auvs:
        pts = [transform_points_2d(pose_of[robot][k.index], k.points) for k in usv_pipe.auv[robot] if k.index in pose_of.get(robot, {}) and len(k.points)]
        sonar_map[robot] = voxel_downsample_2d(np.vstack(pts), 0.2) if pts else np.zeros((0, 2))
    kept = {(r, usv_pipe.closures[r][k][0].auv_index, usv_pipe.closures[r][k][0].usv_index) for r in auvs for k in usv_pipe.kept[r]}
    closures_out = []
    markers = []
    for rec in usv_pipe.records:
        accepted = (rec.robot, rec.auv_index, rec.usv_index) in kept and usv_pipe.graph.is_merged(rec.robot)
        closures_out.append({**{k: getattr(rec, k) for k in rec.__dataclass_fields__}, "accepted": accepted})
        a = pose_of.get(rec.robot, {}).get(rec.auv_index)
        b = pose_of.get(usv, {}).get(rec.usv_index)
        if rec.gate and a is not None and b is not None and rec.robot not in unmerged:
            markers.append(ClosureMarker(a[:2], b[:2], accepted))
    (out_dir / "closures.json").write_text(json.dumps(closures_out, indent=1) + "\n")
    metrics = _metrics(usv, usv_pipe, auvs, auv_pipes, links, unmerged, wall, duration)
    write_metrics(out_dir / "metrics.json", metrics)
    merged = {r: t for r, t in trajectories.items() if r not in unmerged}
    merged_sonar = {r: p for r, p in sonar_map.items() if r not in unmerged}
    note = f"; not merged (own frames, not drawn): {', '.join(unmerged)}" if unmerged else ""
    plot_map(out_dir / "map.png", merged, lidar_map, merged_sonar, markers, title=f"merged estimate in the {usv} frame{note}")
    write_results_mcap(out_dir / "results.mcap", merged, lidar_map, merged_sonar, markers)
    return ReplayResult(out_dir, usv, trajectories, unmerged, metrics, usv_pipe, auv_pipes, links)


def _metrics(usv: str, usv_pipe: UsvPipeline, auvs: list[str], auv_pipes: dict[str, AuvPipeline], links: dict[str, AcousticLink], unmerged: list[str], wall: float, duration: float) -> dict[str, Any]:
    s = usv_pipe.stats
    timings = dict(s.timings_ms)
    for pipe in auv_pipes.values():
        for k, v in pipe.stats.timings_ms.items():
            timings.setdefault(k, []).extend(v)
    per_auv: dict[str, dict[str, Any]] = {}
    for r in auvs:
        per_auv[r] = {"keyframes_received": len(usv_pipe.auv[r])}
        pipe = auv_pipes.get(r)
        if pipe is not None:
            st = pipe.stats
            sizes = [k.message_bytes * 8 for k in pipe.keyframes]
            per_auv[r] |= {
                "keyframes_sent": st.keyframes,
                "keyframes_without_sonar": st.keyframes_without_sonar,
                "frames_sent": st.frames_sent,
                "bytes_sent": st.bytes_sent,
                "link_bps_mean": st.bytes_sent * 8 / duration if duration > 0 else 0.0,
                "message_bits_mean": float(np.mean(sizes)) if sizes else 0.0,
                "message_bits_max": float(np.max(sizes)) if sizes else 0.0,
                "contacts_mean": st.contacts / st.keyframes if st.keyframes else 0.0,
                "dvl_invalid": st.dvl_invalid,
                "dvl_lock_losses": st.dvl_lock_losses,
                "dvl_longest_outage_s": st.dvl_longest_outage_s,
                "imu_yaw_jumps": st.imu_yaw_jumps,
                "blank_pings": st.blank_pings,
                "ekf": pipe.ekf.stats.as_dict(),
                "units": st.units,
                "rejected_units": st.rejected,
            }
        if r in links:
            per_auv[r]["link"] = links[r].stats.as_dict()
        per_auv[r] |= {"closures_gated": len(usv_pipe.closures[r]), "pcm_kept": len(usv_pipe.kept[r]), "merged": r not in unmerged}
    return {
        "usv": usv,
        "duration_s": duration,
        "wall_s": wall,
        "realtime_factor": duration / wall if wall > 0 else 0.0,
        "keyframes": {usv: s.usv_keyframes, **{r: len(usv_pipe.auv[r]) for r in auvs}},
        "scans": s.scans,
        "candidates": s.candidates,
        "registrations_tried": s.registrations,
        "registrations_accepted": s.gate_passed,
        "pcm_kept": dict(s.pcm_kept),
        "messages_received": dict(s.messages),
        "messages_rejected": s.messages_rejected,
        "keyframes_dropped": dict(s.keyframes_dropped),
        "auv_restarts": dict(s.auv_restarts),
        "held_mb": {k: v / 2**20 for k, v in usv_pipe.held_bytes().items()},
        "frames": {**usv_pipe.reassembler.stats.summary(), **usv_pipe.reassembler.stats.as_dict()},
        "unmerged_auvs": unmerged,
        "auvs": per_auv,
        "timings": timing_summary(timings),
    }
