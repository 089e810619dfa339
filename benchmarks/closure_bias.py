"""Whether an evaluated run's closures lean one way: ``python -m benchmarks.closure_bias LABEL=RUN_DIR...``.

``eval.json`` holds each LiDAR-to-sonar closure's error against the truth in the true AUV keyframe's frame (x
forward, y left, theta). Scattered errors average out in the graph; a mean that stands out from their spread is a
bias that every closure of the AUV carries into the merged estimate (a sensor placed wrong on the AUV, its points
placed wrong along their beams, a time offset). Per AUV this prints the accepted correct closures' mean error and
its spread.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.field_table import machine


@dataclass(frozen=True)
class ClosureBias:
    """Mean and standard deviation of the accepted correct closures' errors of one AUV."""

    robot: str
    closures: int
    forward_m: float
    left_m: float
    heading_deg: float
    spread_m: tuple[float, float]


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
            out.append(
                ClosureBias(
                    robot, len(e), float(mean[0]), float(mean[1]), math.degrees(mean[2]), (float(spread[0]), float(spread[1]))
                )
            )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    args = ap.parse_args(argv)
    print(
        "| run | AUV | accepted correct closures | mean forward (m) | mean left (m) | mean heading (deg) | spread forward / left (m) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for item in args.runs:
        label, _, path = item.rpartition("=")
        for b in closure_bias(Path(path)):
            print(
                f"| {label or path} | {b.robot} | {b.closures} | {b.forward_m:+.2f} | {b.left_m:+.2f} | {b.heading_deg:+.2f} | "
                f"{b.spread_m[0]:.2f} / {b.spread_m[1]:.2f} |"
            )
    print(f"\nprinted on: {machine()}")


if __name__ == "__main__":
    main()
