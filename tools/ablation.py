"""``waterline ablation``: the paper's Table I grid and Table II message sizes on simulated missions.

Table I: for each environment, cases 1-4 (small or large sonar window, without or with PCM) plus the
single-robot sonar SLAM and dead-reckoning baselines, per AUV, MAE / RMSE in metres (multi-robot in the USV's
frame after the USV's SE(2) alignment; baselines after their own SE(2) fit). Table II: bits per sonar keyframe
for the raw image, JPEG, CFAR coordinates as int32 pairs, the paper's rectangles and waterline's encoding.
One configuration serves all environments. Every case runs on train seeds and on disjoint test seeds; the
tables report the test seeds, with the train seeds' numbers beside them (anything tuned is tuned on train).
The missions fan out on ``dask.distributed`` (:mod:`tools.fanout`).
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivers import oculus
from drivers.replay import ReplaySource
from drivers.topics import OCULUS_RAW
from protocol.errors import ConfigError
from tools.config import WaterlineConfig, dump_config
from tools.evaluate import evaluate_run
from tools.fanout import fan_out
from tools.message_sizes import size_rows
from tools.mission_replay import run_replay
from tools.provenance import waterline_version
from tools.sim.cli import sim

CASES: dict[str, tuple[int, bool]] = {"case 1": (3, False), "case 2": (3, True), "case 3": (30, False), "case 4": (30, True)}
PAPER_SIZES_KBIT = {"raw_image": 1978.37, "jpeg": 75.14, "int32_pairs": 14.28, "rectangles_int32": 5.63}
MARK_START, MARK_END = "<!-- ablation:start -->", "<!-- ablation:end -->"
CASE_FILE = "ablation_case.json"  # in a case's folder once it is evaluated: what it was run with


def _cell(stats: dict[str, Any] | None) -> str:
    if not stats or stats.get("mae") is None or math.isnan(stats["mae"]):
        return "failed"
    return f"{stats['mae']:.2f} / {stats['rmse']:.2f}"


def _case_cfg(cfg: WaterlineConfig, window: int, pcm: bool) -> WaterlineConfig:
    usv = cfg.usv.model_copy(
        update={
            "submaps": cfg.usv.submaps.model_copy(update={"sonar_window": window}),
            "pcm": cfg.usv.pcm.model_copy(update={"enabled": pcm}),
        }
    )
    return cfg.model_copy(update={"usv": usv})


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``A-B`` (A to B inclusive) or a single ``A``."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not m or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
        raise ConfigError(f"bad seed range {text!r}: want A-B with 0 <= A <= B, or one seed")
    lo = int(m.group(1))
    return list(range(lo, int(m.group(2) or lo) + 1))


def case_key(cfg: WaterlineConfig, mission: Path) -> dict[str, Any]:
    """What a finished case's results depend on besides the code: the case's config, the mission file, the version."""
    return {
        "waterline": waterline_version(),
        "mission": {"name": mission.name, "bytes": mission.stat().st_size},
        "config": dump_config(cfg),
    }


def _run_mission(
    out: Path, env: str, seed: int, duration: float, auvs: int, cfg: WaterlineConfig, log: Callable[[str], None]
) -> dict[str, dict[str, Any]]:
    """Simulate (or reuse) one mission and evaluate every case on it; a case already evaluated in its folder with
    the same ``case_key`` (``ablation_case.json``, written once its evaluation is complete) is reused, so a grid
    that stopped part way resumes where it stopped."""
    mission = out / "missions" / f"{env}_seed{seed}_{int(duration)}s_{auvs}auv.mcap"
    if not mission.is_file():
        log(f"simulating {env} seed {seed} ({duration:.0f} s, {auvs} AUVs)")
        sim(env, seed, duration, auvs, mission, False, cfg.sim)
    results: dict[str, dict[str, Any]] = {}
    for case, (window, pcm) in CASES.items():
        run_dir = out / env / f"seed{seed}" / case.replace(" ", "")
        case_cfg = _case_cfg(cfg, window, pcm)
        key, done = case_key(case_cfg, mission), run_dir / CASE_FILE
        if done.is_file() and (run_dir / "eval.json").is_file() and json.loads(done.read_text()) == key:
            log(f"{env} seed {seed}: {case} already evaluated in {run_dir}")
            results[case] = json.loads((run_dir / "eval.json").read_text())
            continue
        log(f"{env} seed {seed}: {case} (sonar window {window}, PCM {'on' if pcm else 'off'})")
        run_replay([mission], run_dir, case_cfg)
        results[case] = evaluate_run(run_dir, [mission])
        done.write_text(json.dumps(key, indent=1) + "\n")
    return results


def _mean_cell(stats: list[dict[str, Any] | None]) -> str:
    """Mean MAE / RMSE over seeds; "failed" when any seed failed."""
    ok = [s for s in stats if s and s.get("mae") is not None and not math.isnan(s["mae"])]
    if not stats or len(ok) < len(stats):
        return "failed" if stats else "-"
    return _cell({"mae": float(np.mean([s["mae"] for s in ok])), "rmse": float(np.mean([s["rmse"] for s in ok]))})


def _column(results: list[dict[str, dict[str, Any]]], robot: str, case: str | None, baseline: str | None) -> str:
    if baseline is not None:
        return _mean_cell([r["case 4"][baseline].get(robot, {}).get("self_aligned") for r in results])
    assert case is not None
    mrs = [r[case]["multi_robot"].get(robot, {}) for r in results]
    cells = [mr.get("usv_aligned") if mr.get("in_usv_frame") else None for mr in mrs]
    merged = sum(c is not None for c in cells)
    return (
        "not merged"
        if merged == 0
        else _mean_cell([c for c in cells if c is not None])
        + ("" if merged == len(cells) else f" ({merged}/{len(cells)} merged)")
    )


def _echo_err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_ablation(
    out: Path,
    envs: Sequence[str],
    train_seeds: Sequence[int],
    test_seeds: Sequence[int],
    duration: float,
    auvs: int,
    cfg: WaterlineConfig,
    log: Callable[[str], None] = print,
    workers: int = 1,
    scheduler: str | None = None,
) -> str:
    """Run the grid on the train and the test seeds; return both tables as markdown (also written to
    ``out/ablation.md``): Table I reports the test seeds' mean, the train seeds' beside it in brackets.

    The missions run on `workers` local dask workers, or on the cluster at `scheduler`; serially (logging to
    `log`) for one worker. The tables are the same either way."""
    if not train_seeds or not test_seeds or set(train_seeds) & set(test_seeds):
        raise ConfigError(f"train seeds {list(train_seeds)} and test seeds {list(test_seeds)} must be non-empty and disjoint")
    serial = workers == 1 and scheduler is None
    jobs = [
        (out, env, seed, duration, auvs, cfg, log if serial else _echo_err)
        for env in envs
        for seed in (*train_seeds, *test_seeds)
    ]
    done = dict(zip([(job[1], job[2]) for job in jobs], fan_out(_run_mission, jobs, workers, scheduler), strict=True))
    rows: list[list[str]] = []
    pings: list[tuple[str, np.ndarray]] = []
    for env in envs:
        split = {name: [done[(env, seed)] for seed in seeds] for name, seeds in (("train", train_seeds), ("test", test_seeds))}
        robots = sorted({r for res in split["test"] for r in res["case 4"]["dead_reckoning"]})
        for robot in robots:
            row = [env, robot]
            for case, baseline in [(c, None) for c in CASES] + [(None, "single_robot"), (None, "dead_reckoning")]:
                row.append(f"{_column(split['test'], robot, case, baseline)} ({_column(split['train'], robot, case, baseline)})")
            lc = [
                res["case 4"]["loop_closures"]["per_robot"].get(robot, {"accepted_correct": 0, "accepted": 0})
                for res in split["test"]
            ]
            row.append(f"{sum(c['accepted_correct'] for c in lc)}/{sum(c['accepted'] for c in lc)}")
            rows.append(row)
        mission = out / "missions" / f"{env}_seed{test_seeds[0]}_{int(duration)}s_{auvs}auv.mcap"
        src = ReplaySource([mission])
        for k, msg in enumerate(m for m in src if m.channel == OCULUS_RAW):
            if k % 25 == 0:
                ping = oculus.decode_message(msg.data)
                if isinstance(ping, oculus.OculusPing):
                    pings.append((f"{env}/{msg.robot}/{k}", ping.image))
    head = ["environment", "AUV", *CASES, "single-robot", "dead reckoning", "closures correct/accepted (case 4, test)"]
    table1 = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]
    sizes = size_rows(pings, cfg.auv.cfar) if pings else []
    table2 = ["| representation | waterline mean kbit | waterline max kbit | paper mean kbit |", "| --- | --- | --- | --- |"]
    for key, label in (
        ("raw_image", "raw image"),
        ("jpeg", "JPEG (q 90)"),
        ("int32_pairs", "CFAR int32 pairs"),
        ("rectangles_int32", "CFAR + rectangles"),
        ("encoded", "waterline lossless encoding"),
    ):
        vals = [float(r[key]) / 1000 for r in sizes] or [math.nan]
        paper = PAPER_SIZES_KBIT.get(key)
        table2.append(
            f"| {label} | {np.mean(vals):.2f} | {np.max(vals):.2f} | {paper if paper is not None else '1.12 (DRACo-SLAM, lossy voxels)'} |"
        )
    md = (
        f"Table I — AUV MAE / RMSE (m), {len(envs)} environment(s), {duration:.0f} s missions ({cfg.sim.realism} realism), "
        f"{auvs} AUVs: mean over test seeds {_seed_text(test_seeds)}, in brackets over train seeds {_seed_text(train_seeds)}; "
        "cases: 1 = window 3, 2 = window 3 + PCM, 3 = window 30, 4 = window 30 + PCM.\n\n"
        + "\n".join(table1)
        + f"\n\nTable II — bits per sonar keyframe over {len(pings)} simulated pings of the test seeds (default CFAR).\n\n"
        + "\n".join(table2)
        + "\n"
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.md").write_text(md)
    return md


def _seed_text(seeds: Sequence[int]) -> str:
    return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])


def write_into_readme(readme: Path, md: str) -> None:
    """Replace the text between the ablation markers in the README."""
    text = readme.read_text()
    if MARK_START not in text or MARK_END not in text:
        text += f"\n{MARK_START}\n{MARK_END}\n"
    text = re.sub(
        re.escape(MARK_START) + ".*?" + re.escape(MARK_END), lambda _: f"{MARK_START}\n{md}{MARK_END}", text, flags=re.S
    )
    readme.write_text(text)
