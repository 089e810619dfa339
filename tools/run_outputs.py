"""What a finished USV half writes under its output folder (replay or live): docs/RECORDING.md "Results".

``trajectories/<robot>.tum`` (merged frame; an AUV that never merged stays in its own frame and its file says so
in a comment line), ``baselines/<robot>.{dead_reckoning,single_robot}.tum``, ``closures.json`` (LiDAR to sonar),
``inter_auv_closures.json`` (sonar to sonar between AUV segments), ``revisit_closures.json`` (each robot with
itself), ``metrics.json``, ``map.png`` and ``results.mcap``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from drivers.source import RobotInfo
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.loop_closer import Attempt
from onboard_usv.outputs import plot_map, timing_summary, write_metrics, write_tum
from onboard_usv.pipeline import UsvResult
from onboard_usv.sonar_slam import SonarSlam
from protocol.trajectory import Trajectory
from tools.config import WaterlineConfig
from tools.results_mcap import ResultsMcap, SnapshotPublisher, Snapshots
from tools.run_loop import RunStats

LinkSource = Literal["recorded", "simulated"]


@dataclass
class ReplayResult:
    """What a run produced: the USV half's result, the AUV halves (replay only), the metrics, where it wrote."""

    out_dir: Path
    usv: str
    result: UsvResult
    trajectories: dict[str, Trajectory]
    unmerged: list[str]
    metrics: dict[str, Any]
    auv_pipes: dict[str, AuvPipeline]


def _frame_comment(robot: str, merged: bool, usv: str) -> str:
    return (
        f"# waterline: {robot} in the merged frame ({usv})" if merged else f"# waterline: {robot} in its own frame (not merged)"
    )


def write_outputs(
    out_dir: Path,
    res: UsvResult,
    run: RunStats,
    cfg: WaterlineConfig,
    auv_pipes: Mapping[str, AuvPipeline] | None = None,
    link_stats: Mapping[str, dict[str, int]] | None = None,
    *,
    snapshots: Snapshots | None = None,
    link_source: LinkSource = "recorded",
) -> ReplayResult:
    """Write the results of a finished USV half under ``out_dir``.

    ``snapshots`` (tools.results_mcap) published the estimate while it grew; its final snapshot is published here
    and its outputs closed (without it, ``results.mcap`` holds the final snapshot only). ``link_source`` says where
    the USV's modem frames came from (``metrics.json``: ``link_source``).

    ``auv_pipes`` and ``link_stats`` (replay only) add what the AUVs sent; without them the dead-reckoning
    baselines and per-AUV metrics come from the keyframes the USV received. The single-robot sonar SLAM baseline
    (``replay.single_robot_baseline``) needs each AUV's own keyframe messages, so it runs in replay only.
    """
    auv_pipes, link_stats = dict(auv_pipes or {}), dict(link_stats or {})
    usv = res.usv
    out_dir.mkdir(parents=True, exist_ok=True)
    if snapshots is None:
        snapshots = Snapshots(
            usv, lambda: res, SnapshotPublisher(RobotInfo({}), cfg.outputs, [ResultsMcap(out_dir / "results.mcap")])
        )
    view = snapshots.finish(res, snapshots.last_ns if snapshots.last_ns is not None else run.last_ns or 0)
    auvs = list(res.auv_keyframes)
    unmerged = [r for r in auvs if r not in res.merged]
    trajectories = view.trajectories
    for robot, poses in trajectories.items():
        write_tum(out_dir / "trajectories" / f"{robot}.tum", poses, _frame_comment(robot, robot in res.merged, usv))
    for robot in auvs:
        pipe = auv_pipes.get(robot)
        if pipe is not None:  # the AUV's own dead reckoning, every keyframe it sent
            dr = pipe.trajectory()
        else:  # the keyframes the USV received
            kfs = res.auv_keyframes[robot]
            dr = Trajectory.from_se2([k.stamp for k in kfs], [k.own for k in kfs], [k.z for k in kfs], [k.index for k in kfs])
        write_tum(out_dir / "baselines" / f"{robot}.dead_reckoning.tum", dr)
        if cfg.replay.single_robot_baseline and pipe is not None:
            write_tum(out_dir / "baselines" / f"{robot}.single_robot.tum", _single_robot(robot, pipe, cfg))
    closures_out = []
    for att in res.attempts:
        src, tgt = att.source, att.target
        accepted = att in res.kept_attempts and src.robot in res.merged
        closures_out.append(
            {
                "robot": src.robot,
                "auv_index": src.index,
                "usv_index": tgt.index,
                "auv_stamp": src.stamp,
                "usv_stamp": tgt.stamp,
                "pose": list(att.pose),
                "overlap": att.overlap,
                "rmse": att.rmse,
                "score": att.score,
                "ambiguity": att.ambiguity,
                "conditioning": att.conditioning,
                "target_overlap": att.target_overlap,
                "gate": att.gate,
                "guided": att.guided,
                "accepted": accepted,
            }
        )
    (out_dir / "closures.json").write_text(json.dumps(closures_out, indent=1) + "\n")
    between_out = [
        _pair_row(att, att in res.inter_auv_kept and {att.source.robot, att.target.robot} <= res.merged)
        for att in res.inter_auv_attempts
    ]
    (out_dir / "inter_auv_closures.json").write_text(json.dumps(between_out, indent=1) + "\n")
    revisits_out = [_pair_row(att, att in res.revisit_kept) for att in res.revisit_attempts]
    (out_dir / "revisit_closures.json").write_text(json.dumps(revisits_out, indent=1) + "\n")
    metrics = _metrics(res, auv_pipes, link_stats, unmerged, run) | {"link_source": link_source}
    write_metrics(out_dir / "metrics.json", metrics)
    merged = {r: t for r, t in trajectories.items() if r not in unmerged}
    merged_sonar = {r: p for r, p in view.sonar_map.items() if r not in unmerged}
    note = f"; not merged (own frames, not drawn): {', '.join(unmerged)}" if unmerged else ""
    plot_map(
        out_dir / "map.png", merged, view.lidar_map, merged_sonar, view.markers, title=f"merged estimate in the {usv} frame{note}"
    )
    return ReplayResult(out_dir, usv, res, trajectories, unmerged, metrics, auv_pipes)


def _single_robot(robot: str, pipe: AuvPipeline, cfg: WaterlineConfig) -> Trajectory:
    slam = SonarSlam(robot, cfg.usv)
    for k in pipe.keyframes:
        slam.add(k.message)
    tr = slam.estimate()
    if tr is None:
        return Trajectory.empty()
    z_of = {k.message.keyframe_index: k.message.pose[2] for k in pipe.keyframes}
    return tr.with_z(np.array([z_of.get(int(i), 0.0) for i in tr.index]))


def _auv_metrics(pipe: AuvPipeline, duration_s: float) -> dict[str, Any]:
    st = pipe.stats
    sizes = [k.message_bytes * 8 for k in pipe.keyframes]
    return {
        "keyframes_sent": st.keyframes,
        "keyframes_without_sonar": st.keyframes_without_sonar,
        "frames_sent": st.frames_sent,
        "bytes_sent": st.bytes_sent,
        "link_bps_mean": st.bytes_sent * 8 / duration_s if duration_s > 0 else 0.0,
        "message_bits_mean": float(np.mean(sizes)) if sizes else 0.0,
        "message_bits_max": float(np.max(sizes)) if sizes else 0.0,
        "contacts_mean": st.contacts / st.keyframes if st.keyframes else 0.0,
        "dvl_invalid": st.dvl_invalid,
        "dvl_lock_losses": st.dvl_lock_losses,
        "dvl_longest_outage_s": st.dvl_longest_outage_s,
        "imu_yaw_jumps": st.imu_yaw_jumps,
        "heading": None
        if pipe.heading is None
        else {"restarts": pipe.heading.restarts, "gyro_bias_radps": pipe.heading.bias_radps},
        "blank_pings": st.blank_pings,
        "ekf": pipe.ekf.stats.as_dict(),
        "units": st.units,
        "rejected_units": st.rejected,
    }


def _metrics(
    res: UsvResult,
    auv_pipes: Mapping[str, AuvPipeline],
    link_stats: Mapping[str, dict[str, int]],
    unmerged: list[str],
    run: RunStats,
) -> dict[str, Any]:
    timings = {k: list(v) for k, v in res.timings_ms.items()}
    for pipe in auv_pipes.values():
        for k, v in pipe.stats.timings_ms.items():
            timings.setdefault(k, []).extend(v)
    per_auv: dict[str, dict[str, Any]] = {}
    for r, chain in res.auv_keyframes.items():
        per_auv[r] = {"keyframes_received": len(chain)}
        if r in auv_pipes:
            per_auv[r] |= _auv_metrics(auv_pipes[r], run.duration_s)
        if r in link_stats:
            per_auv[r]["link"] = link_stats[r]
        per_auv[r] |= {
            "closures_gated": res.gated[r],
            "pcm_kept": len(res.kept[r]),
            "revisit_closures": res.revisits(r),
            "inter_auv_closures": res.inter_auv(r),
            "merged": r not in unmerged,
        }
    c = res.chains
    return {
        "usv": res.usv,
        "duration_s": run.duration_s,
        "wall_s": run.wall_s,
        "realtime_factor": run.realtime_factor,
        "process_cpu_s": dict(run.cpu_s),
        "keyframes": {res.usv: len(res.usv_keyframes), **{r: len(k) for r, k in res.auv_keyframes.items()}},
        "usv_revisit_closures": res.revisits(res.usv),
        "scans": res.scans,
        "candidates": res.closer.candidates,
        "registrations_tried": res.closer.registrations,
        "registrations_accepted": res.closer.gate_passed,
        "registrations_compass_window": res.closer.compass_window,
        "registrations_full_turn": res.closer.full_turn,
        "candidates_deferred": res.scheduler.candidates_deferred,
        "candidates_dropped": res.scheduler.candidates_dropped,
        "registration_cost_ms": res.registration_cost_ms,
        "pcm_kept": {r: len(k) for r, k in res.kept.items() if res.gated[r]},
        "messages_received": dict(c.messages),
        "messages_rejected": c.messages_rejected,
        "keyframes_dropped": dict(c.keyframes_dropped),
        "auv_restarts": dict(c.auv_restarts),
        "held_mb": {k: v / 2**20 for k, v in res.held_bytes.items()},
        "graph_factors": res.factor_count,
        "merges": {r: res.merges.get(r, 0) for r in res.auv_keyframes},
        "unmerges": {r: res.unmerges.get(r, 0) for r in res.auv_keyframes},
        "remerges": {r: max(res.merges.get(r, 0) - 1, 0) for r in res.auv_keyframes},
        "dvl_scale": dict(res.dvl_scales),
        "frames": {**res.frames.summary(), **res.frames.as_dict()},
        "unmerged_auvs": unmerged,
        "auvs": per_auv,
        "timings": timing_summary(timings),
    }


def _pair_row(att: Attempt, accepted: bool) -> dict[str, Any]:
    """A registration between two keyframes of any robots (``inter_auv_closures.json``, ``revisit_closures.json``):
    keyframe b of robot_b in the frame of keyframe a of robot_a, both stamps in each robot's clock."""
    return {
        "robot_a": att.target.robot,
        "index_a": att.target.index,
        "stamp_a": att.target.stamp,
        "robot_b": att.source.robot,
        "index_b": att.source.index,
        "stamp_b": att.source.stamp,
        "pose": list(att.pose),
        "overlap": att.overlap,
        "ambiguity": att.ambiguity,
        "gate": att.gate,
        "guided": att.guided,
        "accepted": accepted,
    }
