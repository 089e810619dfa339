"""Mission-writer speed: wall (and CPU) seconds per mission second of ``waterline sim``, per environment.

Runs the real writer (``tools.sim.cli.sim``: simulation, wire encoders, MCAP recorder) into a temporary
folder, pinned to one core by default, and prints a table. ``python -m benchmarks.sim_speed [--duration S]
[--auvs N] [--envs bridge,harbor] [--all-cores]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from tools.sim.cli import sim
from tools.sim.config import SimConfig
from tools.sim.worlds import ENVIRONMENTS


def run(
    duration: float = 20.0, auvs: int = 2, envs: tuple[str, ...] = tuple(ENVIRONMENTS), seed: int = 3, one_core: bool = True
) -> list[dict[str, float | str]]:
    """Per environment: wall and CPU seconds per mission second, real-time factor, file size."""
    if one_core and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    rows: list[dict[str, float | str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for env in envs:
            out = Path(tmp) / f"{env}.mcap"
            wall, cpu = time.perf_counter(), time.process_time()
            sim(env, seed, duration, auvs, out, cfg=SimConfig())
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            rows.append(
                {
                    "env": env,
                    "wall_s_per_s": wall / duration,
                    "cpu_s_per_s": cpu / duration,
                    "realtime_x": duration / wall,
                    "mb_per_s": out.stat().st_size / 1e6 / duration,
                }
            )
    print(f"{duration:.0f} s missions, {auvs} AUVs, seed {seed}, {'one core' if one_core else 'all cores'}")
    print(f"{'env':<12}{'wall s/s':>9}{'cpu s/s':>9}{'x real':>8}{'MB/s':>7}")
    for r in rows:
        print(f"{r['env']:<12}{r['wall_s_per_s']:>9.3f}{r['cpu_s_per_s']:>9.3f}{r['realtime_x']:>8.2f}{r['mb_per_s']:>7.2f}")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--auvs", type=int, default=2)
    ap.add_argument("--envs", default=",".join(ENVIRONMENTS))
    ap.add_argument("--all-cores", action="store_true")
    a = ap.parse_args()
    run(a.duration, a.auvs, tuple(a.envs.split(",")), one_core=not a.all_cores)
