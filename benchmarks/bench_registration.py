"""Registration benchmark: branch and bound + ICP against an exhaustive reference on structure-like scenes.

Scenes are harbour-like 2-D slices (seawall polylines, a pier with piling rows, scattered pilings, hulls, floating
docks) around a USV keyframe at the origin. A sonar submap sees the part of the scene within ~20 m of an AUV
keyframe up to 40 m away, with noise, missing structures, sonar-only clutter and uniform outliers, expressed in
the AUV keyframe's frame (an unknown SE(2) offset, any heading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from onboard_usv.registration import RegistrationResult, register
from onboard_usv.registration_config import RegistrationConfig
from onboard_usv.submaps import voxel_downsample_2d
from protocol.geometry import se2_compose, se2_inverse, transform_points_2d, wrap_angle

FloatArray = NDArray[np.float64]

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
    wall = np.array([[-half, side + rng.uniform(-5, 5)], [xs[0], side + rng.uniform(-8, 8)],
                     [xs[1], side + rng.uniform(-8, 8)], [half, side + rng.uniform(-5, 5)]])
    parts += [_segment(wall[k], wall[k + 1]) for k in range(3)]
    # pier: deck edges and two rows of pilings, from the wall into the water
    base = np.array([rng.uniform(-0.5 * half, 0.5 * half), side])
    ang = math.pi / 2 + rng.uniform(-0.4, 0.4)
    along, across = np.array([math.cos(ang), math.sin(ang)]), np.array([-math.sin(ang), math.cos(ang)])
    length, width = rng.uniform(25, 45), rng.uniform(4, 8)
    for off in (-width / 2, width / 2):
        parts.append(_segment(base + off * across, base + off * across + length * along))
        for d in np.arange(3.0, length, rng.uniform(4.0, 6.0)):
            parts.append(_circle(base + (off + 0.6 * np.sign(off)) * across + d * along + rng.normal(0, 0.1, 2), rng.uniform(0.15, 0.3)))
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


def make_case(
    seed: int,
    *,
    outlier_fraction: float = 0.25,
    noise: float = 0.07,
    sonar_radius: float = 20.0,
    max_offset: float = 40.0,
    cell: float = 0.25,
    mismatched: bool = False,
) -> Case:
    """A sonar submap (source, AUV keyframe frame) and a LiDAR submap (target, USV keyframe frame)."""
    rng = np.random.default_rng(seed)
    scene = make_scene(rng)
    lidar = np.concatenate([p[rng.random(len(p)) > 0.3] for p in scene])
    target = voxel_downsample_2d(lidar + rng.normal(0, 0.03, lidar.shape), cell)
    sonar_scene = make_scene(np.random.default_rng(seed + 10_000)) if mismatched else scene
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
    name = f"seed{seed}{'-mismatch' if mismatched else ''}"
    return Case(name, source, target, truth)


def pose_error(result: RegistrationResult, truth: tuple[float, float, float]) -> tuple[float, float]:
    """Translation (m) and rotation (deg) error of a registration."""
    dt = math.hypot(result.pose[0] - truth[0], result.pose[1] - truth[1])
    return dt, abs(math.degrees(float(wrap_angle(result.pose[2] - truth[2]))))


def is_correct(result: RegistrationResult, truth: tuple[float, float, float], tol_m: float = 0.2, tol_deg: float = 1.0) -> bool:
    """Accepted by the overlap gate and within tol_m / tol_deg of the truth."""
    dt, dr = pose_error(result, truth)
    return result.success and dt <= tol_m and dr <= tol_deg


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "max_ms": float(a.max())}


def run(n_cases: int = 30, n_reference: int = 6, config: RegistrationConfig | None = None, seed: int = 0) -> list[dict[str, object]]:
    """Registration per candidate: branch and bound on n_cases scenes, the exhaustive reference on the first
    n_reference and on every scene branch and bound got wrong; return the rows (``main`` prints them).

    Each row: module, calls, median_ms, p90_ms, max_ms (wall clock), success_rate (accepted and within
    0.2 m / 1 deg of the truth) and false_accept_rate (accepted but wrong). "total" rows are global + refine.
    """
    # the scenes carry 20-30 % outliers on purpose, so they are gated at the lineage O_min of 0.55 (the pipeline's
    # default of 0.95 is tuned against repeated-pier aliasing in simulated missions, where contacts are clean)
    cfg = config or RegistrationConfig(overlap_min=0.55)
    cases = [make_case(seed + i) for i in range(n_cases)]
    register(cases[0].source, cases[0].target, cfg)  # warm-up: first-call allocations and imports
    fast = [register(c.source, c.target, cfg) for c in cases]
    rng = np.random.default_rng(seed)
    guesses = [se2_compose(c.truth, (*rng.uniform(-2.0, 2.0, 2), math.radians(rng.uniform(-5.0, 5.0)))) for c in cases]
    guided = [register(c.source, c.target, cfg, initial_guess=g) for c, g in zip(cases, guesses)]
    # the reference runs on the first n_reference cases and on every case the fast path got wrong
    ref = sorted(set(range(min(n_reference, n_cases))) | {i for i, (r, c) in enumerate(zip(fast, cases)) if not is_correct(r, c.truth)})
    slow = [register(cases[i].source, cases[i].target, cfg, method="exhaustive") for i in ref]
    rows: list[dict[str, object]] = []
    for path, results, subset in (
        ("bnb", fast, cases),
        ("bnb, guess 2 m/5 deg", guided, cases),
        ("bnb, reference cases", [fast[i] for i in ref], [cases[i] for i in ref]),
        ("exhaustive, reference cases", slow, [cases[i] for i in ref]),
    ):
        ok = [is_correct(r, c.truth) for r, c in zip(results, subset)]
        wrong = [r.success and not good for r, good in zip(results, ok)]
        for stage in ("global", "refine", "total"):
            ms = [r.timings["global_ms"] + r.timings["refine_ms"] if stage == "total" else r.timings[f"{stage}_ms"] for r in results]
            rows.append({"module": f"registration {stage} ({path})", "calls": len(results), **_stats(ms),
                         "success_rate": float(np.mean(ok)), "false_accept_rate": float(np.mean(wrong))})
    return rows


def main() -> None:
    print(f"{'module':50s} {'calls':>5s} {'median':>8s} {'p90':>8s} {'max':>8s} {'success':>8s} {'false+':>7s}")
    for row in run():
        print(f"{row['module']:50s} {row['calls']:5d} {row['median_ms']:8.1f} {row['p90_ms']:8.1f} {row['max_ms']:8.1f} "
              f"{100 * row['success_rate']:7.0f}% {100 * row['false_accept_rate']:6.0f}%")


if __name__ == "__main__":
    main()
