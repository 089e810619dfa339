"""Merged pose graph: merging through closures, AUVs without closures, iSAM2 vs batch, robust kernel, baseline."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from onboard_usv.closure import Closure
from onboard_usv.graph import MergedGraph
from onboard_usv.graph_config import GraphConfig, PcmConfig
from onboard_usv.pcm import GraphError, pcm_select

N = 60
OFFSET = gtsam.Pose2(40.0, -25.0, 1.1)  # AUV frame in the USV frame: unknown to the graph
DR_SIGMA = np.array([0.02, 0.02, 0.002])  # AUV dead-reckoning noise per keyframe step
# as simulated: the USV's odometry and the closures this exact, the AUV's dead reckoning exactly as its covariance says
EXACT_USV = dict(
    odometry_sigmas=(0.001, 0.001, 0.0001), registration_sigmas=(0.02, 0.02, 0.002), min_odometry_sigmas=(0.01, 0.01, 0.001)
)


def _walk(start: gtsam.Pose2, step: gtsam.Pose2, n: int = N) -> list[gtsam.Pose2]:
    poses = [start]
    for _ in range(n - 1):
        poses.append(poses[-1].compose(step))
    return poses


def _dead_reckoning(truth: list[gtsam.Pose2], rng: np.random.Generator, sigma: np.ndarray):
    """Own-frame AUV poses (the truth's steps with noise, started at OFFSET^-1 * truth[0]) and their covariances
    in own-frame (x, y, theta) coordinates, as an EKF reports them."""
    own = [OFFSET.inverse().compose(truth[0])]
    right = [np.diag(sigma**2)]
    for a, b in zip(truth, truth[1:]):
        own.append(own[-1].compose(a.between(b).compose(gtsam.Pose2(*(rng.normal(size=3) * sigma)))))
        ad = own[-2].between(own[-1]).inverse().AdjointMap()  # the EKF linearises at its own estimate
        right.append(ad @ right[-1] @ ad.T + np.diag(sigma**2))
    covs = []
    for p, c in zip(own, right):
        m = np.eye(3)
        m[:2, :2] = p.rotation().matrix()
        covs.append(m @ c @ m.T)
    return own, covs


def _err(traj, truth: list[gtsam.Pose2]) -> float:
    ref = np.array([[p.x(), p.y()] for p in truth])
    return float(np.max(np.linalg.norm(traj.xy - ref[traj.index], axis=1)))


def _mission(cfg: GraphConfig, closure_every: int = 4, seed: int = 0, outlier: bool = False):
    rng = np.random.default_rng(seed)
    usv = _walk(gtsam.Pose2(0, 0, 0), gtsam.Pose2(2.0, 0.0, 0.08))
    auv = _walk(gtsam.Pose2(4, 2, 0.3), gtsam.Pose2(1.5, 0.0, 0.07))
    own, covs = _dead_reckoning(auv, rng, DR_SIGMA)
    graph = MergedGraph(cfg)
    for k in range(N):
        graph.add_usv_keyframe(k, 5.5 * k, usv[k])
        graph.add_auv_keyframe("auv1", k, 5.5 * k + 0.3, own[k], covs[k])
        if k % closure_every == closure_every - 1:
            z = usv[k].between(auv[k]).compose(gtsam.Pose2(*(rng.normal(size=3) * [0.01, 0.01, 0.001])))
            graph.add_inter_robot("auv1", k, k, z)
        if outlier and k == N - 10:
            graph.add_inter_robot("auv1", k, k - 3, gtsam.Pose2(6.0, -4.0, 0.5))
        graph.update()
    return graph, usv, auv, own


def test_unknown_offset_merges_within_centimetres():
    graph, usv, auv, own = _mission(GraphConfig(**EXACT_USV))
    assert graph.is_merged("auv1")
    est = graph.estimate()
    assert graph.is_merged("auv1") and graph.is_merged("usv")
    assert _err(est["usv"], usv) < 0.01
    assert _err(est["auv1"], auv) < 0.06
    ref = np.array([[p.x(), p.y()] for p in auv])
    assert np.sqrt(np.mean(np.sum((est["auv1"].xy - ref) ** 2, axis=1))) < 0.04
    # the dead reckoning, even aligned at the start, drifts by far more
    aligned = [OFFSET.compose(p) for p in own]
    drift = max(np.hypot(a.x() - b.x(), a.y() - b.y()) for a, b in zip(aligned, auv))
    assert drift > 0.5
    assert (est["auv1"].index[0], est["auv1"].stamp[0]) == (0, pytest.approx(0.3))


def test_keyframe_covariances_give_the_dead_reckoning_step_covariance():
    graph, *_ = _mission(GraphConfig(min_odometry_sigmas=(1e-6, 1e-6, 1e-7), dvl_scale_sigma=0.0), closure_every=1000)
    _, cov = graph.odometry_chain("auv1").between(20, 21)
    np.testing.assert_allclose(cov, np.diag(DR_SIGMA**2), atol=1e-9)
    _, cov = graph.odometry_chain("usv").between(3, 4)
    np.testing.assert_allclose(cov, np.diag(np.square(GraphConfig().odometry_sigmas)), atol=1e-12)


def test_the_dvl_scale_error_grows_with_the_distance_between_keyframes():
    """An AUV's chain carries one scale error: between keyframes i and j its translation's variance gains
    sigma^2 d d^T (d the displacement), so it grows with the square of the distance, while the USV's does not."""
    sigma = 0.03
    base, *_ = _mission(GraphConfig(dvl_scale_sigma=0.0), closure_every=1000)
    scaled, *_ = _mission(GraphConfig(dvl_scale_sigma=sigma), closure_every=1000)
    for i, j in ((20, 21), (5, 40)):
        pose, cov0 = base.odometry_chain("auv1").between(i, j)
        _, cov = scaled.odometry_chain("auv1").between(i, j)
        u = np.array([pose.x(), pose.y()])  # the displacement in j's frame (the covariance's frame)
        u = pose.rotation().matrix().T @ u
        np.testing.assert_allclose(cov[:2, :2] - cov0[:2, :2], sigma**2 * np.outer(u, u), atol=1e-9)
        np.testing.assert_allclose(cov[2, :], cov0[2, :], atol=1e-12)
    far = scaled.odometry_chain("auv1").between(5, 40)[1][:2, :2]
    assert np.trace(far) > 30 * np.trace(scaled.odometry_chain("auv1").between(20, 21)[1][:2, :2])
    np.testing.assert_allclose(
        scaled.odometry_chain("usv").between(3, 30)[1], base.odometry_chain("usv").between(3, 30)[1], atol=1e-12
    )
    # the graph's factors carry each step's share
    f0 = base._odometry_factor("auv1", base._robot("auv1"), 20, 21).noiseModel().covariance()
    f1 = scaled._odometry_factor("auv1", scaled._robot("auv1"), 20, 21).noiseModel().covariance()
    step = base.odometry_chain("auv1").between(20, 21)[0]
    u = step.rotation().matrix().T @ np.array([step.x(), step.y()])
    np.testing.assert_allclose(f1[:2, :2] - f0[:2, :2], sigma**2 * np.outer(u, u), atol=1e-9)


def test_auv_without_closure_stays_out_in_its_own_frame():
    graph = MergedGraph()
    own = _walk(gtsam.Pose2(1, 1, 0), gtsam.Pose2(1, 0, 0.1), 10)
    for k in range(10):
        graph.add_usv_keyframe(k, k, (2.0 * k, 0.0, 0.0))
        graph.add_auv_keyframe("auv2", k, k, own[k], None)
        stats = graph.update()
    assert not graph.is_merged("auv2") and graph.is_merged("usv")
    assert stats.values == 10 and stats.merged == ("usv",)
    est = graph.estimate()["auv2"]
    np.testing.assert_allclose(est.se2, [[p.x(), p.y(), p.theta()] for p in own])


def test_isam2_and_batch_agree():
    a, *_ = _mission(GraphConfig(**EXACT_USV, solver="isam2", robust_kernel="none"))
    b, *_ = _mission(GraphConfig(**EXACT_USV, solver="batch", robust_kernel="none"))
    ea, eb = a.estimate(), b.estimate()
    for robot in ("usv", "auv1"):
        np.testing.assert_allclose(ea[robot].se2, eb[robot].se2, atol=2e-3)


@pytest.mark.parametrize(("kernel", "solver"), [("huber", "isam2"), ("cauchy", "batch")])
def test_robust_kernel_limits_an_outlier_closure(kernel, solver):
    plain, _, auv, _ = _mission(GraphConfig(**EXACT_USV, solver=solver, robust_kernel="none"), outlier=True)
    robust, _, _, _ = _mission(GraphConfig(**EXACT_USV, solver=solver, robust_kernel=kernel), outlier=True)
    assert _err(plain.estimate()["auv1"], auv) > 1.0
    assert _err(robust.estimate()["auv1"], auv) < 0.1


def test_withdrawn_closures_unmerge_and_rebuild():
    graph, _, _, own = _mission(GraphConfig(**EXACT_USV))
    assert graph.merges == {"auv1": 1} and graph.unmerges == {}
    graph.set_inter_robot("auv1", [])
    stats = graph.update()
    assert graph.unmerges == {"auv1": 1}
    assert stats.rebuilt and not graph.is_merged("auv1") and stats.values == N
    est = graph.estimate()["auv1"]
    np.testing.assert_allclose(est.xy, [[p.x(), p.y()] for p in own], atol=1e-9)
    # a keyframe arriving while unmerged, then re-merge through one closure
    graph.add_usv_keyframe(N, 5.5 * N, (0.0, 0.0, 0.0))
    graph.set_inter_robot("auv1", [(10, 10, gtsam.Pose2(1, 0, 0), None)])
    assert graph.update().merged == ("auv1", "usv")
    assert graph.merges == {"auv1": 2} and graph.unmerges == {"auv1": 1}


def test_out_of_order_keyframe_splits_odometry():
    graph = MergedGraph()
    graph.add_usv_keyframe(0, 0.0, (0, 0, 0))
    graph.add_usv_keyframe(2, 2.0, (2, 0, 0))
    assert graph.update().factors == 2  # prior + odometry 0->2
    assert graph.add_usv_keyframe(1, 1.0, (1, 0.1, 0))
    assert not graph.add_usv_keyframe(1, 1.0, (1, 0.1, 0))  # duplicate
    stats = graph.update()
    assert stats.factors == 3 and stats.values == 3
    est = graph.estimate()["usv"]
    assert est.index.tolist() == [0, 1, 2]
    np.testing.assert_allclose(est.se2[1], [1, 0.1, 0], atol=1e-6)


def test_sonar_only_baseline_is_the_same_code_path():
    rng = np.random.default_rng(3)
    truth = _walk(gtsam.Pose2(0, 0, 0), gtsam.Pose2(1.0, 0.0, 2 * np.pi / 40), 41)  # one circle
    own, _ = _dead_reckoning(truth, rng, np.array([0.02, 0.02, 0.01]))
    own = [OFFSET.compose(p) for p in own]  # the baseline's frame is the AUV's own frame
    graph = MergedGraph(GraphConfig(), anchor="auv1")
    for k in range(41):
        graph.add_auv_keyframe("auv1", k, float(k), own[k], None)
    graph.update()
    before = graph.estimate()["auv1"]
    end_gap_before = np.hypot(*(before.xy[-1] - before.xy[0]))
    graph.add_closure("auv1", 0, "auv1", 40, truth[0].between(truth[40]))
    graph.update()
    after = graph.estimate()["auv1"]
    assert graph.is_merged("auv1")
    assert end_gap_before > 0.3
    assert np.hypot(*(after.xy[-1] - after.xy[0])) < 0.05


def test_graph_chains_feed_pcm():
    graph, usv, auv, _ = _mission(GraphConfig(**EXACT_USV), closure_every=1000)  # no closures yet
    rng = np.random.default_rng(9)
    cands = []
    for k in range(0, N, 4):
        cands.append(Closure("usv", k, "auv1", k, usv[k].between(auv[k]), np.diag([0.1, 0.1, 0.01]) ** 2))
    for k in range(5):
        cands.append(Closure("usv", 3 * k, "auv1", 50 - k, gtsam.Pose2(*rng.uniform(-20, 20, 2), 1.0), np.eye(3) * 0.01))
    chains = {r: graph.odometry_chain(r) for r in ("usv", "auv1")}
    res = pcm_select(cands, chains, PcmConfig())
    assert list(res.kept_indices) == list(range(N // 4))
    graph.set_inter_robot("auv1", [(c.index_b, c.index_a, c.pose, None) for c in (cands[i] for i in res.kept_indices)])
    graph.update()
    assert _err(graph.estimate()["auv1"], auv) < 0.3


def test_bad_closure_inputs_raise():
    graph = MergedGraph()
    graph.add_usv_keyframe(0, 0.0, (0, 0, 0))
    with pytest.raises(GraphError):
        graph.add_inter_robot("auv9", 0, 0, (0, 0, 0))
    graph.add_auv_keyframe("auv9", 0, 0.0, (0, 0, 0))
    with pytest.raises(GraphError):
        graph.add_inter_robot("auv9", 5, 0, (0, 0, 0))
    with pytest.raises(GraphError):
        graph.set_closures("usv", "auv9", [Closure("usv", 0, "auv8", 0, gtsam.Pose2())])
    graph.set_closures("usv", "auv9", [Closure("usv", 0, "auv9", 0, gtsam.Pose3())])
    with pytest.raises(GraphError, match="Pose3"):
        graph.update()  # the planar graph cannot take a 3-D closure


@pytest.mark.parametrize("gyro_sigma_rad", [None, 1e-4])
def test_a_usv_step_sigma_from_the_gyro_keeps_an_auvs_heading_drift_out_of_the_usv(gyro_sigma_rad) -> None:
    """An AUV whose dead reckoning turns 0.3 deg per step more than it does, claiming 0.002 rad per step, joined
    to a USV going straight by closures: with the LiDAR's step sigmas the USV takes a share of the false turn;
    with a gyro-fused heading sigma per step it keeps its heading."""
    usv = _walk(gtsam.Pose2(0, 0, 0), gtsam.Pose2(2.0, 0.0, 0.0), 40)
    auv = _walk(gtsam.Pose2(0, -5, 0), gtsam.Pose2(2.0, 0.0, 0.0), 40)
    own = _walk(gtsam.Pose2(0, -5, 0), gtsam.Pose2(2.0, 0.0, np.radians(0.3)), 40)
    graph = MergedGraph(GraphConfig(dvl_odometry_sigmas=(0.02, 0.02, 0.002)))
    steps = None if gyro_sigma_rad is None else (0.2, 0.2, gyro_sigma_rad)
    for k in range(40):
        graph.add_usv_keyframe(k, float(k), usv[k], steps)
        graph.add_auv_keyframe("auv1", k, float(k), own[k])
        if k % 5 == 4:
            graph.add_inter_robot("auv1", k, k, usv[k].between(auv[k]), np.diag([0.1, 0.1, 0.01]) ** 2)
        graph.update()
    turn = float(np.degrees(np.ptp(graph.estimate()["usv"].yaw)))  # the USV's estimated heading change
    if gyro_sigma_rad is None:
        assert turn > 2.0
    else:
        assert turn < 0.2


def test_an_auvs_own_revisits_correct_its_drift_merged_or_in_its_own_frame():
    """auv1 merges on closures near its start, then drifts (a heading bias in its dead reckoning); closures of it
    with itself where it passes its first keyframes again (usv.auv_revisits) pull its far end back. Not merged, the
    same closures are solved in its own frame (held at its first keyframe), which it keeps until it merges."""
    truth = _walk(gtsam.Pose2(4, 2, 0.0), gtsam.Pose2(1.5, 0.0, 2 * np.pi / N), N)  # one full circle
    bias = gtsam.Pose2(0.0, 0.0, 0.004)  # per step: 14 degrees over the circle
    own = [OFFSET.inverse().compose(truth[0])]
    for a, b in zip(truth, truth[1:]):
        own.append(own[-1].compose(a.between(b)).compose(bias))
    cov = np.diag([0.0004, 0.0004, 1e-6])

    def mission(revisits: bool, merged: bool) -> MergedGraph:
        graph = MergedGraph(GraphConfig(odometry_sigmas=(0.001, 0.001, 0.0001), min_odometry_sigmas=(0.02, 0.02, 0.005)))
        for k in range(N):
            graph.add_usv_keyframe(k, float(k), (0.0, 0.5 * k, 0.0))
            graph.add_auv_keyframe("auv1", k, float(k) + 0.2, own[k], cov)
        usv = [gtsam.Pose2(0.0, 0.5 * k, 0.0) for k in range(N)]
        if merged:
            inter = [(k, k, usv[k].between(truth[k]), None) for k in range(4)]
            graph.set_inter_robot("auv1", inter)
        if revisits:
            noise = np.diag([1e-4, 1e-4, 1e-6])
            same = [Closure("auv1", j, "auv1", N - 4 + j, truth[j].between(truth[N - 4 + j]), noise) for j in range(4)]
            graph.set_closures("auv1", "auv1", same)
        graph.update()
        return graph

    plain, corrected = mission(False, True), mission(True, True)
    assert corrected.is_merged("auv1") and plain.is_merged("auv1")
    far = slice(N // 2 - 5, N // 2 + 5)
    assert _err(plain.estimate()["auv1"], truth) > 2.0 * _err(corrected.estimate()["auv1"], truth)
    err_far = [
        np.hypot(*(g.estimate()["auv1"].xy[far] - np.array([[p.x(), p.y()] for p in truth[far]])).T).mean()
        for g in (plain, corrected)
    ]
    assert err_far[1] < 0.5 * err_far[0]
    alone, dead_reckoning = mission(True, False), mission(False, False)
    assert not alone.is_merged("auv1") and not dead_reckoning.is_merged("auv1")
    np.testing.assert_allclose(dead_reckoning.estimate()["auv1"].se2, [[p.x(), p.y(), p.theta()] for p in own])
    in_own_frame = [OFFSET.inverse().compose(p) for p in truth]  # the truth in the frame its dead reckoning starts in
    assert _err(alone.estimate()["auv1"], in_own_frame) < 0.5 * _err(dead_reckoning.estimate()["auv1"], in_own_frame)
    np.testing.assert_allclose(alone.estimate()["auv1"].se2[0], dead_reckoning.estimate()["auv1"].se2[0], atol=1e-6)


def test_keys_are_gtsam_symbols():
    graph = MergedGraph()
    graph.add_usv_keyframe(0, 0.0, (0, 0, 0))
    graph.add_auv_keyframe("auv1", 7, 0.0, (0, 0, 0))
    for robot, index in (("usv", 0), ("usv", 123456), ("auv1", 7), ("auv1", 2**40)):
        char = chr(gtsam.Symbol(graph.key(robot, 0)).chr())
        assert graph.key(robot, index) == gtsam.Symbol(char, index).key()


def test_an_estimate_read_between_events_is_the_one_read_at_the_end():
    """Trajectories are cached per robot until its keyframes, its own closures or (merged) the solve change:
    reading the estimate after every event gives what a graph fed the same events and read once gives, through
    a merge, an out-of-order keyframe, an own-frame solve, a withdrawal (unmerge) and a re-merge."""
    rng = np.random.default_rng(3)
    usv = _walk(gtsam.Pose2(0, 0, 0), gtsam.Pose2(2.0, 0.0, 0.08), 24)
    auv = _walk(gtsam.Pose2(4, 2, 0.3), gtsam.Pose2(1.5, 0.0, 0.07), 24)
    own, covs = _dead_reckoning(auv, rng, DR_SIGMA)
    other = _walk(gtsam.Pose2(0, 5, 0), gtsam.Pose2(1.0, 0.0, 0.1), 24)
    inter = [(k, k, usv[k].between(auv[k]), None) for k in (3, 7)]
    revisit = [Closure("auv2", 1, "auv2", 20, other[1].between(other[20]).compose(gtsam.Pose2(0.3, 0, 0.02)), None)]
    events: list[tuple] = []
    for k in range(24):
        if k != 5:
            events.append(("usv", k, usv[k]))
        events += [("auv", "auv1", k, own[k], covs[k]), ("auv", "auv2", k, other[k], None)]
        if k == 8:
            events += [("usv", 5, usv[5]), ("inter", inter)]
        if k == 12:
            events.append(("inter", []))
        if k == 16:
            events.append(("inter", inter[:1]))
        if k == 21:
            events.append(("own", revisit))
        if k % 3 == 2:
            events.append(("update",))

    def apply(graph: MergedGraph, e: tuple) -> None:
        if e[0] == "usv":
            graph.add_usv_keyframe(e[1], float(e[1]), e[2])
        elif e[0] == "auv":
            graph.add_auv_keyframe(e[1], e[2], float(e[2]), e[3], e[4])
        elif e[0] == "inter":
            graph.set_inter_robot("auv1", e[1])
        elif e[0] == "own":
            graph.set_closures("auv2", "auv2", e[1])
        else:
            graph.update()

    read = MergedGraph(GraphConfig(**EXACT_USV))
    for n, event in enumerate(events, 1):
        apply(read, event)
        once = MergedGraph(GraphConfig(**EXACT_USV))
        for e in events[:n]:
            apply(once, e)
        got, want = read.estimate(), once.estimate()
        assert got.keys() == want.keys()
        for robot in want:
            assert got[robot].index.tolist() == want[robot].index.tolist()
            np.testing.assert_allclose(got[robot].se2, want[robot].se2, atol=1e-6, err_msg=f"{robot} after event {n}")
            last = int(want[robot].index[-1])
            assert read.pose(robot, last) == pytest.approx(tuple(want[robot].se2[-1]), abs=1e-6)
    assert read.merges == {"auv1": 2} and read.unmerges == {"auv1": 1}
    assert not read.is_merged("auv2")


def test_the_odometry_chain_grows_with_appended_keyframes_into_the_chain_built_whole() -> None:
    rng = np.random.default_rng(3)
    grown, whole = MergedGraph(), MergedGraph()
    poses = np.cumsum(rng.normal(0.0, 1.0, (40, 3)), axis=0)
    covs = [np.diag(rng.uniform(0.01, 0.1, 3)) for _ in poses]
    order = [*range(0, 30), 35, 31, 30, *range(32, 35), *range(36, 40)]  # 31 and 30 arrive late, between others
    for n, i in enumerate(order):
        grown.add_auv_keyframe("auv1", i, float(i), tuple(poses[i]), covs[i])
        if n % 3 == 0 or n == len(order) - 1:
            chain = grown.odometry_chain("auv1")  # read between arrivals, as PCM does
    for i in sorted(order):
        whole.add_auv_keyframe("auv1", i, float(i), tuple(poses[i]), covs[i])
    ref = whole.odometry_chain("auv1")
    assert np.array_equal(chain.keys, np.arange(40))
    for f in ("keys", "poses", "cumulative"):
        assert np.array_equal(getattr(chain, f), getattr(ref, f)), f


def test_the_default_huber_kernel_keeps_a_biased_clique_from_bending_the_usv():
    """An AUV's closures agree with each other but those of an eighth of the mission sit 1.5 m off (registrations
    of a distorted sonar submap, with correct ones before and after): with Gaussian closures the USV's trajectory
    bends toward them, with the default Huber kernel it bends far less."""
    usv = _walk(gtsam.Pose2(0, 0, 0), gtsam.Pose2(2.0, 0.0, 0.08))
    auv = _walk(gtsam.Pose2(4, 2, 0.3), gtsam.Pose2(1.5, 0.0, 0.07))
    own = [OFFSET.inverse().compose(p) for p in auv]  # exact dead reckoning
    bent = {}
    for kernel in ("none", "huber"):
        graph = MergedGraph(GraphConfig(robust_kernel=kernel))
        for k in range(N):
            graph.add_usv_keyframe(k, 5.5 * k, usv[k], (0.05, 0.05, 0.005))
            graph.add_auv_keyframe("auv1", k, 5.5 * k + 0.3, own[k], np.diag([1e-4, 1e-4, 1e-6]))
            if k % 2 == 1:
                bias = gtsam.Pose2(0.0, 1.5 if N // 2 <= k < 5 * N // 8 else 0.0, 0.0)
                graph.add_inter_robot("auv1", k, k, usv[k].between(auv[k]).compose(bias))
            graph.update()
        assert graph.is_merged("auv1")
        bent[kernel] = _err(graph.estimate()["usv"], usv)
    assert bent["none"] > 0.6
    assert bent["huber"] < 0.4 * bent["none"]


def _short_dvl_mission(cfg: GraphConfig, solver_updates: bool = True) -> tuple[MergedGraph, list[gtsam.Pose2]]:
    """An AUV on a 100 m leg whose DVL reads 4 % short (its odometry exact otherwise), closures to the USV (held
    exactly where the truth is) only on its first 40 m; the USV sits at the AUV's truth."""
    truth = _walk(gtsam.Pose2(3.0, -2.0, 0.4), gtsam.Pose2(1.0, 0.0, 0.0), 101)
    own = [gtsam.Pose2(0.0, 0.0, 0.0)]
    for a, b in zip(truth, truth[1:]):
        step = a.between(b)
        own.append(own[-1].compose(gtsam.Pose2(0.96 * step.x(), 0.96 * step.y(), step.theta())))
    graph = MergedGraph(cfg)
    for k, p in enumerate(truth):
        graph.add_usv_keyframe(k, float(k), p)
        graph.add_auv_keyframe("auv1", k, float(k), own[k], None)
    closures = [(k, k, gtsam.Pose2(), np.diag([0.05, 0.05, 0.002]) ** 2) for k in (2, 6, 10, 30, 34, 38)]
    graph.set_inter_robot("auv1", closures)
    graph.update()
    return graph, truth


@pytest.mark.parametrize("solver", ["isam2", "batch"])
def test_an_estimated_dvl_scale_stretches_the_auvs_odometry_beyond_its_closures(solver):
    """Closures over the first 40 m of a leg tell the DVL's scale; estimated, it carries the AUV's last 60 m (where
    no closure is) to within centimetres, where the odometry as measured ends 2.4 m short."""
    common = dict(EXACT_USV, solver=solver, robust_kernel="none", dvl_odometry_sigmas=(0.01, 0.01, 0.0005))
    fixed, truth = _short_dvl_mission(GraphConfig(**common, dvl_scale="fixed", dvl_scale_sigma=0.05))
    estimated, _ = _short_dvl_mission(GraphConfig(**common, dvl_scale="estimated", dvl_scale_sigma=0.05))
    end = np.array([truth[-1].x(), truth[-1].y()])
    assert np.linalg.norm(fixed.estimate()["auv1"].xy[-1] - end) > 1.5
    assert np.linalg.norm(estimated.estimate()["auv1"].xy[-1] - end) < 0.1
    scale = estimated.dvl_scale("auv1")
    assert scale is not None and abs(scale - 1 / 0.96) < 2e-3
    assert fixed.dvl_scale("auv1") is None and estimated.dvl_scale("usv") is None
    # withdrawn closures take the scale out with the AUV; re-merged, it is estimated again
    estimated.set_inter_robot("auv1", [])
    estimated.update()
    assert not estimated.is_merged("auv1") and estimated.dvl_scale("auv1") is None
    estimated.set_inter_robot("auv1", [(k, k, gtsam.Pose2(), np.diag([0.05, 0.05, 0.002]) ** 2) for k in (2, 38)])
    estimated.update()
    scale = estimated.dvl_scale("auv1")
    assert scale is not None and abs(scale - 1 / 0.96) < 5e-3
