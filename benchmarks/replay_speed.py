"""Whole-mission replay speed: ``python -m benchmarks.replay_speed MISSION.mcap... [--out DIR] [--config CFG]``.

Replays the recordings once with the given config and prints the real-time factor (mission seconds per wall
second, ``metrics.json`` ``realtime_factor``) and each timed stage's share of the wall time (LiDAR odometry,
global registration and its refinement, PCM, graph updates, candidates, the AUV halves' stages), with the
registrations the scheduler released, deferred and dropped, and each process's CPU seconds (``metrics.json``
``process_cpu_s``). The stages of the replay's children (the AUV halves,
the LiDAR front end) run beside the rest, so the shares may add up to more than 100 %. Note the machine and its
load beside the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from tools.config import load_config
from tools.mission_replay import run_replay


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="Keep the replay's outputs here (default: a temporary folder).")
    ap.add_argument("--config", type=Path, default=None)
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    with tempfile.TemporaryDirectory() as tmp:
        res = run_replay(args.missions, args.out or Path(tmp) / "replay", cfg)
    m = res.metrics
    wall_ms = m["wall_s"] * 1e3
    stages = {
        k: v["calls"] * v["mean_ms"] for k, v in m["timings"].items() if k not in ("keyframe_latency", "backend_queue_waits")
    }
    print(
        f"mission {m['duration_s']:.1f} s in {m['wall_s']:.1f} s wall: real-time factor {m['realtime_factor']:.2f} "
        f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )
    for k, ms in sorted(stages.items(), key=lambda kv: -kv[1]):
        print(f"  {k:22s} {ms / 1e3:8.1f} s  {100 * ms / wall_ms:5.1f} %  ({m['timings'][k]['calls']} calls)")
    measured_ms = sum(stages.get(k, 0.0) for k in ("registration_global", "registration_refine"))
    print(
        f"  registration charged to the budget {m['registration_cost_ms'] / 1e3:.1f} s "
        f"({cfg.usv.registration.cost_mode} cost), measured {measured_ms / 1e3:.1f} s"
    )
    cpu = ", ".join(f"{name} {s:.1f} s" for name, s in m["process_cpu_s"].items())
    print(f"  CPU by process (main: the replay loop; children: their whole run): {cpu}")
    lat = m["timings"].get("keyframe_latency")
    if lat:
        print(f"  keyframe to graph latency: median {lat['median_ms']:.1f} ms, p99 {lat['p99_ms']:.1f} ms")
    print(
        json.dumps(
            {
                k: m[k]
                for k in (
                    "registrations_tried",
                    "registrations_compass_window",
                    "registrations_full_turn",
                    "candidates_deferred",
                    "candidates_dropped",
                )
            }
        )
    )


if __name__ == "__main__":
    main()
