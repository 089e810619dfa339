"""The benchmark suite behind ``waterline bench``: every real-time module side by side, one row format, one table.

Each module runs the benchmark script of its own (``benchmarks/bench_*.py``) and turns its timings into
:class:`BenchRow` s: calls, median / p90 / max ms per call, the real-time budget of one call and the margin
(budget / median; > 1 keeps up), the issue's target where it sets one, and module-specific extras (success
rate, packets/s, real-time factor, ...). Budgets: a 10 Hz LiDAR gives 100 ms per revolution; AUV keyframes
arrive about every 5.5 s (the paper's mean), per AUV; the USV shares that interval between its own keyframe and
every AUV's, and a keyframe brings ``k`` registration candidates.
"""

from __future__ import annotations

import json
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from protocol.errors import ConfigError

SCAN_MS = 100.0  # 10 Hz VLP-32C revolution
KEYFRAME_MS = 5500.0  # mean keyframe interval per robot
PACKETS_PER_REVOLUTION = 151  # VLP-32C at 600 rpm, strongest return


@dataclass(frozen=True)
class BenchRow:
    """One measured module (or one case of it)."""

    module: str
    case: str
    calls: int
    median_ms: float
    p90_ms: float
    max_ms: float
    budget_ms: float
    target_ms: float | None = None
    extra: dict[str, float | int | str] = field(default_factory=dict)

    @property
    def margin(self) -> float:
        """Real-time margin: budget / median (how many times over the module would keep up)."""
        return self.budget_ms / self.median_ms if self.median_ms > 0 else float("inf")

    @property
    def meets_target(self) -> bool | None:
        return None if self.target_ms is None else self.median_ms <= self.target_ms

    def as_json(self) -> dict[str, object]:
        return asdict(self) | {"margin": self.margin, "meets_target": self.meets_target}


def timed_row(
    module: str, case: str, ms: Sequence[float], budget_ms: float, target_ms: float | None = None, **extra: float | int | str
) -> BenchRow:
    """A row from per-call wall times in ms."""
    a = np.asarray(ms, dtype=np.float64)
    return BenchRow(
        module, case, len(a), float(np.median(a)), float(np.percentile(a, 90)), float(a.max()), budget_ms, target_ms, dict(extra)
    )


# ------------------------------------------------------------------------------------------------ modules
def velodyne(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_velodyne import measure

    n_packets = 3_000 if quick else 20_000
    m = measure(n_packets=n_packets, repeats=2 if quick else 3, batch=PACKETS_PER_REVOLUTION)
    ms = m["batch_ms"]
    pps = PACKETS_PER_REVOLUTION / (1e-3 * float(np.median(ms)))
    return [
        timed_row(
            "velodyne_decode",
            f"VLP-32C, {PACKETS_PER_REVOLUTION} packets per call",
            ms,
            SCAN_MS,
            target_ms=1e3 * PACKETS_PER_REVOLUTION / 20_000,
            packets_per_s=round(pps),
            one_buffer_packets_per_s=round(n_packets / min(m["decode_s"])),
        ),
        # one packet per call, as a live socket or a replay (one MCAP message per packet) feeds the USV
        timed_row(
            "velodyne_decode",
            "VLP-32C, 1 packet per call",
            measure(1_000, 1, 1)["batch_ms"],
            SCAN_MS / PACKETS_PER_REVOLUTION,
            target_ms=1e3 / 20_000,
        ),
    ]


def lidar(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_lidar import run
    from onboard_usv.config import LidarOdometryConfig

    voxel = LidarOdometryConfig().voxel_size_m
    (r,) = run(n_scans=8 if quick else 40, voxel_sizes=(voxel,))
    ms = r["scan_ms"][2:]  # KISS-ICP's first scans have no map yet
    return [
        timed_row(
            "lidar_odometry",
            f"preprocess + KISS-ICP, voxel {voxel} m, {r['points_per_scan']:,.0f} pts",
            ms,
            SCAN_MS,
            target_ms=50.0,
            scans_per_s=round(1e3 / float(np.median(ms)), 1),
            xy_error_m=round(float(r["xy_error_m"]), 3),
        )
    ]


def cfar(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_cfar import cfar_ms
    from benchmarks.sonar_images import synthetic_ping
    from onboard_auv.config import CfarConfig

    image = synthetic_ping(np.random.default_rng(0), n_ranges=1000, n_beams=512)
    return [
        timed_row(
            "cfar",
            "SOCA + background, 1000 x 512 ping",
            cfar_ms(image, CfarConfig(), 5 if quick else 30),
            KEYFRAME_MS,
            target_ms=5.0,
        )
    ]


def compression(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_message_size import REAL_PING, keyframe_encode_ms
    from benchmarks.sonar_images import real_ping_image, synthetic_ping

    repeats = 20 if quick else 50
    rng = np.random.default_rng(0)
    rows = []
    for case, images in (
        ("real ping 703 x 256", [real_ping_image(REAL_PING)]),
        ("synthetic 1000 x 512", [synthetic_ping(rng) for _ in range(2 if quick else 10)]),
    ):
        encode, total = keyframe_encode_ms(images, repeats=repeats)
        rows.append(timed_row("compression", f"contacts encode, {case}", encode, KEYFRAME_MS, target_ms=1.0))
        rows.append(timed_row("compression+framing", f"message + frames, {case}", total, KEYFRAME_MS))
    return rows


def candidates(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_candidates import run
    from onboard_usv.registration_config import CandidateConfig

    n_usv = 650
    ms = run(n_usv=n_usv, n_queries=50 if quick else 300)
    return [timed_row("candidates", f"descriptor + query, {n_usv} USV keyframes, k={CandidateConfig().k}", ms, KEYFRAME_MS)]


def registration(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_registration import run, run_large, run_scheduler
    from onboard_usv.registration_config import CandidateConfig, RegistrationConfig

    budget = KEYFRAME_MS / CandidateConfig().k
    targeted = {
        "registration total (bnb)",
        "registration total (bnb, compass 20 deg)",
        "registration total (large, compass 20 deg, cached target)",
    }
    large, cached = run_large(n_cases=3 if quick else 20, n_uncropped=1 if quick else 3)
    rows = [
        BenchRow(
            "registration",
            str(r["module"]).removeprefix("registration "),
            int(r["calls"]),
            float(r["median_ms"]),
            float(r["p90_ms"]),
            float(r["max_ms"]),
            budget,
            40.0 if r["module"] in targeted else None,
            {
                "success_rate": round(float(r["success_rate"]), 3),
                "false_accept_rate": round(float(r["false_accept_rate"]), 3),
                "nodes_median": round(float(r["nodes_median"])),
                **(
                    {"cpu_median_ms": round(float(r["cpu_median_ms"]), 1), "cpu_p90_ms": round(float(r["cpu_p90_ms"]), 1)}
                    if not math.isnan(float(r["cpu_median_ms"]))
                    else {}
                ),
                **({"p90_target_ms": 100.0, "meets_p90": bool(float(r["p90_ms"]) <= 100.0)} if r["module"] in targeted else {}),
            },
        )
        for r in run(n_cases=3 if quick else 30, n_reference=1 if quick else 4) + large
    ]
    cfg = RegistrationConfig()
    s = run_scheduler(cached, cfg, mission_s=60.0 if quick else 300.0)
    # one row per scheduler call (offers of every AUV's keyframe + due): the time the scheduler itself takes
    rows.append(
        BenchRow(
            "registration_scheduler",
            f"2 AUVs x 5 candidates/s, budget {cfg.budget_ms_per_s:.0f} ms/s",
            int(s["calls"]),
            s["call_ms_median"],
            s["call_ms_p90"],
            s["call_ms_max"],
            1e3,
            None,
            {
                "registrations_per_mission_s": round(s["registrations_per_s"], 2),
                "offered_per_mission_s": round(s["offered_per_s"], 2),
                "spent_ms_per_mission_s": round(s["spent_ms_per_s"], 1),
                "deferred_share": round(s["deferred_share"], 3),
                "dropped_share": round(s["dropped_share"], 3),
            },
        )
    )
    return rows


def pcm(quick: bool) -> list[BenchRow]:
    """Batch PCM over all candidates, then the incremental PCM's cost per new closure."""
    from benchmarks.bench_pcm import bench_pcm, bench_pcm_incremental

    batch = [
        BenchRow(
            "pcm",
            f"{r['candidates']} candidates",
            int(r["calls"]),
            float(r["median_ms"]),
            float(r["p90_ms"]),
            float(r["max_ms"]),
            KEYFRAME_MS,
            6.0 if r["candidates"] == 100 else None,
            {"exact_rate": round(float(r["exact_rate"]), 3)},
        )
        for r in bench_pcm(quick)
    ]
    incremental = [
        BenchRow(
            "pcm_incremental",
            f"per new closure at {r['closures']:,} closures",
            int(r["calls"]),
            float(r["median_ms"]),
            float(r["p90_ms"]),
            float(r["max_ms"]),
            KEYFRAME_MS,
            10.0 if r["closures"] == 3000 else None,
            {"searches": int(r["searches"]), "exact": int(r["exact"])},
        )
        for r in bench_pcm_incremental(quick)
    ]
    return batch + incremental


def graph(quick: bool) -> list[BenchRow]:
    from benchmarks.bench_graph import bench_graph

    return [
        BenchRow(
            "graph_update",
            f"{r['auvs']} AUVs, {r['mission_s'] / 60:.0f} min mission",
            int(r["calls"]),
            float(r["median_ms"]),
            float(r["p90_ms"]),
            float(r["max_ms"]),
            KEYFRAME_MS / (int(r["auvs"]) + 1),
            20.0 if r["auvs"] == 8 and r["mission_s"] >= 3600 else None,
            {
                "last10min_median_ms": round(float(r["last10min_median_ms"]), 3),
                "closures": int(r["closures"]),
                "auv_rmse_m": round(float(r["auv_rmse_m"]), 3),
                "error_ratio": round(float(r["error_ratio"]), 4),
            },
        )
        for r in bench_graph(quick)
    ]


def replay(quick: bool) -> list[BenchRow]:
    from tools.config import WaterlineConfig
    from tools.mission_replay import run_replay
    from tools.sim.cli import sim

    duration, auvs = (3.0, 1) if quick else (20.0, 2)
    cfg = WaterlineConfig()
    with tempfile.TemporaryDirectory(prefix="waterline-bench-") as tmp:
        t = time.perf_counter()
        paths = sim("harbor", 0, duration, auvs, Path(tmp) / "mission.mcap", cfg=cfg.sim)
        sim_s = time.perf_counter() - t
        res = run_replay(paths, Path(tmp) / "replay", cfg)
    m = res.metrics
    wall_ms = 1e3 * duration / m["realtime_factor"]
    return [
        BenchRow(
            "mission_replay",
            f"harbor, {auvs + 1} robots, {duration:.0f} s",
            1,
            wall_ms,
            wall_ms,
            wall_ms,
            1e3 * duration,
            1e3 * duration / 5.0,
            {
                "realtime_factor": round(float(m["realtime_factor"]), 2),
                "keyframes": str(m["keyframes"]),
                "sim_s": round(sim_s, 1),
            },
        )
    ]


MODULES: dict[str, Callable[[bool], list[BenchRow]]] = {
    "velodyne": velodyne,
    "lidar": lidar,
    "cfar": cfar,
    "compression": compression,
    "candidates": candidates,
    "registration": registration,
    "pcm": pcm,
    "graph": graph,
    "replay": replay,
}


def run_suite(
    quick: bool = False, only: Sequence[str] | None = None, progress: Callable[[str], None] | None = None
) -> list[BenchRow]:
    """Run the named modules (default: all, in the order of :data:`MODULES`) and return their rows."""
    names = list(only) if only else list(MODULES)
    unknown = [n for n in names if n not in MODULES]
    if unknown:
        raise ConfigError(f"unknown benchmark module(s) {', '.join(unknown)}: want {', '.join(MODULES)}")
    rows: list[BenchRow] = []
    for name in names:
        if progress is not None:
            progress(name)
        rows += MODULES[name](quick)
    return rows


def machine() -> dict[str, object]:
    """What the numbers were measured on."""
    cpu = platform.processor()
    try:
        cpu = next(
            (ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("model name")),
            cpu,
        )
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def _num(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"


def format_table(rows: Sequence[BenchRow]) -> str:
    """A markdown table of the rows."""
    head = "| module | case | calls | median ms | p90 ms | max ms | budget ms | margin | target ms | extra |"
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for r in rows:
        target = "-" if r.target_ms is None else f"{_num(r.target_ms)} {'ok' if r.meets_target else 'MISSED'}"
        extra = ", ".join(f"{k}={v}" for k, v in r.extra.items())
        lines.append(
            f"| {r.module} | {r.case} | {r.calls} | {_num(r.median_ms)} | {_num(r.p90_ms)} | {_num(r.max_ms)} | "
            f"{_num(r.budget_ms)} | {_num(r.margin)}x | {target} | {extra} |"
        )
    return "\n".join(lines)


def write_json(rows: Sequence[BenchRow], path: Path, quick: bool) -> None:
    """The rows and the machine as JSON."""
    path.write_text(json.dumps({"quick": quick, "machine": machine(), "rows": [r.as_json() for r in rows]}, indent=2) + "\n")
