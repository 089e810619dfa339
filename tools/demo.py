"""``waterline demo``: the bundled default mission, simulated deterministically on first use, replayed end to end."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console

from tools.config import WaterlineConfig
from tools.evaluate import eval_table, evaluate_run
from tools.mission_replay import mission_duration, run_replay
from tools.sim.cli import sim

DEFAULT_MISSION: dict[str, Any] = {"env": "bridge", "seed": 0, "duration": 150.0, "auvs": 2}
Runner = Callable[[str, float, Callable[[Callable[[float], None]], Any]], Any]


def default_mission_path(cache: Path) -> Path:
    """Where the default mission's recording is cached under ``cache``."""
    m = DEFAULT_MISSION
    return cache / f"{m['env']}_seed{m['seed']}_{int(m['duration'])}s_{m['auvs']}auv.mcap"


def default_mission(cache: Path, cfg: WaterlineConfig, run: Runner) -> Path:
    """The default mission's recording, simulated once into ``cache`` (same seed, same bytes)."""
    m = DEFAULT_MISSION
    path = default_mission_path(cache)
    if not path.is_file():
        tmp = path.with_suffix(".partial.mcap")
        run(
            f"simulating the default mission ({m['env']}, {m['duration']:.0f} s, {m['auvs']} AUVs)",
            float(m["duration"]),
            lambda cb: sim(str(m["env"]), int(m["seed"]), float(m["duration"]), int(m["auvs"]), tmp, False, cfg.sim, progress=cb),
        )
        tmp.rename(path)
    return path


def run_demo(out: Path, cfg: WaterlineConfig, run: Runner) -> dict[str, Any]:
    """Simulate (once), replay, evaluate; print the error table and each AUV's closures and link use; return the evaluation."""
    mission = default_mission(out / "mission", cfg, run)
    res = run("replaying the mission", mission_duration([mission]), lambda cb: run_replay([mission], out, cfg, progress=cb))
    ev = evaluate_run(out, [mission])
    console = Console()
    console.print(eval_table(ev))
    for robot in sorted(res.metrics["auvs"]):
        auv = res.metrics["auvs"][robot]
        console.print(
            f"{robot}: closures gated {auv['closures_gated']}, kept by PCM {auv['pcm_kept']}, merged {auv['merged']}; "
            f"link {auv['link_bps_mean']:.0f} bit/s mean, message {auv['message_bits_mean'] / 1000:.2f} kbit mean"
        )
    console.print(
        f"replay real-time factor {res.metrics['realtime_factor']:.2f}; outputs in {out}/ (map.png, results.mcap, eval.json, eval_<auv>.png, eval_<auv>_error.png, truth/)"
    )
    (out / "demo.json").write_text(json.dumps({"mission": str(mission), **DEFAULT_MISSION}, indent=2) + "\n")
    return ev
