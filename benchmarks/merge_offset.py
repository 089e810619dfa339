"""Where a merged AUV's error in the USV's frame comes from: ``python -m benchmarks.merge_offset RUN_DIR...``.

A merged AUV's USV-aligned RMSE (``waterline eval``: the USV's own SE(2) fit to the truth applied to the AUV) is its
shape error (its own-fit RMSE) plus where the merge put it. Per merged AUV of an evaluated run this prints the
placement: the SE(2) fit of its USV-aligned trajectory to the truth (the rotation, and the mean position error of
the trajectory, m, world frame), the same mean at the AUV keyframes its accepted correct closures attach to, and the
two terms that make up the latter: the mean world-frame error of those closures (the registrations' own bias,
rotated by the truth's heading as ``closure_hypotheses`` does) and the mean USV-aligned error of the USV keyframes
they attach to (the USV's local error there, which the merge inherits).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.closure_hypotheses import world_errors
from benchmarks.field_table import machine
from onboard_usv.outputs import read_tum
from protocol.geometry import FloatArray, transform_points_2d
from protocol.trajectory import Trajectory
from tools.evaluate import fit_se2


@dataclass(frozen=True, slots=True)
class Placement:
    """One merged AUV's error in the USV's frame, split into its shape and its placement."""

    usv_aligned_rmse_m: float
    self_aligned_rmse_m: float
    rotation_deg: float  # of the SE(2) fit of the USV-aligned trajectory to the truth
    offset_m: tuple[float, float]  # mean USV-aligned position error, world frame
    at_closures_m: tuple[float, float]  # ... at the AUV keyframes of its accepted correct closures
    closures: int  # accepted closures within the correct-closure tolerance
    closure_bias_m: tuple[float, float]  # their mean world-frame error
    usv_local_m: tuple[float, float]  # mean USV-aligned error of the USV keyframes they attach to


def positions_at(traj: Trajectory, stamps: FloatArray) -> FloatArray:
    """(N, 2) positions of a trajectory at the stamps, linearly interpolated."""
    return np.column_stack([np.interp(stamps, traj.stamp, traj.xy[:, k]) for k in range(2)])


def _mean(rows: FloatArray) -> tuple[float, float]:
    return (float(rows[:, 0].mean()), float(rows[:, 1].mean())) if len(rows) else (math.nan, math.nan)


def placements(run: Path) -> dict[str, Placement]:
    """Per merged AUV of an evaluated run (``trajectories/``, ``truth/``, ``closures.json``, ``eval.json``)."""
    result = json.loads((run / "eval.json").read_text())
    closures = json.loads((run / "closures.json").read_text())
    correct = result["loop_closures"]["correct"]
    errors = result["loop_closures"]["errors"]
    usv, usv_truth = read_tum(run / "trajectories" / "usv.tum"), read_tum(run / "truth" / "usv.tum")
    align = fit_se2(usv.xy, positions_at(usv_truth, usv.stamp))
    out = {}
    for robot, res in sorted(result["multi_robot"].items()):
        if robot == "usv" or not res["in_usv_frame"]:
            continue
        est, truth = read_tum(run / "trajectories" / f"{robot}.tum"), read_tum(run / "truth" / f"{robot}.tum")
        xy = transform_points_2d(align, est.xy)
        true = positions_at(truth, est.stamp)
        rows = [k for k, c in enumerate(closures) if c["robot"] == robot and c["accepted"] and correct[k]]
        mine = [closures[k] for k in rows]
        usv_stamps = np.array([c["usv_stamp"] for c in mine], dtype=float)
        usv_at = transform_points_2d(align, positions_at(usv, usv_stamps))
        auv_stamps = np.array([c["auv_stamp"] for c in mine], dtype=float)
        auv_at = transform_points_2d(align, positions_at(est, auv_stamps))
        out[robot] = Placement(
            res["usv_aligned"]["rmse"],
            res["self_aligned"]["rmse"],
            math.degrees(fit_se2(xy, true)[2]),
            _mean(xy - true),
            _mean(auv_at - positions_at(truth, auv_stamps)),
            len(mine),
            _mean(world_errors(mine, [errors[k] for k in rows], truth)),
            _mean(usv_at - positions_at(usv_truth, usv_stamps)),
        )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluated replay folders")
    args = ap.parse_args(argv)
    print(
        "| run | AUV | RMSE USV-aligned / own fit (m) | rotation (deg) | offset (m) | offset at the closures (m) "
        "| correct closures | their bias (m) | USV's local error (m) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for run in args.runs:
        for robot, p in placements(run).items():
            print(
                f"| {run.name} | {robot} | {p.usv_aligned_rmse_m:.2f} / {p.self_aligned_rmse_m:.2f} | "
                f"{p.rotation_deg:.2f} | ({p.offset_m[0]:.2f}, {p.offset_m[1]:.2f}) | "
                f"({p.at_closures_m[0]:.2f}, {p.at_closures_m[1]:.2f}) | {p.closures} | "
                f"({p.closure_bias_m[0]:.2f}, {p.closure_bias_m[1]:.2f}) | ({p.usv_local_m[0]:.2f}, {p.usv_local_m[1]:.2f}) |"
            )
    print(f"\nprinted on: {machine()}")


if __name__ == "__main__":
    main()
