"""Merged-graph benchmark: update time per keyframe with 2 / 4 / 8 AUVs over a simulated mission.

Every robot makes a keyframe every ~5.5 s (jittered phases); the USV sends LiDAR odometry, each AUV its drifting
dead-reckoned pose in its own frame with an EKF-like covariance. Each AUV gets an inter-robot closure on ~1 in 8 of
its keyframes once it is 2 minutes into the mission, so AUVs join the merged graph at different times. Each arriving
keyframe (and the closure it brought) is followed by one ``update()``, whose wall time is recorded. The USV's
LiDAR odometry and the AUVs' DVL odometry are noisy as weighted; the merged AUV RMSE against truth is reported.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from onboard_usv.graph import MergedGraph
from onboard_usv.graph_config import GraphConfig

_PERIOD_S = 5.5
_DR_SIGMA = np.array([0.03, 0.03, 0.003])
_LIDAR_SIGMA = np.array([0.02, 0.02, 0.002])
BENCH_CONFIG = GraphConfig(odometry_sigmas=tuple(_LIDAR_SIGMA))  # weights match the simulated noise


def _trajectory(rng: np.random.Generator, n: int, start: gtsam.Pose2) -> list[gtsam.Pose2]:
    poses = [start]
    for _ in range(n - 1):
        poses.append(poses[-1].compose(gtsam.Pose2(2.0, 0.0, float(rng.normal(0.0, 0.08)))))
    return poses


def run_mission(n_auvs: int, duration_s: float, cfg: GraphConfig | None = None, seed: int = 0) -> dict:
    """Simulate and time one mission; returns per-update ms and counts."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / _PERIOD_S)
    usv_truth = _trajectory(rng, n, gtsam.Pose2())
    usv = [usv_truth[0]]  # LiDAR odometry: the truth's steps with noise
    for a, b in zip(usv_truth, usv_truth[1:]):
        usv.append(usv[-1].compose(a.between(b).compose(gtsam.Pose2(*(rng.normal(size=3) * _LIDAR_SIGMA)))))
    robots = [f"auv{k + 1}" for k in range(n_auvs)]
    truth = {r: _trajectory(rng, n, gtsam.Pose2(*rng.uniform(-20, 20, 2), float(rng.uniform(-3, 3)))) for r in robots}
    own, covs = {}, {}
    for r in robots:
        offset = gtsam.Pose2(*rng.uniform(-100, 100, 2), float(rng.uniform(-np.pi, np.pi)))
        poses, cov = [offset.inverse().compose(truth[r][0])], [np.diag(_DR_SIGMA**2)]
        for a, b in zip(truth[r], truth[r][1:]):
            poses.append(poses[-1].compose(a.between(b).compose(gtsam.Pose2(*(rng.normal(size=3) * _DR_SIGMA)))))
            ad = poses[-2].between(poses[-1]).inverse().AdjointMap()
            cov.append(ad @ cov[-1] @ ad.T + np.diag(_DR_SIGMA**2))
        m = [np.diag([1.0, 1.0, 1.0]) for _ in poses]
        for mm, p in zip(m, poses):
            mm[:2, :2] = p.rotation().matrix()
        own[r], covs[r] = poses, [mm @ c @ mm.T for mm, c in zip(m, cov)]
    events = [(k * _PERIOD_S, "usv", k) for k in range(n)]
    for r in robots:
        phase = rng.uniform(0, _PERIOD_S)
        events += [(phase + k * _PERIOD_S + rng.normal(0, 0.3), r, k) for k in range(n)]
    events.sort()
    graph = MergedGraph(cfg or BENCH_CONFIG)
    usv_seen = -1
    update_ms: list[float] = []
    closures = 0
    for stamp, robot, k in events:
        if robot == "usv":
            graph.add_usv_keyframe(k, stamp, usv[k])
            usv_seen = k
        else:
            graph.add_auv_keyframe(robot, k, stamp, own[robot][k], covs[robot][k])
            if stamp > 120.0 and usv_seen >= 0 and rng.random() < 1 / 8:
                j = int(rng.integers(max(0, usv_seen - 20), usv_seen + 1))
                z = usv_truth[j].between(truth[robot][k]).compose(gtsam.Pose2(*(rng.normal(size=3) * [0.05, 0.05, 0.005])))
                graph.add_inter_robot(robot, k, j, z)
                closures += 1
        t0 = time.perf_counter()
        graph.update()
        update_ms.append((time.perf_counter() - t0) * 1e3)
    est = graph.estimate()
    err = np.concatenate(
        [
            np.linalg.norm(est[r].xy - np.array([[p.x(), p.y()] for p in truth[r]])[est[r].index], axis=1)
            for r in robots
            if graph.is_merged(r)
        ]
    )
    usv_err = np.linalg.norm(est["usv"].xy - np.array([[p.x(), p.y()] for p in usv_truth]), axis=1)
    factors, values = graph.factor_graph()
    optimum = gtsam.LevenbergMarquardtOptimizer(factors, values, gtsam.LevenbergMarquardtParams()).optimize()
    return {
        "update_ms": np.array(update_ms),
        "closures": closures,
        "keyframes": len(events),
        "merged": sum(graph.is_merged(r) for r in robots),
        "auv_rmse_m": float(np.sqrt(np.mean(err**2))),
        "usv_rmse_m": float(np.sqrt(np.mean(usv_err**2))),
        "error_ratio": float(factors.error(values) / factors.error(optimum)),
    }


def bench_graph(quick: bool = False) -> list[dict[str, float | int | str]]:
    """Rows of {module, auvs, mission_s, calls, median_ms, p90_ms, max_ms, last10min_median_ms, closures, merged,
    auv_rmse_m / usv_rmse_m (merged keyframes against truth; the merged frame is the drifting USV's), error_ratio
    (the graph's error at the solver's final estimate over its error at the batch optimum, Levenberg-Marquardt from
    that estimate: 1 when the incremental solution is the optimum)}."""
    duration = 600.0 if quick else 3600.0
    rows = []
    for n_auvs in (2, 4, 8):
        res = run_mission(n_auvs, duration)
        ms = res["update_ms"]
        tail = ms[-int(len(ms) * 600.0 / duration) :]
        rows.append(
            {
                "module": "graph_update",
                "auvs": n_auvs,
                "mission_s": duration,
                "calls": len(ms),
                "median_ms": float(np.median(ms)),
                "p90_ms": float(np.percentile(ms, 90)),
                "max_ms": float(ms.max()),
                "last10min_median_ms": float(np.median(tail)),
                "closures": res["closures"],
                "merged": res["merged"],
                "auv_rmse_m": res["auv_rmse_m"],
                "usv_rmse_m": res["usv_rmse_m"],
                "error_ratio": res["error_ratio"],
            }
        )
    return rows


def main(quick: bool = False) -> None:
    """Print the graph benchmark table."""
    print(
        f"{'auvs':>4} {'mission_s':>9} {'calls':>6} {'median':>7} {'p90':>7} {'max':>8} {'tail_med':>8} {'closures':>8} {'auv_rmse':>8} {'usv_rmse':>8} {'err/opt':>7}"
    )
    for r in bench_graph(quick):
        print(
            f"{r['auvs']:>4} {r['mission_s']:>9.0f} {r['calls']:>6} {r['median_ms']:>7.2f} {r['p90_ms']:>7.2f} "
            f"{r['max_ms']:>8.2f} {r['last10min_median_ms']:>8.2f} {r['closures']:>8} {r['auv_rmse_m']:>8.3f} {r['usv_rmse_m']:>8.3f} {r['error_ratio']:>7.3f}"
        )


if __name__ == "__main__":
    import sys

    main(quick="--quick" in sys.argv)
