"""Long-mission memory: simulate a mission (default 1 h, 1 USV + 4 AUVs), replay it, sample memory as it goes.

Run:
    python -m benchmarks.long_mission                                   # 1 h, 4 AUVs (many hours of simulation)
    python -m benchmarks.long_mission --duration 60 --auvs 4 --out /tmp/m60.mcap
    python -m benchmarks.long_mission --mcap /tmp/m60.mcap [--tracemalloc]   # replay an existing recording
    python -m benchmarks.long_mission --mcap GROWING.mcap --follow 120         # replay while `waterline sim` writes it

Prints, every ``--every`` mission seconds, the process RSS (and Python-traced memory with --tracemalloc), the C
heap's bytes in use and free (glibc, ``tools.heap``), the RSS of the replay's child processes (``replay.auv_halves``,
``replay.lidar_front_end``)
and the replay's real-time factor since the previous sample; at the end peak RSS (``resource.getrusage``), the growth of RSS over the replay and per keyframe, and
the real-time factor of each quarter of the mission (a replay whose cost grows with the mission slows from one
quarter to the next). The simulator renders every
VLP-32C packet, so it runs well below real time: budget simulation time accordingly, or simulate once and
replay the file.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import time
import tracemalloc
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from tools.config import WaterlineConfig
from tools.heap import malloc_mb


def rss_mb(pid: int | str = "self") -> float:
    """Current resident set size of a process, this one by default (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def children_rss_mb() -> float:
    """Resident set size of the replay's child processes (its AUV halves and LiDAR front end), 0 without any."""
    total = 0.0
    for child in multiprocessing.active_children():
        try:
            total += rss_mb(child.pid or 0)
        except OSError:  # ended between the listing and the read
            continue
    return total


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def replay_with_sampling(mcap: Path, out: Path, every_s: float, traced: bool, follow_s: float = 0.0) -> dict[str, float]:
    """Replay ``mcap`` and sample memory every ``every_s`` mission seconds; returns the summary numbers."""
    from tools.mission_replay import run_replay

    # (mission s, RSS MB, traced MB, C heap in use MB, C heap free MB, the children's RSS MB); the first is
    # before any keyframe
    samples: list[tuple[float, float, float, float, float, float]] = []
    walls: list[float] = []  # wall seconds of each sample since the replay started
    next_t = [0.0]

    def progress(t: float) -> None:
        if t >= next_t[0]:
            next_t[0] += every_s
            tr = tracemalloc.get_traced_memory()[0] / 2**20 if traced else float("nan")
            samples.append((t, rss_mb(), tr, *malloc_mb(), children_rss_mb()))
            walls.append(time.perf_counter() - t0)
            rate = window_rates([x[0] for x in samples[-2:]], walls[-2:], 1)[0] if len(samples) > 1 else float("nan")
            _, rss, _, used, held, child = samples[-1]
            print(
                f"t={t:8.1f} s  rss={rss:8.1f} MB  traced={tr:8.1f} MB  heap in use={used:8.1f} MB  "
                f"heap free={held:8.1f} MB  children rss={child:8.1f} MB  rate={rate:5.2f}x",
                flush=True,
            )

    if traced:
        tracemalloc.start()
    t0 = time.perf_counter()
    cfg = WaterlineConfig()
    cfg = cfg.model_copy(update={"replay": cfg.replay.model_copy(update={"follow_s": follow_s})})
    res = run_replay([mcap], out, cfg, progress=progress)
    end_rss = rss_mb()  # after writing the outputs (matplotlib, MCAP results): reported apart
    wall = time.perf_counter() - t0
    traced_peak = tracemalloc.get_traced_memory()[1] / 2**20 if traced else float("nan")
    if traced:
        tracemalloc.stop()
    kf = sum(res.metrics["keyframes"].values())
    first, last = samples[0], samples[-1]  # the last sample is taken in the replay loop, before the outputs
    growth = last[1] - first[1]
    # steady state: a line through the samples after the first fifth (start-up: libraries, first maps, caches)
    steady = [x for x in samples if x[0] >= 0.2 * last[0]]
    slope = float(np.polyfit([x[0] for x in steady], [x[1] for x in steady], 1)[0]) if len(steady) >= 2 else float("nan")
    kf_per_s = kf / max(res.metrics["duration_s"], 1e-9)
    quarters = window_rates([x[0] for x in samples], walls, 4)
    return {
        "mission_s": res.metrics["duration_s"],
        "wall_s": wall,
        "keyframes": kf,
        "peak_rss_mb": peak_rss_mb(),
        "rss_growth_mb": growth,
        "rss_after_outputs_mb": end_rss,
        "rss_growth_kb_per_keyframe": growth * 1024 / max(kf, 1),
        "steady_rss_mb_per_min": slope * 60,
        "steady_rss_kb_per_keyframe": slope * 1024 / kf_per_s if kf_per_s else float("nan"),
        "traced_peak_mb": traced_peak,
        "traced_growth_kb_per_keyframe": (last[2] - first[2]) * 1024 / max(kf, 1) if traced else float("nan"),
        "heap_in_use_growth_mb": last[3] - first[3],
        "heap_free_mb": last[4],
        "children_rss_mb": last[5],
        "children_rss_growth_mb": last[5] - samples[min(1, len(samples) - 1)][5],
        **{f"held_{k}_mb": v for k, v in res.metrics["held_mb"].items()},
        "usv_keyframes": res.metrics["keyframes"][res.usv],
        "graph_factors": float(res.result.factor_count),
        **{f"realtime_factor_quarter_{k + 1}": q for k, q in enumerate(quarters)},
    }


def window_rates(mission_s: list[float], wall_s: list[float], windows: int) -> list[float]:
    """Real-time factor (mission seconds per wall second) over each of ``windows`` equal spans of mission time
    between the first and the last sample (``mission_s`` ascending, ``wall_s`` the wall clock at each sample);
    a span's ends are interpolated between samples. NaN for a span no wall time elapsed over."""
    t, w = np.asarray(mission_s, dtype=float), np.asarray(wall_s, dtype=float)
    if len(t) < 2 or t[-1] <= t[0]:
        return [float("nan")] * windows
    edges = np.linspace(t[0], t[-1], windows + 1)
    at = np.interp(edges, t, w)
    spent = np.diff(at)
    return [float(dt / s) if s > 0 else float("nan") for dt, s in zip(np.diff(edges), spent, strict=True)]


def main() -> None:
    ap = argparse.ArgumentParser(description="Long-mission memory benchmark (see the module docstring).")
    ap.add_argument("--duration", type=float, default=3600.0, help="mission seconds to simulate")
    ap.add_argument("--auvs", type=int, default=4)
    ap.add_argument("--env", default="harbor")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="keep the simulated recording here")
    ap.add_argument("--mcap", type=Path, default=None, help="replay this recording instead of simulating")
    ap.add_argument("--every", type=float, default=10.0, help="sample every this many mission seconds")
    ap.add_argument("--tracemalloc", action="store_true", help="also trace Python allocations (about 10x slower)")
    ap.add_argument("--follow", type=float, default=0.0, help="--mcap is still being written: follow it (idle seconds)")
    args = ap.parse_args()
    with TemporaryDirectory() as tmp:
        mcap = args.mcap
        if mcap is None:
            from tools.sim.cli import sim

            mcap = args.out or Path(tmp) / "mission.mcap"
            t0 = time.perf_counter()
            sim(args.env, args.seed, args.duration, args.auvs, mcap)
            print(
                f"simulated {args.duration:.0f} s, {args.auvs} AUVs in {time.perf_counter() - t0:.0f} s -> {mcap} "
                f"({mcap.stat().st_size / 2**20:.1f} MB)",
                flush=True,
            )
        summary = replay_with_sampling(mcap, Path(tmp) / "replay", args.every, args.tracemalloc, args.follow)
    for k, v in summary.items():
        print(f"{k:32s} {v:12.2f}")


if __name__ == "__main__":
    main()
