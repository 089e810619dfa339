"""Drift of the USV's LiDAR front end alone (KISS-ICP, static-voxel map, gyro-aided heading) on simulated missions.

Each mission's USV topics run through :class:`onboard_usv.lidar_frontend.LidarFrontEnd` exactly as in a replay
(no loop closure, no graph); the keyframes' odometry poses are compared with ground truth after one SE(2) fit:
RMSE and final error (m), the largest per-keyframe step error (m) that a moving boat's drag shows up as, how far
the keyframes move with the hull's tilt (the least-squares slope of their position error, drift removed, across
the track against the true roll and along it against the true pitch, m/rad: -h and +h for a pose that follows a
LiDAR h above a hull turning about its body origin, 0 for the body origin's own), how much longer or shorter the
keyframes' path is than the true one (%, the odometry's scale: a registration that holds a structure only weakly
along it measures too little of the motion); and its cost: the CPU time of
the whole front end (reading the file included) and the wall time of its
``lidar_odometry`` stage (KISS-ICP on one thread as in a replay's LiDAR front-end process; on a shared machine
it can exceed the CPU time). Each pair of a ``--static-confirm-s`` value (0 = every point in the map, as plain
KISS-ICP), a ``--compass-time-constant-s`` value (``none`` = the gyro's rates alone) and a
``--motion-time-constant-s`` value (0 = KISS-ICP's last-scan motion) and a ``--voxel-size-m`` value (KISS-ICP's
map voxel) is one run; the last lines give each compass time constant's mean RMSE over the missions and the
shortest one within 10 % of the best mean.

    python -m benchmarks.lidar_drift MISSION.mcap [...] [--static-confirm-s 0 10]
        [--compass-time-constant-s none 300 600] [--motion-time-constant-s 0 1] [--voxel-size-m 1 1.5]
        [--config CFG] [--workers N]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.field_table import machine
from benchmarks.heading_sweep import shortest_within, time_constant
from drivers.replay import GroundTruthPose, ReplaySource
from drivers.topics import IMU_RAW, VELODYNE_PACKETS, robot_topic
from onboard_usv.lidar_frontend import LidarFrontEnd
from protocol.geometry import FloatArray, se2_between, transform_points_2d
from protocol.timings import Timings
from tools.config import WaterlineConfig, load_config
from tools.evaluate import error_stats, fit_se2, truth_at
from tools.lidar_process import kiss_on_one_thread


@dataclass(frozen=True)
class DriftRow:
    mission: str
    static_confirm_s: float
    compass_time_constant_s: float | None
    motion_time_constant_s: float
    voxel_size_m: float
    keyframes: int
    rmse_m: float
    final_m: float
    worst_step_m: float
    sway_per_roll_m: float
    surge_per_pitch_m: float
    path_scale_pct: float
    cpu_s: float  # the whole front end's process time
    odometry_s: float  # the lidar_odometry stage's wall time


def front_end_drift(mission: Path, cfg: WaterlineConfig) -> DriftRow:
    """Run the USV's LiDAR front end over one mission and measure its drift against ground truth."""
    src = ReplaySource([mission])
    usv = src.info.robots("usv")[0]
    src.topics = [robot_topic(usv, VELODYNE_PACKETS), robot_topic(usv, IMU_RAW)]
    timings = Timings()
    cpu0 = time.process_time()
    front = LidarFrontEnd(usv, src.info, kiss_on_one_thread(cfg.usv), timings)
    for msg in src:
        front.feed(msg)
    keyframes = front.keyframes + front.finish()
    cpu_s = time.process_time() - cpu0
    est = np.array([k.odom for k in keyframes])
    gt, stamps = src.ground_truth(usv), np.array([k.stamp for k in keyframes])
    true = truth_at(gt, stamps)
    aligned = transform_points_2d(fit_se2(est[:, :2], true[:, :2]), est[:, :2])
    stats = error_stats(aligned, true[:, :2])
    sway, surge = tilt_slopes(aligned - true[:, :2], true[:, 2], tilt_at(gt, stamps))
    poses = [(tuple(map(float, e)), tuple(map(float, t))) for e, t in zip(est, true, strict=True)]
    steps = [
        math.dist(se2_between(e0, e1)[:2], se2_between(t0, t1)[:2])  # type: ignore[arg-type]
        for (e0, t0), (e1, t1) in zip(poses[:-1], poses[1:], strict=True)
    ]
    return DriftRow(
        mission.stem,
        cfg.usv.odometry.static_confirm_s,
        cfg.usv.odometry.compass_time_constant_s,
        cfg.usv.odometry.motion_time_constant_s,
        cfg.usv.odometry.voxel_size_m,
        len(keyframes),
        stats.rmse,
        stats.final,
        float(max(steps, default=0.0)),
        sway,
        surge,
        path_scale_pct(est[:, :2], true[:, :2]),
        cpu_s,
        sum(timings.ms.get("lidar_odometry", [])) / 1e3,
    )


def path_scale_pct(est_xy: FloatArray, true_xy: FloatArray) -> float:
    """How much longer (+) or shorter (-) the estimated path through (N, 2) positions is than the true one (%)."""
    true_length = float(np.linalg.norm(np.diff(true_xy, axis=0), axis=1).sum())
    if true_length <= 0.0:
        return math.nan
    return 100.0 * (float(np.linalg.norm(np.diff(est_xy, axis=0), axis=1).sum()) / true_length - 1.0)


def tilt_at(gt: Sequence[GroundTruthPose], stamps: FloatArray) -> FloatArray:
    """(N, 2) roll and pitch (rad, ZYX) of ground truth linearly interpolated at ``stamps`` (seconds)."""
    t = np.array([g.t_ns * 1e-9 for g in gt])
    _, pitch, roll = Rotation.from_quat([g.quat_xyzw for g in gt]).as_euler("ZYX").T
    return np.column_stack([np.interp(stamps, t, roll), np.interp(stamps, t, pitch)])


def tilt_slopes(error_xy: FloatArray, yaw: FloatArray, roll_pitch: FloatArray, half_window: int = 5) -> tuple[float, float]:
    """Least-squares slopes (m/rad) of the position errors (N, 2, world frame) across the track against roll and
    along it against pitch, both with their centred mean over ``half_window`` keyframes either side removed (the
    slow drift), the errors turned into the true heading's axes."""
    if len(error_xy) < 3:
        return math.nan, math.nan
    local, tilt = _detrended(error_xy, half_window), _detrended(roll_pitch, half_window)
    c, s = np.cos(yaw), np.sin(yaw)
    along, across = c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1]
    return _slope(tilt[:, 0], across), _slope(tilt[:, 1], along)


def _detrended(v: FloatArray, half_window: int) -> FloatArray:
    n = len(v)
    return np.asarray(v - np.array([v[max(0, i - half_window) : i + half_window + 1].mean(axis=0) for i in range(n)]))


def _slope(x: FloatArray, y: FloatArray) -> float:
    x = x - x.mean()
    return float(x @ (y - y.mean()) / (x @ x)) if x @ x > 0 else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="+", type=Path)
    ap.add_argument("--static-confirm-s", type=float, nargs="+", default=[0.0, 10.0])
    ap.add_argument(
        "--compass-time-constant-s",
        type=time_constant,
        nargs="+",
        default=None,
        help="usv.odometry.compass_time_constant_s values, 'none' for the gyro alone (default: the config's).",
    )
    ap.add_argument(
        "--motion-time-constant-s",
        type=float,
        nargs="+",
        default=None,
        help="usv.odometry.motion_time_constant_s values, 0 for KISS-ICP's last-scan motion (default: the config's).",
    )
    ap.add_argument(
        "--voxel-size-m",
        type=float,
        nargs="+",
        default=None,
        help="usv.odometry.voxel_size_m values, KISS-ICP's map voxel (default: the config's).",
    )
    ap.add_argument("--config", type=Path, default=None, help="A waterline config file (default: the defaults).")
    ap.add_argument("--workers", type=int, default=1, help="runs at once, one process each")
    args = ap.parse_args()
    base = load_config(args.config)
    taus = args.compass_time_constant_s or [base.usv.odometry.compass_time_constant_s]
    motions = args.motion_time_constant_s or [base.usv.odometry.motion_time_constant_s]
    voxels = args.voxel_size_m or [base.usv.odometry.voxel_size_m]
    print(
        "| mission | static_confirm_s | compass τ (s) | motion τ (s) | voxel (m) | keyframes | RMSE (m) | final (m) | "
        "worst step (m) | sway per roll (m/rad) | surge per pitch (m/rad) | path length (%) | CPU (s) | KISS-ICP wall (s) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    settings = [(c, t, v, x) for c in args.static_confirm_s for t in taus for v in motions for x in voxels]
    rmse: dict[tuple[float, float | None, float, float], list[float]] = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        runs = [(s, pool.submit(front_end_drift, mission, _with(base, *s))) for mission in args.missions for s in settings]
        for setting, future in runs:
            r = future.result()
            rmse.setdefault(setting, []).append(r.rmse_m)
            print(
                f"| {r.mission} | {r.static_confirm_s:g} | {_tau_text(r.compass_time_constant_s)} | "
                f"{r.motion_time_constant_s:g} | {r.voxel_size_m:g} | {r.keyframes} | {r.rmse_m:.2f} | {r.final_m:.2f} | "
                f"{r.worst_step_m:.2f} | {r.sway_per_roll_m:.2f} | {r.surge_per_pitch_m:.2f} | {r.path_scale_pct:+.1f} | "
                f"{r.cpu_s:.1f} | {r.odometry_s:.1f} |",
                flush=True,
            )
    for confirm, motion, voxel in [(c, v, x) for c in args.static_confirm_s for v in motions for x in voxels]:
        means = {t: float(np.mean(rmse[(confirm, t, motion, voxel)])) for t in taus}
        print(
            f"\nstatic_confirm_s {confirm:g}, motion τ {motion:g} s, voxel {voxel:g} m, mean RMSE (m): "
            + ", ".join(f"{_tau_text(t)} {m:.2f}" for t, m in means.items())
        )
        print(f"shortest compass time constant within 10% of the best mean RMSE: {_tau_text(choice(means, 0.10))}")
    print(f"\nprinted on: {machine()}")


def choice(mean_rmse_m: Mapping[float | None, float], within: float) -> float | None:
    """The shortest time constant whose mean RMSE is within ``within`` of the best one's; None (the gyro alone, no
    pull toward the compass) counts as the longest."""
    chosen = shortest_within({math.inf if t is None else t: m for t, m in mean_rmse_m.items()}, within)
    return None if math.isinf(chosen) else chosen


def _with(
    cfg: WaterlineConfig,
    static_confirm_s: float,
    compass_time_constant_s: float | None,
    motion_time_constant_s: float,
    voxel_size_m: float,
) -> WaterlineConfig:
    update = {
        "static_confirm_s": static_confirm_s,
        "compass_time_constant_s": compass_time_constant_s,
        "motion_time_constant_s": motion_time_constant_s,
        "voxel_size_m": voxel_size_m,
    }
    return cfg.model_copy(update={"usv": cfg.usv.model_copy(update={"odometry": cfg.usv.odometry.model_copy(update=update)})})


def _tau_text(tau: float | None) -> str:
    return "none" if tau is None else f"{tau:g}"


if __name__ == "__main__":
    main()
