"""PCM benchmark: pcm_select at 50 / 100 / 500 SE(2) inter-robot candidates of one robot pair, and the incremental
PCM's cost per new closure once 100 / 1,000 / 3,000 closures of the pair are held.

Each trial draws a fresh mission-like scene: a 300-keyframe USV chain and AUV chain (AUV in its own, offset frame),
40 % true closures with registration-level noise, 10 % perceptually aliased closures that agree with each other on a
wrong frame offset, and 50 % random outliers. Reports calls, median / p90 / max ms and the kept-set accuracy.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from onboard_usv.closure import Closure
from onboard_usv.graph_config import PcmConfig
from onboard_usv.pcm import OdometryChain, pcm_select
from onboard_usv.pcm_incremental import IncrementalPcm

_SIGMAS = np.array([0.1, 0.1, 0.01])
_STEP_COV = np.diag([0.2, 0.2, 0.02]) ** 2
_KEYFRAMES = 300


def _chain(rng: np.random.Generator, start: gtsam.Pose2) -> list[gtsam.Pose2]:
    poses = [start]
    for _ in range(_KEYFRAMES - 1):
        poses.append(poses[-1].compose(gtsam.Pose2(2.0, 0.0, float(rng.normal(0.0, 0.05)))))
    return poses


def make_scene(n: int, rng: np.random.Generator) -> tuple[list[Closure], dict[str, OdometryChain], set[int]]:
    """Candidates (shuffled), the two odometry chains, and the indices of the true closures."""
    offset = gtsam.Pose2(*rng.uniform(-50, 50, 2), float(rng.uniform(-np.pi, np.pi)))
    alias = gtsam.Pose2(8.0, -6.0, 0.4)  # a wrong but self-consistent offset (repeated structure)
    usv = _chain(rng, gtsam.Pose2())
    auv_true = _chain(rng, gtsam.Pose2(5.0, 3.0, 0.3))
    auv_own = [offset.inverse().compose(p) for p in auv_true]
    chains = {
        "usv": OdometryChain.from_poses(range(_KEYFRAMES), usv, [_STEP_COV] * (_KEYFRAMES - 1)),
        "auv": OdometryChain.from_poses(range(_KEYFRAMES), auv_own, [_STEP_COV] * (_KEYFRAMES - 1)),
    }
    n_in, n_alias = int(0.4 * n), int(0.1 * n)
    closures, truth = [], set()
    order = rng.permutation(n)
    for rank, k in enumerate(order):
        j, i = (int(v) for v in rng.integers(0, _KEYFRAMES, 2))
        noise = gtsam.Pose2(*(rng.normal(size=3) * _SIGMAS * 0.5))
        if k < n_in:
            z = usv[j].between(auv_true[i]).compose(noise)
            truth.add(rank)
        elif k < n_in + n_alias:
            z = usv[j].between(alias.compose(auv_true[i])).compose(noise)
        else:
            z = gtsam.Pose2(*rng.uniform(-40, 40, 2), float(rng.uniform(-np.pi, np.pi)))
        closures.append(Closure("usv", j, "auv", i, z, np.diag(_SIGMAS**2)))
    return closures, chains, truth


def bench_pcm(quick: bool = False, seed: int = 0) -> list[dict[str, float | int | str]]:
    """Rows of {module, candidates, calls, median_ms, p90_ms, max_ms, consistency_ms, clique_ms, exact_rate}."""
    rng = np.random.default_rng(seed)
    cfg = PcmConfig()
    rows = []
    for n, calls in ((50, 40), (100, 40), (500, 6)):
        calls = max(3, calls // 4) if quick else calls
        total, cons, clique, exact = [], [], [], 0
        for _ in range(calls):
            closures, chains, truth = make_scene(n, rng)
            t0 = time.perf_counter()
            res = pcm_select(closures, chains, cfg)
            total.append((time.perf_counter() - t0) * 1e3)
            cons.append(res.timings.consistency_ms)
            clique.append(res.timings.clique_ms)
            exact += set(res.kept_indices) == truth
        rows.append(
            {
                "module": "pcm",
                "candidates": n,
                "calls": calls,
                "median_ms": float(np.median(total)),
                "p90_ms": float(np.percentile(total, 90)),
                "max_ms": float(np.max(total)),
                "consistency_ms": float(np.median(cons)),
                "clique_ms": float(np.median(clique)),
                "exact_rate": exact / calls,
            }
        )
    return rows


def bench_pcm_incremental(quick: bool = False, seed: int = 0) -> list[dict[str, float | int | str]]:
    """Rows of {module, closures, calls, median_ms, p90_ms, max_ms, searches, exact}: ``IncrementalPcm.add`` timed
    for the last ``calls`` closures of a scene of ``closures``, after the others were added untimed. ``exact`` is
    whether the final kept set equals the batch ``pcm_select`` (checked up to 1,000 closures, -1 above)."""
    rng = np.random.default_rng(seed)
    cfg = PcmConfig()
    rows = []
    for n in (100, 1000, 3000):
        calls = min(20 if quick else 100, n // 2)
        closures, chains, _ = make_scene(n, rng)
        pcm = IncrementalPcm("usv", "auv", cfg)
        pcm.extend(closures[: n - calls], chains)
        ms, searches = [], 0
        for c in closures[n - calls :]:
            t0 = time.perf_counter()
            update = pcm.add(c, chains)
            ms.append((time.perf_counter() - t0) * 1e3)
            searches += update.resolved
        exact = int(set(pcm.kept_indices) == set(pcm_select(closures, chains, cfg).kept_indices)) if n <= 1000 else -1
        rows.append(
            {
                "module": "pcm_incremental",
                "closures": n,
                "calls": calls,
                "median_ms": float(np.median(ms)),
                "p90_ms": float(np.percentile(ms, 90)),
                "max_ms": float(np.max(ms)),
                "searches": searches,
                "exact": exact,
            }
        )
    return rows


def main() -> None:
    """Print the PCM benchmark tables."""
    print(f"{'candidates':>10} {'calls':>5} {'median':>8} {'p90':>8} {'max':>8} {'consist':>8} {'clique':>8} {'exact':>6}")
    for r in bench_pcm():
        print(
            f"{r['candidates']:>10} {r['calls']:>5} {r['median_ms']:>8.2f} {r['p90_ms']:>8.2f} {r['max_ms']:>8.2f} "
            f"{r['consistency_ms']:>8.2f} {r['clique_ms']:>8.2f} {r['exact_rate']:>6.2f}"
        )
    print(f"\n{'closures':>10} {'calls':>5} {'median':>8} {'p90':>8} {'max':>8} {'searches':>8} {'exact':>6}  (per new closure)")
    for r in bench_pcm_incremental():
        print(
            f"{r['closures']:>10} {r['calls']:>5} {r['median_ms']:>8.2f} {r['p90_ms']:>8.2f} {r['max_ms']:>8.2f} "
            f"{r['searches']:>8} {r['exact']:>6}"
        )


if __name__ == "__main__":
    main()
