import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_usv.submaps import build_submap, voxel_downsample_2d, window_anchor
from protocol.errors import WaterlineError
from protocol.geometry import se2_between, se2_compose, se2_inverse, transform_points_2d


def test_voxel_centroids():
    pts = np.array([[0.1, 0.1], [0.3, 0.2], [1.2, 0.1], [-0.1, -0.1]])
    out = voxel_downsample_2d(pts, 0.5)
    got = sorted(map(tuple, np.round(out, 9)))
    assert got == sorted([(0.2, 0.15), (1.2, 0.1), (-0.1, -0.1)])


def test_voxel_empty_and_bad_cell():
    assert voxel_downsample_2d(np.empty((0, 2)), 0.25).shape == (0, 2)
    with pytest.raises(WaterlineError):
        voxel_downsample_2d(np.ones((3, 2)), 0.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 500), cell=st.floats(0.05, 3.0))
def test_voxel_is_the_centroid_of_every_occupied_cell(seed, n, cell):
    pts = np.random.default_rng(seed).normal(0, 5, (n, 2))
    groups: dict[tuple[int, int], list[np.ndarray]] = {}
    for p, c in zip(pts, np.floor(pts / cell).astype(int)):
        groups.setdefault((int(c[0]), int(c[1])), []).append(p)
    want = np.array(sorted(tuple(np.mean(g, axis=0)) for g in groups.values()))
    got = np.array(sorted(map(tuple, voxel_downsample_2d(pts, cell))))
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_submap_expresses_the_window_in_the_last_keyframe_frame():
    rng = np.random.default_rng(3)
    world = rng.uniform(-30, 30, (600, 2))
    poses = [(2.0 * k, 0.5 * k, 0.2 * k) for k in range(6)]
    # each keyframe sees a slice of the world in its own frame
    clouds = [transform_points_2d(se2_inverse(p), world[100 * k : 100 * (k + 1)]) for k, p in enumerate(poses)]
    sub = build_submap(poses, clouds, i=4, window=2, cell=1e-3)
    want = transform_points_2d(se2_inverse(poses[4]), world[200:500])
    np.testing.assert_allclose(np.sort(sub.points, axis=0), np.sort(want, axis=0), atol=1e-9)
    # each point's view: toward the keyframe (2, 3 or 4) that saw it, in keyframe 4's frame
    for k in (2, 3, 4):
        mine = transform_points_2d(se2_inverse(poses[4]), world[100 * k : 100 * (k + 1)])
        origin = transform_points_2d(se2_inverse(poses[4]), np.array([poses[k][:2]]))[0]
        rows = [int(np.argmin(np.hypot(*(sub.points - p).T))) for p in mine]
        want_views = (origin - mine) / np.hypot(*(origin - mine).T)[:, None]
        np.testing.assert_allclose(sub.views[rows], want_views, atol=1e-9)
    # the window is clipped at the first keyframe
    assert len(build_submap(poses, clouds, i=1, window=5, cell=1e-3).points) == 200


def test_submap_voxelises_and_checks_its_arguments():
    poses = [(0.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2)]
    clouds = [np.zeros((5, 2)), np.zeros((5, 2))]
    assert len(build_submap(poses, clouds, 1, 1, 0.25).points) == 2
    with pytest.raises(WaterlineError):
        build_submap(poses, clouds, 2, 1, 0.25)
    with pytest.raises(WaterlineError):
        build_submap(poses, clouds[:1], 0, 1, 0.25)


def test_a_window_anchors_its_closures_at_its_last_or_middle_keyframe():
    poses = [(1.5 * k, 0.2 * k * k, 0.1 * k) for k in range(31)]
    assert window_anchor(poses, "last") == (30, (0.0, 0.0, 0.0))
    k, offset = window_anchor(poses, "middle")
    assert k == 15
    # the offset carries the middle keyframe onto the submap's frame (the last keyframe's)
    np.testing.assert_allclose(se2_compose(poses[15], offset), poses[30], atol=1e-12)
    np.testing.assert_allclose(offset, se2_between(poses[15], poses[30]), atol=1e-12)
    assert window_anchor(poses[:2], "middle")[0] == 0 and window_anchor(poses[:1], "middle") == (0, (0.0, 0.0, 0.0))
    with pytest.raises(WaterlineError):
        window_anchor([], "middle")
