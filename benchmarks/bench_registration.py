"""Registration benchmark: branch and bound + ICP against an exhaustive reference on structure-like scenes.

Scenes are harbour-like 2-D slices (seawall polylines, a pier with piling rows, scattered pilings, hulls, floating
docks) around a USV keyframe at the origin. A sonar submap sees the part of the scene within ~20 m of an AUV
keyframe up to 40 m away, with noise, missing structures, sonar-only clutter and uniform outliers, expressed in
the AUV keyframe's frame (an unknown SE(2) offset, any heading).

Large scenes (`make_large_scene`) stand for missions the project was not tuned on: a 400 m seawall with jogs,
several piers, quay buildings (seen by the LiDAR only), moored hulls and pilings, the LiDAR target out to 200 m.
There registration runs with the full turn on the whole target (as before the crop), with the crop and
translation window, with the compass window, and with the target prepared once (`TargetCache`); the scheduler
row replays a stream of candidates through `RegistrationScheduler` with the measured node counts.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from onboard_usv.registration import (
    PreparedTarget,
    RegistrationResult,
    RotationWindow,
    prepare_target,
    register,
)
from onboard_usv.registration_config import RegistrationConfig
from onboard_usv.scheduler import Candidate, RegistrationScheduler
from onboard_usv.submaps import voxel_downsample_2d
from protocol.geometry import FloatArray, se2_compose, se2_inverse, transform_points_2d, wrap_angle

SAMPLE = 0.05  # spacing of the dense structure outlines, m


@dataclass(frozen=True)
class Case:
    """One registration problem with its ground truth T_target_source."""

    name: str
    source: FloatArray
    target: FloatArray
    truth: tuple[float, float, float]


def _segment(a: FloatArray, b: FloatArray) -> FloatArray:
    n = max(2, int(np.linalg.norm(b - a) / SAMPLE))
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _circle(c: FloatArray, r: float) -> FloatArray:
    a = np.linspace(0.0, 2.0 * math.pi, max(8, int(2.0 * math.pi * r / SAMPLE)), endpoint=False)
    return c + r * np.column_stack((np.cos(a), np.sin(a)))


def make_scene(rng: np.random.Generator, half: float = 50.0) -> list[FloatArray]:
    """Dense outlines of the structures of one random harbour scene spanning 2*half metres."""
    parts: list[FloatArray] = []
    # seawall: a 3-segment polyline along one side
    side = rng.uniform(-half, -0.6 * half)
    xs = np.sort(rng.uniform(-half, half, 2))
    wall = np.array(
        [
            [-half, side + rng.uniform(-5, 5)],
            [xs[0], side + rng.uniform(-8, 8)],
            [xs[1], side + rng.uniform(-8, 8)],
            [half, side + rng.uniform(-5, 5)],
        ]
    )
    parts += [_segment(wall[k], wall[k + 1]) for k in range(3)]
    # pier: deck edges and two rows of pilings, from the wall into the water
    base = np.array([rng.uniform(-0.5 * half, 0.5 * half), side])
    ang = math.pi / 2 + rng.uniform(-0.4, 0.4)
    along, across = np.array([math.cos(ang), math.sin(ang)]), np.array([-math.sin(ang), math.cos(ang)])
    length, width = rng.uniform(25, 45), rng.uniform(4, 8)
    for off in (-width / 2, width / 2):
        parts.append(_segment(base + off * across, base + off * across + length * along))
        for d in np.arange(3.0, length, rng.uniform(4.0, 6.0)):
            parts.append(
                _circle(base + (off + 0.6 * np.sign(off)) * across + d * along + rng.normal(0, 0.1, 2), rng.uniform(0.15, 0.3))
            )
    # scattered pilings and dolphins
    for _ in range(int(rng.integers(12, 25))):
        parts.append(_circle(rng.uniform(-half, half, 2), rng.uniform(0.15, 0.5)))
    # hulls and floating docks
    for _ in range(int(rng.integers(2, 5))):
        c, a = rng.uniform(-0.8 * half, 0.8 * half, 2), rng.uniform(0, math.pi)
        l, w = rng.uniform(6, 15), rng.uniform(2, 4)
        u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        corners = [c + sl * l / 2 * u + sw * w / 2 * v for sl, sw in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
        parts += [_segment(corners[k], corners[(k + 1) % 4]) for k in range(4)]
    return parts


def _box(c: FloatArray, a: float, length: float, width: float) -> list[FloatArray]:
    u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    corners = [c + sl * length / 2 * u + sw * width / 2 * v for sl, sw in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    return [_segment(corners[k], corners[(k + 1) % 4]) for k in range(4)]


def make_large_scene(rng: np.random.Generator, half: float = 200.0) -> tuple[list[FloatArray], list[FloatArray]]:
    """(structures in the water, quay buildings seen only by the LiDAR) of a large harbour spanning 2*half metres:
    a seawall along the whole scene (12 straight runs with jogs), piers every ~60 m with piling rows (~5 m apart,
    +-1 m: exactly periodic rows make the scene ambiguous to any matcher), pilings, moored hulls."""
    water: list[FloatArray] = []
    side = -25.0 + rng.uniform(-5.0, 5.0)
    xs = np.linspace(-half, half, 13)
    wall = np.column_stack((xs, side + np.cumsum(rng.choice([0.0, 0.0, 3.0, -3.0], 13))))
    water += [_segment(wall[k], wall[k + 1]) for k in range(12)]
    for base_x in np.arange(-half + 30.0, half - 20.0, rng.uniform(50.0, 70.0)):
        base = np.array([base_x + rng.uniform(-10, 10), float(np.interp(base_x, wall[:, 0], wall[:, 1]))])
        ang = math.pi / 2 + rng.uniform(-0.2, 0.2)
        along, across = np.array([math.cos(ang), math.sin(ang)]), np.array([-math.sin(ang), math.cos(ang)])
        length, width = rng.uniform(20, 50), rng.uniform(4, 8)
        for off in (-width / 2, width / 2):
            water.append(_segment(base + off * across, base + off * across + length * along))
            for d in np.arange(3.0, length, 5.0) + rng.uniform(-1.0, 1.0, len(np.arange(3.0, length, 5.0))):
                water.append(
                    _circle(
                        base + (off + 0.6 * np.sign(off)) * across + d * along + rng.normal(0, 0.1, 2), rng.uniform(0.15, 0.3)
                    )
                )
    for _ in range(int(rng.integers(60, 100))):
        water.append(_circle(np.array([rng.uniform(-half, half), rng.uniform(side, half)]), rng.uniform(0.15, 0.5)))
    for _ in range(int(rng.integers(10, 20))):
        water += _box(
            np.array([rng.uniform(-half, half), rng.uniform(side + 10, half)]),
            rng.uniform(0, math.pi),
            rng.uniform(6, 30),
            rng.uniform(2, 6),
        )
    land: list[FloatArray] = []
    for x in np.arange(-half, half, 25.0):  # buildings on the quay, 10-40 m behind the wall
        land += _box(
            np.array([x + rng.uniform(0, 10), side - rng.uniform(15, 35)]),
            rng.uniform(-0.1, 0.1),
            rng.uniform(10, 20),
            rng.uniform(8, 15),
        )
    return water, land


def make_case(
    seed: int,
    *,
    outlier_fraction: float = 0.25,
    noise: float = 0.07,
    sonar_radius: float = 20.0,
    max_offset: float = 40.0,
    cell: float = 0.25,
    mismatched: bool = False,
    large: bool = False,
) -> Case:
    """A sonar submap (source, AUV keyframe frame) and a LiDAR submap (target, USV keyframe frame).

    `large`: the scene of `make_large_scene`, the LiDAR target every return within 200 m of the USV keyframe.
    """
    rng = np.random.default_rng(seed)
    if large:
        scene, land = make_large_scene(rng)
        lidar = np.concatenate([p[rng.random(len(p)) > 0.3] for p in scene + land])
        lidar = lidar[np.hypot(lidar[:, 0], lidar[:, 1]) <= 200.0]
    else:
        scene = make_scene(rng)
        lidar = np.concatenate([p[rng.random(len(p)) > 0.3] for p in scene])
    target = voxel_downsample_2d(lidar + rng.normal(0, 0.03, lidar.shape), cell)
    if mismatched:
        other = np.random.default_rng(seed + 10_000)
        sonar_scene = make_large_scene(other)[0] if large else make_scene(other)
    else:
        sonar_scene = scene
    while True:  # an AUV keyframe whose sonar footprint holds enough structure
        r, a = max_offset * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        truth = (r * math.cos(a), r * math.sin(a), float(rng.uniform(-math.pi, math.pi)))
        centre = np.array(truth[:2])
        seen = [p for p in sonar_scene if rng.random() > 0.2]
        pts = np.concatenate(seen)
        pts = pts[np.linalg.norm(pts - centre, axis=1) < sonar_radius]
        pts = voxel_downsample_2d(pts + rng.normal(0, noise, pts.shape), cell)
        if len(pts) >= 300:
            break
    starts = centre + rng.uniform(-0.7, 0.7, (3, 2)) * sonar_radius  # sonar-only clutter: wrecks, debris
    heads = rng.uniform(-math.pi, math.pi, 3)
    lengths = rng.uniform(3.0, 8.0, 3)
    clutter = [_segment(s, s + l * np.array([math.cos(h), math.sin(h)])) for s, h, l in zip(starts, heads, lengths)]
    clutter_pts = voxel_downsample_2d(np.concatenate(clutter), cell)
    n_out = int(outlier_fraction / (1.0 - outlier_fraction) * len(pts))
    rad, ang = sonar_radius * np.sqrt(rng.random(n_out)), rng.uniform(-math.pi, math.pi, n_out)
    uniform = centre + np.column_stack((rad * np.cos(ang), rad * np.sin(ang)))
    n_clutter = min(len(clutter_pts), n_out // 3)
    outliers = np.concatenate((uniform[: n_out - n_clutter], clutter_pts[:n_clutter]))
    source = transform_points_2d(se2_inverse(truth), np.concatenate((pts, outliers)))
    name = f"{'large-' if large else ''}seed{seed}{'-mismatch' if mismatched else ''}"
    return Case(name, source, target, truth)


def pose_error(result: RegistrationResult, truth: tuple[float, float, float]) -> tuple[float, float]:
    """Translation (m) and rotation (deg) error of a registration."""
    dt = math.hypot(result.pose[0] - truth[0], result.pose[1] - truth[1])
    return dt, abs(math.degrees(float(wrap_angle(result.pose[2] - truth[2]))))


def is_correct(result: RegistrationResult, truth: tuple[float, float, float], tol_m: float = 0.2, tol_deg: float = 1.0) -> bool:
    """Accepted by the overlap gate and within tol_m / tol_deg of the truth."""
    dt, dr = pose_error(result, truth)
    return result.success and dt <= tol_m and dr <= tol_deg


def timed(
    source: FloatArray,
    target: FloatArray | PreparedTarget,
    config: RegistrationConfig,
    initial_guess: tuple[float, float, float] | None = None,
    rotation_window: RotationWindow | None = None,
    method: Literal["branch_and_bound", "exhaustive"] = "branch_and_bound",
) -> RegistrationResult:
    """`register`, with the CPU time of the call (this process) added to its timings as "cpu_ms": on a machine
    shared with other jobs the wall-clock stages also count the time other processes held the cores."""
    t0 = time.process_time()
    result = register(source, target, config, initial_guess, rotation_window, method)
    return dataclasses.replace(result, timings=result.timings | {"cpu_ms": 1e3 * (time.process_time() - t0)})


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "max_ms": float(a.max())}


def run(
    n_cases: int = 30, n_reference: int = 6, config: RegistrationConfig | None = None, seed: int = 0
) -> list[dict[str, object]]:
    """Registration per candidate: branch and bound on n_cases scenes (full turn, around a guess, in a compass
    window), the exhaustive reference on the first n_reference and on every scene branch and bound got wrong;
    return the rows (``main`` prints them).

    Each row: module, calls, median_ms, p90_ms, max_ms (wall clock), cpu_median_ms / cpu_p90_ms (this process's
    CPU time per call, "total" rows only; NaN for the stages), success_rate (accepted and within
    0.2 m / 1 deg of the truth), false_accept_rate (accepted but wrong) and nodes_median (search nodes scored).
    "total" rows are every stage `register` timed: the target's preparation (when it did it), global, refine.
    """
    # the scenes carry 20-30 % outliers on purpose, so they are gated at the lineage O_min of 0.55 (the pipeline's
    # default of 0.95 is tuned against repeated-pier aliasing in simulated missions, where contacts are clean)
    cfg = config or RegistrationConfig(overlap_min=0.55)
    cases = [make_case(seed + i) for i in range(n_cases)]
    timed(cases[0].source, cases[0].target, cfg)  # warm-up: first-call allocations and imports
    fast = [timed(c.source, c.target, cfg) for c in cases]
    rng = np.random.default_rng(seed)
    guesses = [se2_compose(c.truth, (*rng.uniform(-2.0, 2.0, 2), math.radians(rng.uniform(-5.0, 5.0)))) for c in cases]
    guided = [timed(c.source, c.target, cfg, initial_guess=g) for c, g in zip(cases, guesses)]
    windowed = [timed(c.source, c.target, cfg, rotation_window=compass(c, rng, cfg)) for c in cases]
    # the reference runs on the first n_reference cases and on every case the fast path got wrong
    ref = sorted(
        set(range(min(n_reference, n_cases))) | {i for i, (r, c) in enumerate(zip(fast, cases)) if not is_correct(r, c.truth)}
    )
    slow = [timed(cases[i].source, cases[i].target, cfg, method="exhaustive") for i in ref]
    return (
        _rows("bnb", fast, cases)
        + _rows("bnb, guess 2 m/5 deg", guided, cases)
        + _rows("bnb, compass 20 deg", windowed, cases)
        + _rows("bnb, reference cases", [fast[i] for i in ref], [cases[i] for i in ref])
        + _rows("exhaustive, reference cases", slow, [cases[i] for i in ref])
    )


def _rows(path: str, results: list[RegistrationResult], cases: list[Case]) -> list[dict[str, object]]:
    ok = [is_correct(r, c.truth) for r, c in zip(results, cases)]
    wrong = [r.success and not good for r, good in zip(results, ok)]
    rows: list[dict[str, object]] = []
    for stage in ("global", "refine", "total"):
        ms = [
            sum(v for k, v in r.timings.items() if k != "cpu_ms") if stage == "total" else r.timings[f"{stage}_ms"]
            for r in results
        ]
        cpu = [r.timings["cpu_ms"] for r in results] if stage == "total" else [math.nan]
        rows.append(
            {
                "module": f"registration {stage} ({path})",
                "calls": len(results),
                **_stats(ms),
                "cpu_median_ms": float(np.median(cpu)),
                "cpu_p90_ms": float(np.percentile(cpu, 90)),
                "success_rate": float(np.mean(ok)),
                "false_accept_rate": float(np.mean(wrong)),
                "nodes_median": float(np.median([r.nodes for r in results])),
            }
        )
    return rows


def compass(case: Case, rng: np.random.Generator, config: RegistrationConfig, error_deg: float = 5.0) -> RotationWindow:
    """The window two compasses would give: the true rotation off by up to `error_deg`."""
    assert config.heading_window_deg is not None
    return RotationWindow(
        case.truth[2] + math.radians(rng.uniform(-error_deg, error_deg)), math.radians(config.heading_window_deg)
    )


def run_large(
    n_cases: int = 20, n_uncropped: int = 4, config: RegistrationConfig | None = None, seed: int = 100
) -> tuple[list[dict[str, object]], list[RegistrationResult]]:
    """Registration on large scenes (`make_case(large=True)`): the rows, and the cached-target compass results
    (what the scheduler row replays).

    Paths: "full turn, whole target" (no crop, no keyframe-distance window: the search before them) on the first
    n_uncropped cases; "full turn" and "compass" (prepared inside `register`: total = prepare + global + refine);
    "compass, cached target" (prepared once beforehand and already used by one other source, as `TargetCache`
    holds it for every candidate after the first against a USV keyframe: total = global + refine).
    """
    cfg = config or RegistrationConfig(overlap_min=0.55)
    whole = cfg.model_copy(update={"target_radius_m": None, "keyframe_distance_m": None})
    cases = [make_case(seed + i, large=True) for i in range(n_cases)]
    rng = np.random.default_rng(seed)
    windows = [compass(c, rng, cfg) for c in cases]
    timed(cases[0].source, cases[0].target, cfg)  # warm-up
    uncropped = [timed(c.source, c.target, whole) for c in cases[:n_uncropped]]
    full = [timed(c.source, c.target, cfg) for c in cases]
    windowed = [timed(c.source, c.target, cfg, rotation_window=w) for c, w in zip(cases, windows)]
    prepared, prepare_cpu = [], []
    for c in cases:
        t0 = time.process_time()
        prepared.append(prepare_target(c.target, cfg))
        prepare_cpu.append(1e3 * (time.process_time() - t0))
    for c, p, w in zip(cases, prepared, windows):  # an earlier candidate against the same USV keyframe
        register(c.source[::2], p, cfg, rotation_window=w)
    cached = [timed(c.source, p, cfg, rotation_window=w) for c, p, w in zip(cases, prepared, windows)]
    rows = (
        _rows("large, full turn, whole target", uncropped, cases[:n_uncropped])
        + _rows("large, full turn", full, cases)
        + _rows("large, compass 20 deg", windowed, cases)
        + _rows("large, compass 20 deg, cached target", cached, cases)
    )
    rows.append(
        {
            "module": "registration prepare (large, per USV submap)",
            "calls": len(prepared),
            **_stats([p.prepare_ms for p in prepared]),
            "cpu_median_ms": float(np.median(prepare_cpu)),
            "cpu_p90_ms": float(np.percentile(prepare_cpu, 90)),
            "success_rate": 1.0,
            "false_accept_rate": 0.0,
            "nodes_median": 0.0,
        }
    )
    return rows, cached


def run_scheduler(
    results: list[RegistrationResult],
    config: RegistrationConfig | None = None,
    mission_s: float = 300.0,
    auvs: int = 2,
    keyframe_interval_s: float = 1.0,
    seed: int = 0,
) -> dict[str, float]:
    """Replay a candidate stream through `RegistrationScheduler`: every AUV offers `candidates.k` = 5 candidates per
    keyframe (one every `keyframe_interval_s`, as 10 Hz sonar on the move gives), each costing the node count of a
    registration drawn from `results`. Returns registrations released per mission second, the share deferred and
    dropped, the model cost spent per mission second, and the scheduler's own time per call (ms)."""
    import time

    cfg = config or RegistrationConfig()
    sched = RegistrationScheduler(cfg)
    rng = np.random.default_rng(seed)
    calls: list[float] = []
    steps = int(mission_s / keyframe_interval_s)
    for step in range(steps):
        t = step * keyframe_interval_s
        n_usv = step + 1  # one USV keyframe per step too
        t0 = time.perf_counter()
        for a in range(auvs):
            for j in rng.choice(n_usv, min(5, n_usv), replace=False):
                sched.offer(Candidate(f"auv{a}", step, int(j), 0, 0, float(rng.random())), t)
        due = sched.due(t)
        calls.append(1e3 * (time.perf_counter() - t0))
        for c in due:
            sched.charge(c, results[int(rng.integers(len(results)))])
    st = sched.stats
    return {
        "registrations_per_s": st.released / mission_s,
        "offered_per_s": st.offered / mission_s,
        "deferred_share": st.candidates_deferred / max(st.offered, 1),
        "dropped_share": st.candidates_dropped / max(st.offered, 1),
        "spent_ms_per_s": st.charged_ms / mission_s,
        "call_ms_median": float(np.median(calls)),
        "call_ms_p90": float(np.percentile(calls, 90)),
        "call_ms_max": float(np.max(calls)),
        "calls": float(len(calls)),
    }


def calibrate(results: list[RegistrationResult]) -> tuple[float, float]:
    """Least-squares (base ms, ms per node) of CPU time against nodes scored: the cost model's constants
    (`cost_base_ms`, `cost_ms_per_node`) for registrations against prepared targets."""
    nodes = np.array([r.nodes for r in results], dtype=np.float64)
    ms = np.array([r.timings["cpu_ms"] for r in results])
    a = np.column_stack((np.ones_like(nodes), nodes))
    (base, per_node), *_ = np.linalg.lstsq(a, ms, rcond=None)
    return float(base), float(per_node)


def main() -> None:
    import os

    print(f"load average {os.getloadavg()}")
    large, cached = run_large()
    print(
        f"{'module':60s} {'calls':>5s} {'median':>8s} {'p90':>8s} {'max':>8s} {'cpu med':>8s} {'cpu p90':>8s} "
        f"{'success':>8s} {'false+':>7s} {'nodes':>8s}"
    )
    for row in run() + large:
        print(
            f"{row['module']:60s} {row['calls']:5d} {row['median_ms']:8.1f} {row['p90_ms']:8.1f} {row['max_ms']:8.1f} "
            f"{row['cpu_median_ms']:8.1f} {row['cpu_p90_ms']:8.1f} "
            f"{100 * float(row['success_rate']):7.0f}% {100 * float(row['false_accept_rate']):6.0f}% {row['nodes_median']:8.0f}"
        )
    base, per_node = calibrate(cached)
    print(f"cost model fit (CPU time) on the cached compass runs: {base:.2f} ms + {per_node * 1e3:.3f} us/node")
    print("scheduler:", {k: round(v, 3) for k, v in run_scheduler(cached).items()})
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
