import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_usv.descriptors import CandidateIndex, range_histogram
from onboard_usv.registration_config import CandidateConfig
from protocol.errors import WaterlineError

C = CandidateConfig()


def _cloud(rng: np.random.Generator, n: int = 400) -> np.ndarray:
    return rng.uniform(-35.0, 35.0, (n, 2))


def test_histogram_is_normalised_by_its_largest_bin():
    pts = np.array([[1.0, 0.0], [0.0, 1.5], [3.0, 0.0], [100.0, 0.0]])
    h = range_histogram(pts, n_bins=4, r_max=40.0)
    assert h.shape == (4,)
    assert h.max() == 1.0
    np.testing.assert_allclose(h, [1.0, 0.0, 0.0, 1 / 3])  # 100 m is clipped into the last bin


def test_empty_cloud_gives_zeros():
    np.testing.assert_array_equal(range_histogram(np.empty((0, 2)), C.n_bins, C.r_max_m), np.zeros(16))


def test_identical_clouds_have_distance_zero():
    cloud = _cloud(np.random.default_rng(1))
    index = CandidateIndex(C.n_bins)
    index.add(7, range_histogram(cloud, C.n_bins, C.r_max_m))
    assert index.query(range_histogram(cloud.copy(), C.n_bins, C.r_max_m), k=1) == [(7, 0.0)]


def test_kd_tree_finds_the_right_keyframe_among_distractors():
    rng = np.random.default_rng(2)
    index = CandidateIndex(C.n_bins)
    clouds = {}
    for kf in range(200):
        radius = rng.uniform(5.0, 40.0)
        a = rng.uniform(0, 2 * np.pi, 300)
        r = radius * np.sqrt(rng.random(300))
        clouds[kf] = np.column_stack((r * np.cos(a), r * np.sin(a)))
        index.add(kf, range_histogram(clouds[kf], C.n_bins, C.r_max_m))
    # the same place seen again: the cloud rotated, with noise and a few points missing
    c, s = np.cos(1.0), np.sin(1.0)
    seen = clouds[123][20:] @ np.array([[c, -s], [s, c]]).T + rng.normal(0, 0.05, (280, 2))
    hits = index.query(range_histogram(seen, C.n_bins, C.r_max_m), k=5)
    assert len(hits) == 5
    assert hits[0][0] == 123
    assert [d for _, d in hits] == sorted(d for _, d in hits)
    assert index.query(range_histogram(seen, C.n_bins, C.r_max_m), k=5, max_distance=hits[0][1] * 1.0001) == hits[:1]


def test_rejects_wrong_descriptor_length():
    with pytest.raises(WaterlineError):
        CandidateIndex(C.n_bins).add(0, np.zeros(8))


def test_query_on_empty_index():
    assert CandidateIndex(C.n_bins).query(np.zeros(16)) == []


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 150), k=st.integers(1, 8), seed=st.integers(0, 10_000))
def test_query_matches_brute_force_across_rebuilds(n, k, seed):
    rng = np.random.default_rng(seed)
    descriptors = rng.random((n, 16))
    index = CandidateIndex(C.n_bins)
    queries = rng.random((3, 16))
    for i, d in enumerate(descriptors):
        index.add(1000 + i, d)
        if i % 37 == 0:  # interleave queries with inserts so tree and pending buffer both take part
            index.query(queries[0], k=k)
    for q in queries:
        dist = np.linalg.norm(descriptors - q, axis=1)
        want = np.sort(dist)[:k]
        got = index.query(q, k=k)
        np.testing.assert_allclose([d for _, d in got], want)
        for kf, d in got:
            assert dist[kf - 1000] == pytest.approx(d)
