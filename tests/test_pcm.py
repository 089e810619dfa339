"""PCM: real two-robot g2o graphs (Kimera-RPGO's counts), synthetic SE(2) inliers/outliers, exact max clique."""

from __future__ import annotations

import itertools
from pathlib import Path

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_usv.closure import Closure
from onboard_usv.graph_config import PcmConfig
from onboard_usv.lie_batch import SE2, SE3
from onboard_usv.max_clique import maximum_clique
from onboard_usv.pcm import GraphError, OdometryChain, chi2_bound, pcm_select

REAL = Path(__file__).parent / "data" / "real"


def load_g2o(name: str) -> tuple[str, OdometryChain, list[Closure], int, int]:
    """(robot char, odometry chain, loop closures, number of odometry factors, number of values) of a g2o file.

    Edges between consecutive keys of one robot are odometry, every other edge is a loop closure (Kimera-RPGO).
    """
    graph, values = gtsam.readG2o(str(REAL / name), True)
    odometry: dict[int, tuple[gtsam.Pose3, np.ndarray]] = {}
    closures = []
    for i in range(graph.size()):
        f = graph.at(i)
        s1, s2 = (gtsam.Symbol(k) for k in f.keys())
        cov = f.noiseModel().covariance()
        if s1.chr() == s2.chr() and s2.index() == s1.index() + 1:
            odometry[s1.index()] = (f.measured(), cov)
        else:
            closures.append(Closure(chr(s1.chr()), s1.index(), chr(s2.chr()), s2.index(), f.measured(), cov))
    robot = chr(gtsam.Symbol(f.keys()[0]).chr())
    n = len(odometry) + 1
    chain = OdometryChain.from_betweens(
        range(n),
        values.atPose3(gtsam.Symbol(robot, 0).key()),
        [odometry[k][0] for k in range(n - 1)],
        [odometry[k][1] for k in range(n - 1)],
    )
    return robot, chain, closures, len(odometry), values.size()


def kimera_cfg(odometry: float, pairwise: float) -> PcmConfig:
    """Kimera-RPGO's thresholds are on the (unsquared) Mahalanobis norm; ours on its square. It keeps a clique of
    any size."""
    return PcmConfig(odometry_threshold=odometry**2, pairwise_threshold=pairwise**2, min_clique_size=1)


@pytest.fixture(scope="module")
def robots():
    return {r[0]: r for r in (load_g2o("robot_a.g2o"), load_g2o("robot_b.g2o"))}


def test_g2o_files_match_sources(robots):
    _, chain_a, lc_a, odo_a, values_a = robots["a"]
    _, chain_b, lc_b, odo_b, values_b = robots["b"]
    assert (odo_a, len(lc_a), values_a) == (49, 3, 50)
    assert (odo_b + len(lc_b), values_b) == (43, 42)
    assert len(chain_a.keys) == 50 and len(chain_b.keys) == 42


@pytest.mark.parametrize(("thresholds", "factors", "values"), [((0.0, 10.0), 50, 50), ((100.0, 100.0), 53, 50)])
def test_robot_a_counts(robots, thresholds, factors, values):
    _, chain, closures, n_odo, n_values = robots["a"]
    res = pcm_select(closures, {"a": chain}, kimera_cfg(*thresholds))
    # Factors as Kimera-RPGO counts them: odometry + the prior on a0 + kept loop closures.
    assert n_odo + 1 + len(res.kept_indices) == factors
    assert n_values == values
    if thresholds[0] == 0.0:
        assert res.odometry_rejected == (0, 1, 2)


def test_two_robots_counts(robots):
    _, chain_a, lc_a, odo_a, val_a = robots["a"]
    _, chain_b, lc_b, odo_b, val_b = robots["b"]
    chains = {"a": chain_a, "b": chain_b}
    cfg = kimera_cfg(0.0, 0.0)
    res = pcm_select(lc_a + lc_b, chains, cfg)
    assert odo_a + 1 + odo_b + len(res.kept_indices) == 91
    assert val_a + val_b == 92
    noise = np.eye(6) * 0.01
    inter = [Closure("a", 1, "b", 1, gtsam.Pose3(), noise), Closure("a", 2, "b", 2, gtsam.Pose3(), noise)]
    res = pcm_select(lc_a + lc_b + inter, chains, cfg)
    # Pairwise bound 0: no two inter-robot closures agree, the maximum clique is a single closure.
    assert odo_a + 1 + odo_b + len(res.kept_indices) == 92
    assert len(set(res.kept_indices) & {5, 6}) == 1
    # High thresholds keep everything (Kimera-RPGO: 96 factors, then 97 with a1-b1).
    res = pcm_select(lc_a + lc_b + inter[:1], chains, kimera_cfg(100.0, 100.0))
    assert odo_a + 1 + odo_b + len(res.kept_indices) == 97


def _compose_cov(a, cov_a, b, cov_b):
    """Sequential first-order propagation of right-perturbation covariances through ``a * b``."""
    ad = b.inverse().AdjointMap()
    return a.compose(b), ad @ cov_a @ ad.T + cov_b


def _inverse_cov(a, cov_a):
    ad = a.AdjointMap()
    return a.inverse(), ad @ cov_a @ ad.T


@pytest.mark.parametrize("scale_sigmas", [(0.0, 0.0), (0.04, 0.05)])
@pytest.mark.parametrize("pose_type", [gtsam.Pose2, gtsam.Pose3])
def test_pairwise_distance_matches_sequential_composition(pose_type, scale_sigmas):
    """With a scale sigma, each robot's odometry from i to j also carries sigma^2 t t^T on its translation (t
    the displacement in j's frame): one scale error over the span, not one per step."""
    rng = np.random.default_rng(3)
    group = SE2 if pose_type is gtsam.Pose2 else SE3

    def rand_pose(scale):
        return pose_type.Expmap(rng.normal(size=group.dim) * scale)

    def rand_cov():
        m = rng.normal(size=(group.dim, group.dim)) * 0.1
        return m @ m.T + np.eye(group.dim) * 0.01

    chains, steps = {}, {}
    for robot, sigma in zip("ab", scale_sigmas, strict=True):
        between = [rand_pose(0.5) for _ in range(6)]
        covs = [rand_cov() for _ in range(6)]
        steps[robot] = (between, covs)
        chains[robot] = OdometryChain.from_betweens(range(7), rand_pose(2.0), between, covs, sigma)
    translation = slice(0, 2) if pose_type is gtsam.Pose2 else slice(3, 6)
    c1 = Closure("a", 1, "b", 5, rand_pose(1.0), rand_cov())
    c2 = Closure("b", 2, "a", 4, rand_pose(1.0), rand_cov())  # reversed robot order on purpose
    res = pcm_select([c1, c2], chains, PcmConfig())

    def odom(robot, i, j):
        between, covs = steps[robot]
        pose, cov = pose_type(), np.zeros((group.dim, group.dim))
        for k in range(min(i, j), max(i, j)):
            pose, cov = _compose_cov(pose, cov, between[k], covs[k])
        m = pose.matrix()
        n = m.shape[0] - 1
        u = m[:n, :n].T @ m[:n, n]
        cov[translation, translation] += scale_sigmas["ab".index(robot)] ** 2 * np.outer(u, u)
        return (pose, cov) if i <= j else _inverse_cov(pose, cov)

    # Loop Z1^-1 * T^a_{1,4} * Z2' * T^b_{2,5} with Z2' = Z2^-1 (from a4 to b2).
    e, cov = _inverse_cov(c1.pose, c1.covariance)
    for pose, pcov in (odom("a", 1, 4), _inverse_cov(c2.pose, c2.covariance), odom("b", 2, 5)):
        e, cov = _compose_cov(e, cov, pose, pcov)
    r = pose_type.Logmap(e)
    expected = r @ np.linalg.solve(cov, r)
    assert res.distances[0, 1] == pytest.approx(expected, rel=1e-6)
    pose, cov = chains["a"].between(1, 4)
    ref_pose, ref_cov = odom("a", 1, 4)
    assert pose.equals(ref_pose, 1e-9) and np.allclose(cov, ref_cov)


def _synthetic_pose2(n_in: int, n_out: int, seed: int):
    """USV and AUV chains (the AUV in its own, offset frame), true closures with small noise, random outliers."""
    rng = np.random.default_rng(seed)
    offset = gtsam.Pose2(35.0, -12.0, 0.9)  # AUV frame in the USV frame, unknown to PCM
    sig = np.array([0.1, 0.1, 0.01])
    step_cov = np.diag([0.2, 0.2, 0.02]) ** 2

    def chain(start, turn):
        poses = [start]
        for _ in range(59):
            poses.append(poses[-1].compose(gtsam.Pose2(2.0, 0.0, turn)))
        return poses

    usv = chain(gtsam.Pose2(0, 0, 0), 0.05)
    auv_true = chain(gtsam.Pose2(5, 3, 0.3), -0.04)  # in the USV frame
    auv_own = [offset.inverse().compose(p) for p in auv_true]
    chains = {
        "usv": OdometryChain.from_poses(range(60), usv, [step_cov] * 59),
        "auv": OdometryChain.from_poses(range(60), auv_own, [step_cov] * 59),
    }
    closures, inliers = [], []
    for k in range(n_in + n_out):
        j, i = (int(v) for v in rng.integers(0, 60, size=2))
        if k < n_in:
            z = usv[j].between(auv_true[i]).compose(gtsam.Pose2(*(rng.normal(size=3) * sig * 0.3)))
            inliers.append(k)
        else:
            z = gtsam.Pose2(*rng.uniform(-30, 30, size=2), rng.uniform(-np.pi, np.pi))
        closures.append(Closure("usv", j, "auv", i, z, np.diag(sig**2)))
    order = rng.permutation(len(closures))
    closures = [closures[k] for k in order]
    return closures, chains, sorted(int(np.flatnonzero(order == k)[0]) for k in inliers)


@pytest.mark.parametrize(("n_in", "n_out", "seed"), [(12, 30, 0), (25, 75, 1), (6, 40, 2)])
def test_synthetic_keeps_exactly_the_inliers(n_in, n_out, seed):
    closures, chains, inliers = _synthetic_pose2(n_in, n_out, seed)
    res = pcm_select(closures, chains, PcmConfig())
    assert list(res.kept_indices) == inliers
    assert res.pairwise_threshold == pytest.approx(11.34, abs=0.01)
    sub = res.consistency[np.ix_(inliers, inliers)]
    assert sub[~np.eye(len(inliers), dtype=bool)].all()


def test_disabled_keeps_all_and_min_clique_rejects_lone_closures():
    closures, chains, _ = _synthetic_pose2(5, 10, 4)
    assert pcm_select(closures, chains, PcmConfig(enabled=False)).kept_indices == tuple(range(15))
    assert pcm_select(closures[:1], chains, PcmConfig(min_clique_size=2)).kept_indices == ()
    assert pcm_select([], chains, PcmConfig()).kept_indices == ()


def test_separate_robot_pairs_get_separate_cliques():
    closures, chains, inliers = _synthetic_pose2(8, 8, 5)
    chains = {**chains, "auv2": chains["auv"]}
    renamed = [Closure(c.robot_a, c.index_a, "auv2", c.index_b, c.pose, c.covariance) for c in closures]
    res = pcm_select(closures + renamed, chains, PcmConfig())
    assert list(res.kept_indices) == inliers + [k + len(closures) for k in inliers]
    assert not res.consistency[: len(closures), len(closures) :].any()


def test_unknown_robot_or_key_raises():
    closures, chains, _ = _synthetic_pose2(3, 0, 6)
    with pytest.raises(GraphError):
        pcm_select(closures, {"usv": chains["usv"]}, PcmConfig())
    bad = Closure("usv", 999, "auv", 0, gtsam.Pose2(), np.eye(3))
    with pytest.raises(GraphError):
        pcm_select([bad], chains, PcmConfig())


def test_chi2_bounds():
    assert chi2_bound(0.99, 3) == pytest.approx(11.345, abs=1e-3)
    assert chi2_bound(0.99, 6) == pytest.approx(16.812, abs=1e-3)


def _brute_force_clique_size(adj: np.ndarray) -> int:
    n = len(adj)
    for size in range(n, 0, -1):
        for subset in itertools.combinations(range(n), size):
            if all(adj[i, j] for i, j in itertools.combinations(subset, 2)):
                return size
    return 0


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 11), st.floats(0.05, 0.95), st.integers(0, 2**31 - 1))
def test_maximum_clique_is_exact(n, density, seed):
    rng = np.random.default_rng(seed)
    upper = np.triu(rng.random((n, n)) < density, 1)
    adj = upper | upper.T
    clique = maximum_clique(adj)
    assert all(adj[i, j] for i, j in itertools.combinations(clique, 2))
    assert len(clique) == _brute_force_clique_size(adj)


def test_maximum_clique_finds_planted_clique_among_hundreds():
    rng = np.random.default_rng(7)
    n = 400
    upper = np.triu(rng.random((n, n)) < 0.1, 1)
    adj = upper | upper.T
    planted = rng.choice(n, 60, replace=False)
    adj[np.ix_(planted, planted)] = True
    assert maximum_clique(adj) == sorted(planted.tolist())


def test_maximum_clique_thousands_deep_does_not_recurse() -> None:
    """A long mission's PCM can hold a clique of thousands of consistent closures (a 1-hour run hit Python's
    recursion limit at ~1000): the search is iterative."""
    n = 2500
    adj = np.ones((n, n), dtype=bool)
    adj[0, 1:] = adj[1:, 0] = False  # vertex 0 is an outlier
    assert maximum_clique(adj) == list(range(1, n))


@pytest.mark.parametrize(("scale_sigma", "consistent"), [(0.0, False), (0.03, True)])
def test_closures_far_apart_agree_through_a_dvl_scale_error(scale_sigma, consistent):
    """An AUV runs 60 m straight on a DVL that reads 4 % short; two exact closures to the USV at its first and its
    last keyframe imply frame offsets 2.4 m apart. Independent 4 cm steps cannot explain that; one scale error of
    3 % (1.8 m over the 60 m) can."""
    step_cov = np.diag([0.04, 0.04, 0.001]) ** 2
    truth = [gtsam.Pose2(3.0 * k, 0.0, 0.0) for k in range(21)]
    own = [gtsam.Pose2(0.96 * 3.0 * k, 0.0, 0.0) for k in range(21)]
    chains = {
        "usv": OdometryChain.from_poses(range(21), truth, [step_cov * 1e-4] * 20),
        "auv": OdometryChain.from_poses(range(21), own, [step_cov] * 20, scale_sigma),
    }
    closures = [Closure("usv", k, "auv", k, gtsam.Pose2(0.0, 5.0, 0.0), np.diag([0.1, 0.1, 0.01]) ** 2) for k in (0, 20)]
    res = pcm_select(closures, chains, PcmConfig(min_clique_size=2))
    assert bool(res.consistency[0, 1]) is consistent
    assert len(res.kept_indices) == (2 if consistent else 0)
