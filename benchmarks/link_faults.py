"""Each AUV's error with a lossy acoustic link against its lossless value (the long variant of
``tests/test_link_faults_rmse.py``).

    python -m benchmarks.link_faults MISSION.mcap [--out DIR] [--parity R] [--repeats N] [--loss 0.3 --dup 0.1 --reorder 0.1 --bitflip 0.1]

Replays the mission twice (lossless, then with the faults), evaluates both against ground truth and prints per
AUV the RMSE in the USV frame, the ratio (target <= 1.5) and what the link dropped.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tools.config import WaterlineConfig
from tools.evaluate import evaluate_run
from tools.mission_replay import run_replay


def compare(
    mission: Path,
    out: Path,
    faults: dict[str, float],
    frames: dict[str, float] | None = None,
    base: WaterlineConfig | None = None,
) -> list[dict[str, object]]:
    """Rows per AUV: lossless and lossy RMSE (USV frame, None when not merged), ratio, link counts.
    ``frames``: ``frames`` config overrides for both runs (e.g. ``parity``, ``repeats``); ``base``: the config
    of both runs before that (defaults)."""
    base = base or WaterlineConfig()
    base = base.model_copy(update={"frames": base.frames.model_copy(update=frames or {})})
    lossy = base.model_copy(
        update={"replay": base.replay.model_copy(update={"link": base.replay.link.model_copy(update=faults)})}
    )
    runs = {}
    for name, cfg in (("lossless", base), ("lossy", lossy)):
        res = run_replay([mission], out / name, cfg)
        runs[name] = (evaluate_run(out / name, [mission]), res.metrics)

    def rmse(name: str, robot: str) -> float | None:
        mr = runs[name][0]["multi_robot"].get(robot, {})
        return mr["usv_aligned"]["rmse"] if mr.get("in_usv_frame") else None

    rows = []
    for robot, m in runs["lossy"][1]["auvs"].items():
        a, b = rmse("lossless", robot), rmse("lossy", robot)
        rows.append(
            {
                "auv": robot,
                "rmse_lossless": a,
                "rmse_lossy": b,
                "ratio": (b / a) if a and b is not None else None,
                "keyframes_sent": m["keyframes_sent"],
                "keyframes_received": m["keyframes_received"],
                "link": m["link"],
            }
        )
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mission", type=Path)
    p.add_argument("--out", type=Path, default=Path("link_faults_out"))
    p.add_argument("--parity", type=float, default=None, help="frames.parity in both runs (default: the config default)")
    p.add_argument("--repeats", type=int, default=None, help="frames.repeats in both runs (default: the config default)")
    for k, v in (("loss", 0.3), ("dup", 0.1), ("reorder", 0.1), ("bitflip", 0.1)):
        p.add_argument(f"--{k}", type=float, default=v)
    a = p.parse_args()
    frames = {k: v for k, v in (("parity", a.parity), ("repeats", a.repeats)) if v is not None}
    rows = compare(a.mission, a.out, {"loss": a.loss, "dup": a.dup, "reorder": a.reorder, "bitflip": a.bitflip}, frames)
    print("| AUV | RMSE lossless (m) | RMSE lossy (m) | ratio | keyframes sent / received | frames lost / corrupted |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        f = lambda v: "not merged" if v is None else f"{v:.2f}"  # noqa: E731
        link = r["link"]
        print(
            f"| {r['auv']} | {f(r['rmse_lossless'])} | {f(r['rmse_lossy'])} | {f(r['ratio'])} | {r['keyframes_sent']} / {r['keyframes_received']} | {link['lost']} / {link['corrupted']} |"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
