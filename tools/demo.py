"""``waterline demo``: the bundled default mission, simulated deterministically on first use, replayed end to end."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from tools.config import WaterlineConfig
from tools.evaluate import evaluate_run
from tools.mission_replay import mission_duration, run_replay
from tools.sim.cli import sim

DEFAULT_MISSION = {"env": "bridge", "seed": 0, "duration": 150.0, "auvs": 2}
Runner = Callable[[str, float, Callable[[Callable[[float], None]], Any]], Any]


def default_mission(cache: Path, cfg: WaterlineConfig, run: Runner) -> Path:
    """The default mission's recording, simulated once into ``cache`` (same seed, same bytes)."""
    m = DEFAULT_MISSION
    path = cache / f"{m['env']}_seed{m['seed']}_{int(m['duration'])}s_{m['auvs']}auv.mcap"
    if not path.is_file():
        tmp = path.with_suffix(".partial.mcap")
        run(f"simulating the default mission ({m['env']}, {m['duration']:.0f} s, {m['auvs']} AUVs)", float(m["duration"]),
            lambda cb: sim(str(m["env"]), int(m["seed"]), float(m["duration"]), int(m["auvs"]), tmp, False, cfg.sim, progress=cb))
        tmp.rename(path)
    return path


def _fmt(v: Any) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def run_demo(out: Path, cfg: WaterlineConfig, run: Runner) -> dict[str, Any]:
    """Simulate (once), replay, evaluate; print one table per AUV; return the evaluation."""
    mission = default_mission(out / "mission", cfg, run)
    res = run("replaying the mission", mission_duration([mission]), lambda cb: run_replay([mission], out, cfg, progress=cb))
    ev = evaluate_run(out, [mission])
    console = Console()
    for robot in sorted(r for r in ev["multi_robot"] if r != res.usv):
        t = Table(title=f"{robot}: error against ground truth (m)")
        for col in ("method", "MAE", "RMSE", "final", "alignment"):
            t.add_column(col)
        mr = ev["multi_robot"][robot]
        merged = robot not in res.unmerged
        if "usv_aligned" in mr:
            a = mr["usv_aligned"]
            t.add_row("multi-robot", _fmt(a["mae"]), _fmt(a["rmse"]), _fmt(a["final"]), "USV frame")
        a = mr["self_aligned"]
        t.add_row("multi-robot" if merged else "not merged (own frame)", _fmt(a["mae"]), _fmt(a["rmse"]), _fmt(a["final"]), "own SE(2) fit")
        for name in ("dead_reckoning", "single_robot"):
            b = ev[name].get(robot, {}).get("self_aligned")
            if b:
                t.add_row(name.replace("_", " "), _fmt(b["mae"]), _fmt(b["rmse"]), _fmt(b["final"]), "own SE(2) fit")
        auv = res.metrics["auvs"][robot]
        t.caption = (
            f"closures gated {auv['closures_gated']}, kept by PCM {auv['pcm_kept']}, merged {auv['merged']}; "
            f"link {auv['link_bps_mean']:.0f} bit/s mean, message {auv['message_bits_mean'] / 1000:.2f} kbit mean"
        )
        console.print(t)
    lc = ev["loop_closures"]
    console.print(f"loop closures: {lc['accepted']} accepted, {lc['accepted_correct']} correct (precision {_fmt(lc['precision'])}, recall {_fmt(lc['recall'])})")
    console.print(f"replay real-time factor {res.metrics['realtime_factor']:.2f}; outputs in {out}/ (map.png, results.mcap, eval.json, eval_<auv>.png)")
    (out / "demo.json").write_text(json.dumps({"mission": str(mission), **DEFAULT_MISSION}, indent=2) + "\n")
    return ev
