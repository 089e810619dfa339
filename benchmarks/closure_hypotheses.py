"""Which places an evaluated run's global registrations matched: ``python -m benchmarks.closure_hypotheses RUN_DIR...``.

Each global registration (no initial guess) in ``closures.json`` places an AUV keyframe in a USV keyframe's
frame, and ``eval.json`` holds its error against the truth (x, y in the true AUV keyframe's frame, theta).
Rotated into the world frame by the AUV's true heading, the errors of the registrations that matched one alias
of a repeated structure share one offset (the shift from where the AUV was to the repeated place it was matched
to), whatever the AUV's heading; correct registrations gather at the origin. Per AUV this prints the offsets
supported by the most distinct source keyframes (greedy clusters of ``--radius`` m), with their registrations,
the registrations that passed the run's gates, and their median overlap and ambiguity: how much of the evidence
a run's registrations found was for the truth, and what the aliases were.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.field_table import machine
from onboard_usv.outputs import read_tum
from protocol.geometry import FloatArray
from protocol.trajectory import Trajectory

RADIUS_M = 3.0  # cluster radius of the world-frame errors, and how near the origin the truth's cluster lies


@dataclass(frozen=True, slots=True)
class Hypothesis:
    """One cluster of registrations' world-frame errors: its mean offset (m) and what supports it."""

    offset_m: tuple[float, float]
    registrations: int
    sources: int  # distinct AUV keyframes
    gated: int
    overlap_median: float
    ambiguity_median: float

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


def hypotheses(run: Path, radius_m: float = RADIUS_M) -> dict[str, list[Hypothesis]]:
    """Per AUV of an evaluated run, its global registrations' hypotheses, most distinct source keyframes first."""
    closures = json.loads((run / "closures.json").read_text())
    errors = json.loads((run / "eval.json").read_text())["loop_closures"]["errors"]
    out = {}
    for robot in sorted({c["robot"] for c in closures}):
        rows = [k for k, c in enumerate(closures) if c["robot"] == robot and not c["guided"]]
        mine = [closures[k] for k in rows]
        off = world_errors(mine, [errors[k] for k in rows], read_tum(run / "truth" / f"{robot}.tum"))
        found = []
        for members in clusters(off, radius_m):
            cs = [mine[k] for k in members]
            found.append(
                Hypothesis(
                    (float(off[members, 0].mean()), float(off[members, 1].mean())),
                    len(cs),
                    len({c["auv_index"] for c in cs}),
                    sum(bool(c["gate"]) for c in cs),
                    float(np.median([c["overlap"] for c in cs])),
                    float(np.median([c["ambiguity"] or 0.0 for c in cs])),
                )
            )
        out[robot] = sorted(found, key=lambda h: (-h.sources, -h.registrations))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluated replay folders (closures.json, eval.json, truth/)")
    ap.add_argument("--radius", type=float, default=RADIUS_M, help="cluster radius of the world-frame errors (m)")
    ap.add_argument("--most", type=int, default=4, help="hypotheses printed per AUV")
    args = ap.parse_args(argv)
    print("| run | AUV | world offset (m) | registrations | source keyframes | gated | overlap median | ambiguity median |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for run in args.runs:
        for robot, hs in hypotheses(run, args.radius).items():
            for h in hs[: args.most]:
                where = "truth" if h.truth else f"({h.offset_m[0]:.1f}, {h.offset_m[1]:.1f})"
                print(
                    f"| {run.name} | {robot} | {where} | {h.registrations} | {h.sources} | {h.gated} | "
                    f"{h.overlap_median:.2f} | {h.ambiguity_median:.2f} |"
                )
    print(f"\nprinted on: {machine()}")


if __name__ == "__main__":
    main()
