"""The README's field-mission table from evaluated replay folders (``waterline replay`` then ``waterline eval``).

``python -m benchmarks.field_table LABEL=RUN_DIR ...`` prints one markdown row per AUV: merged or not, its
USV-aligned RMSE when merged (else the RMSE of its estimate in its own frame, own SE(2) fit, marked "own"), its
dead-reckoning and single-robot RMSE (own SE(2) fits), the accepted closures that were correct (LiDAR to sonar, and
sonar to sonar with the other AUVs), the USV's RMSE, the merges and un-merges, and the replay's real-time factor.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

HEADER = (
    "| mission | AUV | merged | multi-robot RMSE (m) | dead reckoning RMSE (m) | single-robot RMSE (m) | "
    "closures correct/accepted | inter-AUV correct/accepted | USV RMSE (m) | merges / un-merges | replay x real time |"
)


def _rmse(section: dict[str, Any], robot: str, alignment: str) -> str:
    entry = section.get(robot, {}).get(alignment)
    return "-" if not entry else f"{entry['rmse']:.2f}"


def rows(label: str, run: Path) -> list[str]:
    """One row per AUV of one evaluated run."""
    for name, made_by in (("metrics.json", "waterline replay MISSION --out"), ("eval.json", "waterline eval")):
        if not (run / name).is_file():
            raise SystemExit(f"{label}: {run} has no {name} (made by `{made_by} {run} ...`)")
    ev = json.loads((run / "eval.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    multi, closures = ev["multi_robot"], ev["loop_closures"]["per_robot"]
    usv = next(r for r in multi if r not in ev["dead_reckoning"])
    between_file = run / "inter_auv_closures.json"
    between = json.loads(between_file.read_text()) if between_file.is_file() else []
    between_correct = ev.get("inter_auv_closures", {}).get("correct", [False] * len(between))
    out = []
    for auv in sorted(ev["dead_reckoning"]):
        merged = multi.get(auv, {}).get("in_usv_frame", False)
        c = closures.get(auv, {"accepted_correct": 0, "accepted": 0})
        mine = [
            ok for b, ok in zip(between, between_correct, strict=True) if b["accepted"] and auv in (b["robot_a"], b["robot_b"])
        ]
        own = _rmse(multi, auv, "self_aligned")
        out.append(
            f"| {label} | {auv} | {'yes' if merged else 'no'} | "
            f"{_rmse(multi, auv, 'usv_aligned') if merged else ('-' if own == '-' else f'{own} own')} | "
            f"{_rmse(ev['dead_reckoning'], auv, 'self_aligned')} | {_rmse(ev['single_robot'], auv, 'self_aligned')} | "
            f"{c['accepted_correct']}/{c['accepted']} | {sum(mine)}/{len(mine)} | {_rmse(multi, usv, 'usv_aligned')} | "
            f"{metrics['merges'].get(auv, 0)} / {metrics['unmerges'].get(auv, 0)} | {metrics['realtime_factor']:.2f} |"
        )
    return out


def main(argv: list[str]) -> None:
    print(HEADER)
    print("| " + " | ".join(["---"] * (HEADER.count("|") - 1)) + " |")
    for arg in argv:
        label, _, path = arg.partition("=")
        for row in rows(label, Path(path)):
            print(row)
    print(f"\nprinted on: {machine()}")


def machine() -> str:
    """The CPU model, its core count and the Python version, for the line under a printed table."""
    cpu = next((ln.split(":", 1)[1].strip() for ln in _cpuinfo() if ln.startswith("model name")), platform.machine())
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def _cpuinfo() -> list[str]:
    path = Path("/proc/cpuinfo")
    return path.read_text().splitlines() if path.is_file() else []


if __name__ == "__main__":
    main(sys.argv[1:])
