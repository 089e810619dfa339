"""Whether an evaluated run's closures lean one way: ``python -m benchmarks.closure_bias LABEL=RUN_DIR...``.

``eval.json`` holds each LiDAR-to-sonar closure's error against the truth in the true AUV keyframe's frame (x
forward, y left, theta). Scattered errors average out in the graph; a mean that stands out from their spread is a
bias that every closure of the AUV carries into the merged estimate (a sensor placed wrong on the AUV, its points
placed wrong along their beams, a time offset, a submap stacked on a dead reckoning whose scale is off). Per AUV
this prints the accepted correct closures' mean error and its spread, and how much longer or shorter than the true
path the AUV's dead reckoning is (``baselines/<auv>.dead_reckoning.tum`` against ``truth/<auv>.tum``).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.field_table import machine
from benchmarks.lidar_drift import path_scale_pct
from onboard_usv.outputs import read_tum


@dataclass(frozen=True)
class ClosureBias:
    """Mean and standard deviation of the accepted correct closures' errors of one AUV."""

    robot: str
    closures: int
    forward_m: float
    left_m: float
    heading_deg: float
    spread_m: tuple[float, float]
    dead_reckoning_scale_pct: float


def closure_bias(run: Path) -> list[ClosureBias]:
    """Per AUV with accepted correct closures in `run` (``waterline replay`` then ``waterline eval``)."""
    ev = json.loads((run / "eval.json").read_text())
    closures = json.loads((run / "closures.json").read_text())
    errors = np.asarray(ev["loop_closures"]["errors"], dtype=np.float64).reshape(-1, 3)
    correct = np.asarray(ev["loop_closures"]["correct"], dtype=bool)
    accepted = np.array([bool(c.get("accepted", False)) for c in closures], dtype=bool)
    robots = np.array([c["robot"] for c in closures])
    out = []
    for robot in sorted(set(robots.tolist())):
        e = errors[accepted & correct & (robots == robot)]
        if len(e):
            mean, spread = e.mean(axis=0), e[:, :2].std(axis=0)
            spread_m = (float(spread[0]), float(spread[1]))
            scale = _dead_reckoning_scale_pct(run, robot)
            out.append(ClosureBias(robot, len(e), float(mean[0]), float(mean[1]), math.degrees(mean[2]), spread_m, scale))
    return out


def _dead_reckoning_scale_pct(run: Path, robot: str) -> float:
    """How much longer (+) or shorter (-) than its true path the AUV's dead reckoning is (%; NaN without the files)."""
    dr, truth = run / "baselines" / f"{robot}.dead_reckoning.tum", run / "truth" / f"{robot}.tum"
    if not (dr.is_file() and truth.is_file()):
        return math.nan
    est, true = read_tum(dr), read_tum(truth)
    t = est.stamp
    true_xy = np.column_stack([np.interp(t, true.stamp, true.xy[:, 0]), np.interp(t, true.stamp, true.xy[:, 1])])
    return path_scale_pct(est.xy, true_xy)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    args = ap.parse_args(argv)
    print(
        "| run | AUV | accepted correct closures | mean forward (m) | mean left (m) | mean heading (deg) | "
        "spread forward / left (m) | dead reckoning's path (%) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for item in args.runs:
        label, _, path = item.rpartition("=")
        for b in closure_bias(Path(path)):
            print(
                f"| {label or path} | {b.robot} | {b.closures} | {b.forward_m:+.2f} | {b.left_m:+.2f} | {b.heading_deg:+.2f} | "
                f"{b.spread_m[0]:.2f} / {b.spread_m[1]:.2f} | {b.dead_reckoning_scale_pct:+.2f} |"
            )
    print(f"\nprinted on: {machine()}")


if __name__ == "__main__":
    main()
