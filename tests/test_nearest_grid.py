"""The grid of cells answers nearest-neighbour queries as a KD-tree does; ICP's compiled normal equations are the
numpy ones, and ICP recovers a known offset."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from onboard_usv.icp2d import TargetModel, _linearise, _normal_equations, refine
from onboard_usv.nearest_grid import MAX_CELLS, NeighbourGrid
from onboard_usv.submaps import unit_rows
from protocol.geometry import transform_points_2d


def _structure(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points along a few walls and a piling row, with noise: what a LiDAR slice looks like."""
    t = rng.uniform(0.0, 1.0, n)
    walls = [((-30.0, -10.0), (25.0, -12.0)), ((25.0, -12.0), (28.0, 30.0)), ((-5.0, 8.0), (10.0, 9.0))]
    pts = []
    for k, (a, b) in enumerate(walls):
        sel = t[k::3]
        pts.append(np.outer(1.0 - sel, a) + np.outer(sel, b))
    pts.append(np.column_stack((np.repeat(np.arange(-20.0, 0.0, 4.0), 6), np.tile(np.linspace(0.0, 0.6, 6), 5))))
    return np.vstack(pts) + rng.normal(0.0, 0.05, (sum(len(p) for p in pts), 2))


@pytest.mark.parametrize(("cell_m", "radius_m"), [(1.0, 1.0), (1.0, 0.4), (0.5, 1.3), (3.0, 3.0)])
def test_the_grid_finds_the_kd_trees_neighbour_and_distance_within_the_radius(cell_m: float, radius_m: float) -> None:
    rng = np.random.default_rng(4)
    cloud = _structure(rng, 1500)
    queries = np.vstack((cloud[:300] + rng.normal(0.0, 0.6, (300, 2)), rng.uniform(-80.0, 80.0, (500, 2))))
    dist, idx = NeighbourGrid.build(cloud, cell_m).query(queries, radius_m)
    ref_dist, ref_idx = cKDTree(cloud).query(queries, k=1, distance_upper_bound=radius_m)
    assert np.array_equal(np.isfinite(dist), np.isfinite(ref_dist))
    assert 0 < np.isfinite(dist).sum() < len(queries)  # both kinds of answer are tested
    assert np.array_equal(idx, ref_idx)
    assert np.array_equal(dist, ref_dist)


def test_a_point_at_exactly_the_radius_is_not_a_neighbour_and_far_or_empty_queries_find_none() -> None:
    grid = NeighbourGrid.build(np.array([[0.0, 0.0], [5.0, 5.0]]), 1.0)
    dist, idx = grid.query(np.array([[1.0, 0.0], [0.5, 0.0], [1e300, -1e300], [5.0, 5.0]]), 1.0)
    assert np.isinf(dist[0]) and idx[0] == 2
    assert dist[1] == 0.5 and idx[1] == 0
    assert np.isinf(dist[2]) and idx[2] == 2
    assert dist[3] == 0.0 and idx[3] == 1
    empty_dist, empty_idx = NeighbourGrid.build(np.zeros((0, 2)), 1.0).query(np.array([[0.0, 0.0]]), 1.0)
    assert np.isinf(empty_dist[0]) and empty_idx[0] == 0


def test_a_sparse_cloud_over_a_huge_extent_gets_larger_cells_and_the_same_answers() -> None:
    cloud = np.array([[0.0, 0.0], [1e5, 1e5], [1e5 + 0.3, 1e5]])
    grid = NeighbourGrid.build(cloud, 0.5)
    assert grid.shape[0] * grid.shape[1] <= MAX_CELLS and grid.cell_m > 0.5
    dist, idx = grid.query(np.array([[1e5 + 0.2, 1e5 + 0.1], [0.3, 0.0]]), 0.5)
    assert idx.tolist() == [2, 0]
    assert dist == pytest.approx([math.hypot(0.1, 0.1), 0.3])


@pytest.mark.parametrize("sided", [False, True])
def test_icps_compiled_normal_equations_are_the_numpy_ones(sided: bool) -> None:
    rng = np.random.default_rng(7)
    cloud = _structure(rng, 1200)
    target_views = unit_rows(rng.normal(0.0, 1.0, cloud.shape)) if sided else None
    target = TargetModel.build(cloud, 8, 1.0, target_views, 0.1)
    source = target.points[rng.choice(len(target.points), 400, replace=False)] + rng.normal(0.0, 0.3, (400, 2))
    angle = rng.uniform(0.0, 2.0 * math.pi, len(source))
    views = np.column_stack((np.cos(angle), np.sin(angle))) if sided else np.zeros_like(source)
    x = np.array([0.3, -0.2, 0.02])
    r, jac, _ = _linearise(source, views, x, target, 1.0)
    wgt = np.where(np.abs(r) <= 0.1, 1.0, 0.1 / np.abs(r))
    h, grad, n = _normal_equations(source, views, *x, target.grid.cells, target.normals, target.sides, 1.0, 0.1)
    unsided = _linearise(source, np.zeros_like(source), x, target, 1.0)[0]
    # with sides, the pairs whose sensors stood on opposite sides of a surface are left out, by both
    assert n == len(r) > 100 and (len(r) < 0.8 * len(unsided) if sided else len(r) == len(unsided))
    np.testing.assert_allclose(h, jac.T @ (jac * wgt[:, None]), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(grad, jac.T @ (wgt * r), rtol=1e-10, atol=1e-9)


def test_icp_recovers_a_known_offset_of_the_structure() -> None:
    rng = np.random.default_rng(11)
    cloud = _structure(rng, 2000)
    target = TargetModel.build(cloud, 8, 1.0)
    truth = (0.6, -0.4, math.radians(2.0))  # source -> target
    source = transform_points_2d((0.0, 0.0, -truth[2]), cloud[::3] - np.array(truth[:2]))
    source += rng.normal(0.0, 0.03, source.shape)
    fit = refine(source, target, (0.0, 0.0, 0.0), 30, 1e-4, 1.0, 0.1)
    assert fit.converged
    assert fit.pose[:2] == pytest.approx(truth[:2], abs=0.03)
    assert fit.pose[2] == pytest.approx(truth[2], abs=math.radians(0.2))
    assert fit.n_inliers > 0.9 * len(source)


@pytest.mark.parametrize("cell_m", [1.0, 0.25, 6.0])
def test_each_points_own_neighbours_are_the_kd_trees(cell_m: float) -> None:
    rng = np.random.default_rng(9)
    cloud = np.vstack((_structure(rng, 800), [[150.0, -90.0], [151.0, -90.5]]))  # and two far from everything
    for k in (1, 8, 20):
        ref = cKDTree(cloud).query(cloud, k=k)[1].reshape(len(cloud), k)
        assert np.array_equal(NeighbourGrid.build(cloud, cell_m).own_neighbours(k), ref)
    with pytest.raises(ValueError):
        NeighbourGrid.build(cloud[:3], 1.0).own_neighbours(4)
