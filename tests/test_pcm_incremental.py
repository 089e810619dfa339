"""Incremental PCM: the same consistency graph and a maximum clique as the batch pcm_select, one row per closure."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_usv.closure import Closure
from onboard_usv.graph_config import PcmConfig
from onboard_usv.max_clique import clique_of_size, maximum_clique
from onboard_usv.pcm import GraphError, OdometryChain, pcm_select
from onboard_usv.pcm_incremental import IncrementalPcm

_SIG = np.array([0.1, 0.1, 0.01])
_STEP_COV = np.diag([0.2, 0.2, 0.02]) ** 2
_N_KEYS = 60


def _path(start: gtsam.Pose2, turn: float) -> list[gtsam.Pose2]:
    poses = [start]
    for _ in range(_N_KEYS - 1):
        poses.append(poses[-1].compose(gtsam.Pose2(2.0, 0.0, turn)))
    return poses


def _chain(poses: list[gtsam.Pose2], m: int = _N_KEYS) -> OdometryChain:
    return OdometryChain.from_poses(range(m), poses[:m], [_STEP_COV] * (m - 1))


def _scene(seed: int, n_in: int, n_alias: int, n_out: int, noise: float, intra: bool):
    """Shuffled closures of one robot pair: true ones (noise in sigmas), a self-consistent aliased cluster on a
    wrong frame offset, random outliers; some given in the reversed robot order. Returns (closures, poses)."""
    rng = np.random.default_rng(seed)
    usv = _path(gtsam.Pose2(0, 0, 0), 0.05)
    auv_true = usv if intra else _path(gtsam.Pose2(5, 3, 0.3), -0.04)
    offset = gtsam.Pose2() if intra else gtsam.Pose2(35.0, -12.0, 0.9)
    auv_own = [offset.inverse().compose(p) for p in auv_true]
    robots = ("usv", "usv") if intra else ("usv", "auv")
    alias = gtsam.Pose2(6.0, -4.0, 0.3)
    closures = []
    for k in range(n_in + n_alias + n_out):
        j, i = (int(v) for v in rng.integers(0, _N_KEYS, size=2))
        wobble = gtsam.Pose2(*(rng.normal(size=3) * _SIG * noise))
        if k < n_in:
            z = usv[j].between(auv_true[i]).compose(wobble)
        elif k < n_in + n_alias:
            z = usv[j].between(alias.compose(auv_true[i])).compose(wobble)
        else:
            z = gtsam.Pose2(*rng.uniform(-30, 30, size=2), rng.uniform(-np.pi, np.pi))
        c = Closure(robots[0], j, robots[1], i, z, np.diag(_SIG**2))
        if rng.random() < 0.3:  # the same closure from the other robot's side
            ad = z.AdjointMap()
            c = Closure(robots[1], i, robots[0], j, z.inverse(), ad @ c.covariance @ ad.T)
        closures.append(c)
    order = rng.permutation(len(closures))
    poses = {robots[0]: usv, robots[1]: auv_own}
    return [closures[k] for k in order], poses


def _is_unique_maximum(adj: np.ndarray, clique: tuple[int, ...]) -> bool:
    """Whether no other clique of the same size exists (removing any member leaves only smaller cliques)."""
    n = len(adj)
    for u in clique:
        rest = np.array([v for v in range(n) if v != u], dtype=int)
        if len(rest) and clique_of_size(adj[np.ix_(rest, rest)], len(clique)) is not None:
            return False
    return True


def _off_diagonal(m: np.ndarray) -> np.ndarray:
    return m[~np.eye(len(m), dtype=bool)]


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_in=st.integers(0, 14),
    n_alias=st.integers(0, 8),
    n_out=st.integers(0, 12),
    noise=st.floats(0.2, 4.0),
    min_clique=st.integers(1, 4),
    intra=st.booleans(),
)
def test_incremental_equals_batch(seed, n_in, n_alias, n_out, noise, min_clique, intra):
    closures, poses = _scene(seed, n_in, n_alias, n_out, noise, intra)
    chains = {r: _chain(p) for r, p in poses.items()}
    cfg = PcmConfig(min_clique_size=min_clique)
    robot_b = "usv" if intra else "auv"
    pcm = IncrementalPcm("usv", robot_b, cfg)
    tracked: set[int] = set()
    for k, c in enumerate(closures):
        update = pcm.add(c, chains)
        assert update.changed == bool(update.added or update.removed)
        tracked = (tracked - set(update.removed)) | set(update.added)
        assert tracked == set(update.kept_indices) == set(pcm.kept_indices)
        batch = pcm_select(closures[: k + 1], chains, cfg)
        adj = batch.consistency
        assert np.array_equal(_off_diagonal(pcm.consistency), _off_diagonal(adj))
        assert pcm.odometry_rejected == batch.odometry_rejected
        kept = pcm.kept_indices
        assert len(kept) == len(batch.kept_indices)
        assert all(adj[i, j] for i in kept for j in kept if i != j)
        if _is_unique_maximum(adj, batch.kept_indices):
            assert kept == batch.kept_indices


def test_consistent_closures_only_grow_the_clique_and_accepted_ones_stay():
    """An inlier consistent with the kept clique costs no clique search; an outlier with few consistent
    neighbours costs none either; the kept set only ever grows."""
    closures, poses = _scene(3, 150, 0, 150, 0.3, False)
    chains = {r: _chain(p) for r, p in poses.items()}
    pcm = IncrementalPcm("usv", "auv", PcmConfig())
    kept_before: set[int] = set()
    searches = 0
    for idx, c in enumerate(closures):
        update = pcm.add(c, chains)
        consistent = all(pcm.consistency[idx, k] for k in kept_before)
        if consistent and len(kept_before) >= 3:
            assert update.added == (idx,) and not update.resolved
        if not consistent:
            assert idx not in update.kept_indices and not update.changed
        searches += update.resolved
        assert kept_before <= set(update.kept_indices)
        kept_before = set(update.kept_indices)
    assert len(kept_before) == 150
    assert searches < 10
    assert set(pcm_select(closures, chains, PcmConfig()).kept_indices) == kept_before


def test_alias_cluster_is_replaced_by_the_larger_true_one():
    aliased, poses = _scene(5, 0, 6, 0, 0.3, False)
    inliers, _ = _scene(6, 12, 0, 0, 0.3, False)
    chains = {r: _chain(p) for r, p in poses.items()}
    pcm = IncrementalPcm("usv", "auv", PcmConfig())
    assert pcm.extend(aliased, chains).kept_indices == tuple(range(6))
    update = pcm.extend(inliers, chains)
    assert update.resolved
    assert set(update.removed) == set(range(6))
    assert set(update.kept_indices) == set(range(6, 18))


def test_growing_chains_and_a_changed_chain_give_the_batch_result():
    closures, poses = _scene(11, 15, 0, 15, 0.5, False)
    closures.sort(key=lambda c: max(c.index_a, c.index_b))
    cfg = PcmConfig()
    pcm = IncrementalPcm("usv", "auv", cfg)
    for c in closures:
        m = max(c.index_a, c.index_b) + 1
        update = pcm.add(c, {r: _chain(p, m) for r, p in poses.items()})
    full = {r: _chain(p) for r, p in poses.items()}
    assert set(update.kept_indices) == set(pcm_select(closures, full, cfg).kept_indices)
    # an odometry chain re-estimated in place (not just appended) re-solves the pair exactly
    bent = {**poses, "auv": [p.compose(gtsam.Pose2(0.0, 0.0, 0.01 * k)) for k, p in enumerate(poses["auv"])]}
    bent_chains = {r: _chain(p) for r, p in bent.items()}
    extra = Closure("usv", 1, "auv", 1, gtsam.Pose2(), np.diag(_SIG**2))
    update = pcm.add(extra, bent_chains)
    assert update.resolved and update.searched == len(closures) + 1
    batch = pcm_select([*closures, extra], bent_chains, cfg)
    assert np.array_equal(_off_diagonal(pcm.consistency), _off_diagonal(batch.consistency))
    assert len(update.kept_indices) == len(batch.kept_indices)


def test_disabled_keeps_everything_and_bad_input_raises():
    closures, poses = _scene(2, 3, 0, 3, 0.3, False)
    chains = {r: _chain(p) for r, p in poses.items()}
    pcm = IncrementalPcm("usv", "auv", PcmConfig(enabled=False))
    assert pcm.extend(closures, chains).kept_indices == tuple(range(6))
    pcm = IncrementalPcm("usv", "auv", PcmConfig())
    with pytest.raises(GraphError):
        pcm.add(Closure("usv", 0, "auv2", 0, gtsam.Pose2(), np.eye(3)), chains)
    with pytest.raises(GraphError):
        pcm.add(closures[0], {"usv": chains["usv"]})
    with pytest.raises(GraphError):
        pcm.add(Closure("usv", 999, "auv", 0, gtsam.Pose2(), np.eye(3)), chains)
    pcm.add(closures[0], chains)
    with pytest.raises(GraphError):
        pcm.add(Closure("usv", 0, "auv", 0, gtsam.Pose3(), np.eye(6)), chains)
    assert len(pcm) == 1


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.floats(0.05, 0.95), st.integers(0, 2**31 - 1), st.integers(1, 6))
def test_clique_of_size_finds_one_exactly_when_it_exists(n, density, seed, size):
    rng = np.random.default_rng(seed)
    upper = np.triu(rng.random((n, n)) < density, 1)
    adj = upper | upper.T
    found = clique_of_size(adj, size)
    assert (found is not None) == (len(maximum_clique(adj)) >= size)
    if found is not None:
        assert len(found) >= size and all(adj[i, j] for i in found for j in found if i != j)


def test_a_chain_with_another_scale_sigma_re_solves_the_old_pairs():
    """Distances between closures already held were computed with the chains' scale sigma; a chain that carries
    another one is not an extension of the previous chain, so every pair is tested again (as ``pcm_select`` would)."""
    truth = [gtsam.Pose2(3.0 * k, 0.0, 0.0) for k in range(21)]
    own = [gtsam.Pose2(0.96 * 3.0 * k, 0.0, 0.0) for k in range(21)]
    step = np.diag([0.04, 0.04, 0.001]) ** 2

    def chains(scale_sigma: float) -> dict[str, OdometryChain]:
        return {
            "usv": OdometryChain.from_poses(range(21), truth, [step * 1e-4] * 20),
            "auv": OdometryChain.from_poses(range(21), own, [step] * 20, scale_sigma),
        }

    closures = [Closure("usv", k, "auv", k, gtsam.Pose2(0.0, 5.0, 0.0), np.diag([0.1, 0.1, 0.01]) ** 2) for k in (0, 20, 10)]
    cfg = PcmConfig(min_clique_size=2)
    pcm = IncrementalPcm("usv", "auv", cfg)
    pcm.extend(closures[:2], chains(0.0))
    assert not pcm.consistency[0, 1]
    pcm.extend(closures[2:], chains(0.03))
    assert pcm.kept_indices == (0, 1, 2)
    assert pcm.kept_indices == pcm_select(closures, chains(0.03), cfg).kept_indices
