"""``waterline ablation``: the paper's Table I grid and Table II message sizes on simulated missions.

Table I: for each environment, cases 1-4 (small or large sonar window, without or with PCM) plus the
single-robot sonar SLAM and dead-reckoning baselines, per AUV, MAE / RMSE in metres (multi-robot in the USV's
frame after the USV's SE(2) alignment; baselines after their own SE(2) fit). Table II: bits per sonar keyframe
for the raw image, JPEG, CFAR coordinates as int32 pairs, the paper's rectangles and waterline's encoding.
One configuration serves all environments.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivers import oculus
from drivers.replay import ReplaySource
from drivers.topics import OCULUS_RAW
from tools.config import WaterlineConfig
from tools.evaluate import evaluate_run
from tools.message_sizes import size_rows
from tools.mission_replay import run_replay
from tools.sim.cli import sim

CASES: dict[str, tuple[int, bool]] = {"case 1": (3, False), "case 2": (3, True), "case 3": (30, False), "case 4": (30, True)}
PAPER_SIZES_KBIT = {"raw_image": 1978.37, "jpeg": 75.14, "int32_pairs": 14.28, "rectangles_int32": 5.63}
MARK_START, MARK_END = "<!-- ablation:start -->", "<!-- ablation:end -->"


def _cell(stats: dict[str, Any] | None) -> str:
    if not stats or stats.get("mae") is None or math.isnan(stats["mae"]):
        return "failed"
    return f"{stats['mae']:.2f} / {stats['rmse']:.2f}"


def _case_cfg(cfg: WaterlineConfig, window: int, pcm: bool) -> WaterlineConfig:
    usv = cfg.usv.model_copy(update={"submaps": cfg.usv.submaps.model_copy(update={"sonar_window": window}), "pcm": cfg.usv.pcm.model_copy(update={"enabled": pcm})})
    return cfg.model_copy(update={"usv": usv})


def run_ablation(out: Path, envs: Sequence[str], seed: int, duration: float, auvs: int, cfg: WaterlineConfig, log: Callable[[str], None] = print) -> str:
    """Run the grid; return both tables as markdown (also written to ``out/ablation.md``)."""
    rows: list[list[str]] = []
    pings: list[tuple[str, np.ndarray]] = []
    for env in envs:
        mission = out / "missions" / f"{env}_seed{seed}_{int(duration)}s_{auvs}auv.mcap"
        if not mission.is_file():
            log(f"simulating {env} ({duration:.0f} s, {auvs} AUVs)")
            sim(env, seed, duration, auvs, mission, False, cfg.sim)
        results: dict[str, dict[str, Any]] = {}
        for case, (window, pcm) in CASES.items():
            log(f"{env}: {case} (sonar window {window}, PCM {'on' if pcm else 'off'})")
            run_dir = out / env / case.replace(" ", "")
            run_replay([mission], run_dir, _case_cfg(cfg, window, pcm))
            results[case] = evaluate_run(run_dir, [mission])
        last = results["case 4"]
        for robot in sorted(r for r in last["dead_reckoning"]):
            row = [env, robot]
            for case in CASES:
                mr = results[case]["multi_robot"].get(robot, {})
                row.append(_cell(mr.get("usv_aligned")) if mr.get("in_usv_frame") else "not merged")
            row.append(_cell(last["single_robot"].get(robot, {}).get("self_aligned")))
            row.append(_cell(last["dead_reckoning"].get(robot, {}).get("self_aligned")))
            lc = last["loop_closures"]["per_robot"].get(robot, {"accepted_correct": 0, "accepted": 0})
            row.append(f"{lc['accepted_correct']}/{lc['accepted']}")
            rows.append(row)
        src = ReplaySource([mission])
        for k, msg in enumerate(m for m in src if m.channel == OCULUS_RAW):
            if k % 25 == 0:
                ping = oculus.decode_message(msg.data)
                if isinstance(ping, oculus.OculusPing):
                    pings.append((f"{env}/{msg.robot}/{k}", ping.image))
    head = ["environment", "AUV", *CASES, "single-robot", "dead reckoning", "closures correct/accepted (case 4)"]
    table1 = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]
    sizes = size_rows(pings, cfg.auv.cfar) if pings else []
    table2 = ["| representation | waterline mean kbit | waterline max kbit | paper mean kbit |", "| --- | --- | --- | --- |"]
    for key, label in (("raw_image", "raw image"), ("jpeg", "JPEG (q 90)"), ("int32_pairs", "CFAR int32 pairs"), ("rectangles_int32", "CFAR + rectangles"), ("encoded", "waterline lossless encoding")):
        vals = [float(r[key]) / 1000 for r in sizes] or [math.nan]
        paper = PAPER_SIZES_KBIT.get(key)
        table2.append(f"| {label} | {np.mean(vals):.2f} | {np.max(vals):.2f} | {paper if paper is not None else '1.12 (DRACo-SLAM, lossy voxels)'} |")
    md = (
        f"Table I — AUV MAE / RMSE (m), {len(envs)} environment(s), {duration:.0f} s missions, seed {seed}, {auvs} AUVs; "
        "cases: 1 = window 3, 2 = window 3 + PCM, 3 = window 30, 4 = window 30 + PCM.\n\n" + "\n".join(table1)
        + f"\n\nTable II — bits per sonar keyframe over {len(pings)} simulated pings (default CFAR).\n\n" + "\n".join(table2) + "\n"
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.md").write_text(md)
    return md


def write_into_readme(readme: Path, md: str) -> None:
    """Replace the text between the ablation markers in the README."""
    text = readme.read_text()
    if MARK_START not in text or MARK_END not in text:
        text += f"\n{MARK_START}\n{MARK_END}\n"
    text = re.sub(re.escape(MARK_START) + ".*?" + re.escape(MARK_END), lambda _: f"{MARK_START}\n{md}{MARK_END}", text, flags=re.S)
    readme.write_text(text)
