"""Point-to-line ICP in 2-D: Gauss-Newton with Huber weights, pairs from the target's grid of cells
(onboard_usv.nearest_grid: each source point's nearest target point within the correspondence distance)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from onboard_usv.nearest_grid import Cells, NeighbourGrid, nearest_one
from protocol.geometry import FloatArray, transform_points_2d


@dataclass(frozen=True)
class TargetModel:
    """A target cloud ready for ICP: its grid of cells for nearest-neighbour queries, unit line normals, and
    ``sides``: the unit normal turned toward the side its sensor saw the surface from where the point lies on a
    surface whose side is known, (0, 0) elsewhere (a corner, a piling, no views)."""

    points: FloatArray
    grid: NeighbourGrid
    normals: FloatArray
    sides: FloatArray

    @classmethod
    def build(
        cls,
        points: FloatArray,
        neighbours: int,
        cell_m: float,
        views: FloatArray | None = None,
        line_ratio_max: float | None = None,
    ) -> TargetModel:
        """Normals are the least-variance direction of each point's `neighbours` nearest points; the grid's cells
        are `cell_m` wide (about the radius ICP and the overlap query with). With the points' `views` (N, 2; unit
        vectors toward their sensor, `Submap.views`) and `line_ratio_max`, a point whose neighbours lie within two
        cells and scatter at most that fraction as much across as along (a straight stretch of surface, not a row
        of pilings) gets its side."""
        pts = np.asarray(points, dtype=np.float64)
        k = min(neighbours, len(pts))
        grid = NeighbourGrid.build(pts, cell_m)
        nb = pts[grid.own_neighbours(k)]
        d = nb - nb.mean(axis=1, keepdims=True)
        sxx, syy, sxy = (d[..., 0] ** 2).sum(1), (d[..., 1] ** 2).sum(1), (d[..., 0] * d[..., 1]).sum(1)
        major = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # principal axis of the 2x2 scatter; the normal is across it
        normals = np.column_stack((-np.sin(major), np.cos(major)))
        sides = np.zeros_like(normals)
        if views is not None and line_ratio_max is not None:
            half, spread = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
            compact = np.hypot(*(nb - pts[:, None, :]).transpose(2, 0, 1)).max(axis=1) <= 2.0 * cell_m
            surface = compact & ((half - spread) <= line_ratio_max * (half + spread))
            toward = np.einsum("ij,ij->i", normals, np.asarray(views, dtype=np.float64).reshape(-1, 2))
            sides = normals * (np.sign(toward) * surface)[:, None]
        return cls(pts, grid, normals, sides)

    @property
    def nbytes(self) -> int:
        return self.grid.nbytes + self.normals.nbytes + self.sides.nbytes

    def facing(self, idx: NDArray[np.intp], views: FloatArray) -> NDArray[np.bool_]:
        """Whether target points `idx` could be the surfaces source points seen along `views` (unit vectors toward
        their sensor, in the target frame) are: the two sensors saw them from the same side, or a side is not
        known."""
        out: NDArray[np.bool_] = np.einsum("ij,ij->i", self.sides[idx], views) >= 0.0
        return out


def rotate_vectors(views: FloatArray, theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.column_stack((c * views[:, 0] - s * views[:, 1], s * views[:, 0] + c * views[:, 1]))


@dataclass(frozen=True)
class IcpFit:
    """Refined source-to-target pose, the Gauss-Newton Hessian J^T J of the inliers (global (x, y, theta)
    perturbation), inlier statistics and whether the update converged."""

    pose: tuple[float, float, float]
    hessian: FloatArray
    residual_var: float
    rmse: float
    n_inliers: int
    iterations: int
    converged: bool


def refine(
    source: FloatArray,
    target: TargetModel,
    pose: tuple[float, float, float],
    max_iterations: int,
    tolerance: float,
    max_distance: float,
    huber_delta: float,
    views: FloatArray | None = None,
) -> IcpFit:
    """Minimise sum huber(n_j . (R p_i + t - q_j)) over nearest-neighbour pairs closer than max_distance; with
    `views` (each source point's unit vector toward its sensor, `Submap.views`), only over pairs the target's
    sides allow (`TargetModel.facing`)."""
    x = np.array(pose, dtype=np.float64)
    converged = False
    iterations = 0
    src = np.ascontiguousarray(source, dtype=np.float64)
    vw = np.zeros_like(src) if views is None else np.ascontiguousarray(views, dtype=np.float64)
    cells = target.grid.cells
    for _ in range(max_iterations):
        iterations += 1
        h, g, n = _normal_equations(src, vw, x[0], x[1], x[2], cells, target.normals, target.sides, max_distance, huber_delta)
        if n < 3:
            break
        try:
            step = -np.linalg.solve(h + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        x += step
        if np.all(np.abs(step) < tolerance):
            converged = True
            break
    x[2] = math.atan2(math.sin(x[2]), math.cos(x[2]))
    r, jac, dist = _linearise(src, vw, x, target, max_distance)
    n = len(r)
    var = float(r @ r / (n - 3)) if n > 3 else math.inf
    rmse = float(np.sqrt(np.mean(dist**2))) if n else math.inf
    return IcpFit((float(x[0]), float(x[1]), float(x[2])), jac.T @ jac, var, rmse, n, iterations, converged)


@numba.njit(cache=True)
def _normal_equations(
    src: FloatArray,
    views: FloatArray,
    x: float,
    y: float,
    theta: float,
    cells: Cells,
    normals: FloatArray,
    sides: FloatArray,
    max_distance: float,
    huber_delta: float,
) -> tuple[FloatArray, FloatArray, int]:
    """One Gauss-Newton step's J^T W J and J^T W r over the pairs at pose (x, y, theta) (Huber weights W), and the
    number of pairs: what `_linearise` gives, summed point by point."""
    xy, order = cells[0], cells[1]
    c, s = math.cos(theta), math.sin(theta)
    reach = int(math.ceil(max_distance / cells[5]))
    h = np.zeros((3, 3))
    g = np.zeros(3)
    n = 0
    for i in range(len(src)):
        px = src[i, 0] * c - src[i, 1] * s + x
        py = src[i, 0] * s + src[i, 1] * c + y
        k, _ = nearest_one(px, py, cells, reach, max_distance * max_distance)
        if k < 0:
            continue
        j = order[k]
        vx, vy = views[i, 0] * c - views[i, 1] * s, views[i, 0] * s + views[i, 1] * c
        if sides[j, 0] * vx + sides[j, 1] * vy < 0.0:
            continue  # the sensors saw this surface from opposite sides: not the same one
        n += 1
        a, b = normals[j, 0], normals[j, 1]
        r = (px - xy[k, 0]) * a + (py - xy[k, 1]) * b
        jac = (a, b, b * (px - x) - a * (py - y))
        w = 1.0 if abs(r) <= huber_delta else huber_delta / max(abs(r), 1e-12)
        for u in range(3):
            g[u] += w * jac[u] * r
            for v in range(3):
                h[u, v] += w * jac[u] * jac[v]
    return h, g, n


def _linearise(
    source: FloatArray, views: FloatArray, x: FloatArray, target: TargetModel, max_distance: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Point-to-line residuals of the paired points at pose x, their Jacobian in (x, y, theta), pair distances."""
    moved = transform_points_2d((x[0], x[1], x[2]), source)
    dist, idx = target.grid.query(moved, max_distance)
    ok = np.isfinite(dist)
    ok[ok] = target.facing(idx[ok], rotate_vectors(views[ok], float(x[2])))
    p, q, n = moved[ok], target.points[idx[ok]], target.normals[idx[ok]]
    r = np.einsum("ij,ij->i", p - q, n)
    rx, ry = p[:, 0] - x[0], p[:, 1] - x[1]  # d(R p + t)/d theta = perp(R p)
    jac = np.column_stack((n[:, 0], n[:, 1], n[:, 1] * rx - n[:, 0] * ry))
    return r, jac, dist[ok]
