"""The AUVs' dead reckoning against ground truth for each gyro-compass time constant (``auv.heading``).

Each AUV's DVL, IMU and depth units of a mission run through :class:`onboard_auv.pipeline.AuvPipeline` exactly as
in a replay (the sonar is left out: it does not move the EKF); the EKF's pose after every DVL unit is compared
with the truth: the position RMSE after one SE(2) fit (as ``waterline eval`` scores dead reckoning) and the RMS
change of the heading error over ``--window-s`` (what bends a sonar submap of that span; 175 s is the default
30-keyframe window at 0.5 m/s). ``none`` is the IMU's heading as it is.

    python -m benchmarks.heading_sweep MISSION.mcap [...] [--time-constants none 300 1200] [--config CFG]

The summary row per time constant is the mean over every mission's AUVs, and the choice printed is the shortest
time constant whose mean RMSE is within ``--within`` (10 %) of the best: the shorter the time constant, the
sooner a gyro bias is learned.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.field_table import machine
from drivers.replay import ReplaySource
from drivers.source import RawMessage, RobotInfo
from drivers.topics import DVL_RAW, IMU_RAW, MAVLINK_RAW, robot_topic
from onboard_auv.pipeline import AuvPipeline
from protocol.geometry import FloatArray, transform_points_2d
from tools.config import WaterlineConfig, load_config
from tools.evaluate import error_stats, fit_se2, truth_at


@dataclass(frozen=True, slots=True)
class HeadingRow:
    mission: str
    robot: str
    time_constant_s: float | None
    rmse_m: float  # after one SE(2) fit
    heading_change_deg: float  # RMS change of the heading error over the window


def dead_reckoning(messages: Sequence[RawMessage], robot: str, info: RobotInfo, cfg: WaterlineConfig) -> FloatArray:
    """(K, 4) time (s), x, y, yaw of the AUV's EKF after every DVL unit, once it is ready."""
    pipe = AuvPipeline(robot, 1, info, cfg.auv, cfg.frames)
    rows = []
    for msg in messages:
        pipe.process(msg)
        if msg.channel == DVL_RAW and pipe.ekf.ready:
            x, y, _, _, _, yaw = pipe.ekf.pose()
            rows.append((msg.log_time * 1e-9, x, y, yaw))
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def scores(track: FloatArray, truth: FloatArray, window_s: float) -> tuple[float, float]:
    """(position RMSE after an SE(2) fit, m; RMS change of the heading error over ``window_s``, degrees) of a
    (K, 4) track against the (K, 3) truth at its times."""
    fit = fit_se2(track[:, 1:3], truth[:, :2])
    rmse = error_stats(transform_points_2d(fit, track[:, 1:3]), truth[:, :2]).rmse
    err = np.unwrap(track[:, 3]) - np.unwrap(truth[:, 2])
    later = np.searchsorted(track[:, 0], track[:, 0] + window_s)
    ok = later < len(track)
    change = err[later[ok]] - err[ok]
    return rmse, math.degrees(float(np.sqrt(np.mean(change**2)))) if change.size else math.nan


def sweep(mission: Path, cfg: WaterlineConfig, time_constants: Sequence[float | None], window_s: float) -> list[HeadingRow]:
    """One row per AUV of the mission and time constant (each AUV's units read once)."""
    src = ReplaySource([mission])
    out = []
    for robot in src.info.robots("auv"):
        messages = list(src.select([robot_topic(robot, c) for c in (DVL_RAW, IMU_RAW, MAVLINK_RAW)]))
        gt = src.ground_truth(robot)
        for tc in time_constants:
            heading = cfg.auv.heading.model_copy(update={"compass_time_constant_s": tc})
            c = cfg.model_copy(update={"auv": cfg.auv.model_copy(update={"heading": heading})})
            track = dead_reckoning(messages, robot, src.info, c)
            out.append(HeadingRow(mission.stem, robot, tc, *scores(track, truth_at(gt, track[:, 0]), window_s)))
    return out


def choice(rows: Sequence[HeadingRow], within: float) -> float | None:
    """The shortest time constant (None, the compass alone, counts as the shortest) whose mean RMSE over the
    rows is within ``within`` of the best mean."""
    tcs = list(dict.fromkeys(r.time_constant_s for r in rows))
    mean = {0.0 if tc is None else tc: float(np.mean([r.rmse_m for r in rows if r.time_constant_s == tc])) for tc in tcs}
    chosen = shortest_within(mean, within)
    return None if chosen == 0.0 else chosen


def shortest_within(mean_rmse_m: Mapping[float, float], within: float) -> float:
    """The shortest time constant whose mean RMSE is within ``within`` (a fraction) of the best one's."""
    best = min(mean_rmse_m.values())
    return min(tc for tc, m in mean_rmse_m.items() if m <= (1.0 + within) * best)


def time_constant(text: str) -> float | None:
    """A time constant (s) from the command line, ``none`` for None."""
    return None if text.lower() == "none" else float(text)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="+", type=Path)
    ap.add_argument("--time-constants", type=time_constant, nargs="+", default=[None, 300.0, 600.0, 1200.0, 2400.0, 4800.0])
    ap.add_argument("--window-s", type=float, default=175.0, help="span of the heading error's change (s)")
    ap.add_argument("--within", type=float, default=0.1, help="tolerance on the best mean RMSE for the choice")
    ap.add_argument("--config", type=Path, default=None, help="A waterline config file (default: the defaults).")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    print(f"| mission | AUV | time constant (s) | RMSE (m) | heading error change over {args.window_s:g} s (deg) |")
    print("| --- | --- | --- | --- | --- |")
    rows: list[HeadingRow] = []
    for mission in args.missions:
        for r in sweep(mission, cfg, args.time_constants, args.window_s):
            rows.append(r)
            tc = "none" if r.time_constant_s is None else f"{r.time_constant_s:g}"
            print(f"| {r.mission} | {r.robot} | {tc} | {r.rmse_m:.2f} | {r.heading_change_deg:.2f} |", flush=True)
    for tc in args.time_constants:
        mine = [r for r in rows if r.time_constant_s == tc]
        name = "none" if tc is None else f"{tc:g}"
        rmse, change = np.mean([r.rmse_m for r in mine]), np.mean([r.heading_change_deg for r in mine])
        print(f"| **mean** | {len({(r.mission, r.robot) for r in mine})} AUVs | {name} | {rmse:.2f} | {change:.2f} |")
    chosen = choice(rows, args.within)
    print(
        f"\nshortest time constant within {args.within:.0%} of the best mean RMSE: {'none' if chosen is None else f'{chosen:g} s'}"
    )
    print(f"printed on: {machine()}")


if __name__ == "__main__":
    main()
