"""KISS-ICP settings for the USV's 10 Hz VLP-32C, compared on a simulated mission with ground truth.

The USV's revolutions of one mission are decoded and pre-processed once (as the USV pipeline does: IMU roll and
pitch, the LiDAR's height from its extrinsic); then every setting runs KISS-ICP over the same scans. Per setting:
the wall time per revolution (median, p90) and the drift of the odometry against ground truth, both started at
the first revolution: position RMSE over the run, final position error as a share of the distance travelled,
final heading error.

    python -m benchmarks.kiss_icp_sweep [MISSION.mcap ...] [--settings RANGE,VOXEL,POINTS ...]

Without a mission it simulates harbor, seed 1, 40 s, USV only.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drivers import vectornav
from drivers.replay import ReplaySource
from drivers.velodyne import RevolutionAssembler, Scan
from onboard_usv.config import UsvConfig
from onboard_usv.lidar_odometry import LidarOdometry
from onboard_usv.lidar_preprocess import preprocess_scan
from protocol.errors import WaterlineError
from protocol.geometry import wrap_angle
from tools.evaluate import truth_at

# (max_range m, voxel_size m, max_points_per_voxel): KISS-ICP's defaults for 100 m first, then a few changes
SETTINGS: tuple[tuple[float, float, int], ...] = (
    (100.0, 1.0, 20),
    (100.0, 0.5, 20),
    (100.0, 1.5, 20),
    (100.0, 1.0, 10),
    (60.0, 1.0, 20),
    (60.0, 1.5, 20),
    (60.0, 1.5, 10),
    (40.0, 1.0, 20),
)


@dataclass(frozen=True)
class SweepRow:
    max_range_m: float
    voxel_size_m: float
    max_points_per_voxel: int
    median_ms: float
    p90_ms: float
    rmse_m: float
    final_drift_pct: float
    final_yaw_deg: float


def usv_scans(mission: Path, cfg: UsvConfig) -> tuple[list[Scan], NDArray[np.float64]]:
    """The USV's pre-processed revolutions and the ground truth (x, y, yaw) at each revolution's stamp."""
    src = ReplaySource([mission])
    usvs = src.info.robots("usv")
    if len(usvs) != 1:
        raise WaterlineError(f"{mission}: want exactly one USV, found {usvs}")
    usv = usvs[0]
    lidar = src.info.extrinsic(usv, "velodyne")
    if (lidar.x, lidar.y, lidar.roll, lidar.pitch, lidar.yaw) != (0.0, 0.0, 0.0, 0.0, 0.0):
        raise WaterlineError(f"{mission}: the sweep takes a LiDAR mounted straight above the body origin only")
    pre = cfg.lidar_preprocess.model_copy(update={"lidar_height_m": lidar.z})
    imu_mount = src.info.extrinsic(usv, "imu")
    assembler = RevolutionAssembler(cfg.velodyne)
    roll_pitch = (0.0, 0.0)
    scans: list[Scan] = []
    src = ReplaySource([mission], topics=[f"/{usv}/velodyne/packets", f"/{usv}/imu/raw"])
    for msg in src:
        if msg.channel == "imu/raw":
            rec = vectornav.decode_unit(msg.data)
            att = vectornav.attitude_from(rec) if rec is not None else None
            if att is not None:
                body = vectornav.body_attitude(att, imu_mount)
                roll_pitch = (body.roll, body.pitch)
        else:
            scans += [preprocess_scan(s, *roll_pitch, pre) for s in assembler.feed_many([msg.data], [msg.log_time])]
    truth = truth_at(src.ground_truth(usv), np.array([s.stamp_ns * 1e-9 for s in scans]))
    src.close()
    return scans, truth


def _relative(truth: NDArray[np.float64]) -> NDArray[np.float64]:
    """Ground truth in the frame of its first pose (where the odometry starts)."""
    x0, y0, t0 = truth[0]
    c, s = math.cos(t0), math.sin(t0)
    dx, dy = truth[:, 0] - x0, truth[:, 1] - y0
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(truth[:, 2] - t0)])


def run(mission: Path, settings: tuple[tuple[float, float, int], ...] = SETTINGS) -> Iterator[SweepRow]:
    """One row per setting, as each finishes."""
    cfg = UsvConfig()
    scans, truth = usv_scans(mission, cfg)
    if len(scans) < 2:
        raise WaterlineError(f"{mission}: fewer than two LiDAR revolutions")
    ref = _relative(truth)
    travelled = float(np.sum(np.hypot(*np.diff(ref[:, :2], axis=0).T)))
    for max_range, voxel, per_voxel in settings:
        odo = LidarOdometry(
            cfg.odometry.model_copy(update={"max_range_m": max_range, "voxel_size_m": voxel, "max_points_per_voxel": per_voxel})
        )
        est = []
        for s in scans:
            pose = odo.register(s)
            est.append((pose[0, 3], pose[1, 3], math.atan2(pose[1, 0], pose[0, 0])))
        e = np.asarray(est)
        err = np.hypot(*(e[:, :2] - ref[:, :2]).T)
        ms = 1e3 * np.asarray(odo.timings_s)
        yield SweepRow(
            max_range,
            voxel,
            per_voxel,
            float(np.median(ms)),
            float(np.percentile(ms, 90)),
            float(np.sqrt(np.mean(err**2))),
            100.0 * float(err[-1]) / max(travelled, 1e-9),
            math.degrees(abs(float(wrap_angle(e[-1, 2] - ref[-1, 2])))),
        )


def _print_table(rows: Iterable[SweepRow]) -> None:
    print(
        f"{'range m':>8}{'voxel m':>8}{'pts/vox':>8}{'med ms':>8}{'p90 ms':>8}{'rmse m':>8}{'drift %':>8}{'yaw deg':>8}",
        flush=True,
    )
    for r in rows:
        print(
            f"{r.max_range_m:>8.0f}{r.voxel_size_m:>8.2f}{r.max_points_per_voxel:>8}{r.median_ms:>8.1f}{r.p90_ms:>8.1f}"
            f"{r.rmse_m:>8.3f}{r.final_drift_pct:>8.2f}{r.final_yaw_deg:>8.2f}",
            flush=True,
        )


def _setting(text: str) -> tuple[float, float, int]:
    """``RANGE,VOXEL,POINTS`` (m, m, points per voxel)."""
    r, v, p = text.split(",")
    return float(r), float(v), int(p)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="*", type=Path, help="default: simulate harbor, seed 1, 40 s, USV only")
    ap.add_argument(
        "--settings", nargs="+", type=_setting, default=SETTINGS, help="RANGE,VOXEL,POINTS triples (default: SETTINGS)"
    )
    args = ap.parse_args(argv)
    settings = tuple(args.settings)
    if args.missions:
        for mission in args.missions:
            print(mission.name, flush=True)
            _print_table(run(mission, settings))
        return
    from tools.sim.cli import sim

    with tempfile.TemporaryDirectory() as tmp:
        mission = Path(tmp) / "harbor_seed1.mcap"
        sim("harbor", 1, 40.0, 0, mission)
        _print_table(run(mission, settings))


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
