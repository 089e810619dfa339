"""Point-to-line ICP in 2-D: Gauss-Newton with Huber weights on a scipy KD-tree of the target."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from protocol.geometry import FloatArray, transform_points_2d


@dataclass(frozen=True)
class TargetModel:
    """A target cloud ready for ICP: its KD-tree and unit line normals."""

    points: FloatArray
    tree: cKDTree
    normals: FloatArray

    @classmethod
    def build(cls, points: FloatArray, neighbours: int) -> TargetModel:
        """Normals are the least-variance direction of each point's `neighbours` nearest points."""
        pts = np.asarray(points, dtype=np.float64)
        tree = cKDTree(pts)
        k = min(neighbours, len(pts))
        _, idx = tree.query(pts, k=k)
        nb = pts[idx.reshape(len(pts), k)]
        d = nb - nb.mean(axis=1, keepdims=True)
        sxx, syy, sxy = (d[..., 0] ** 2).sum(1), (d[..., 1] ** 2).sum(1), (d[..., 0] * d[..., 1]).sum(1)
        major = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # principal axis of the 2x2 scatter; the normal is across it
        return cls(pts, tree, np.column_stack((-np.sin(major), np.cos(major))))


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
) -> IcpFit:
    """Minimise sum huber(n_j . (R p_i + t - q_j)) over nearest-neighbour pairs closer than max_distance."""
    x = np.array(pose, dtype=np.float64)
    converged = False
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        r, jac, _ = _linearise(source, x, target, max_distance)
        if len(r) < 3:
            break
        wgt = np.where(np.abs(r) <= huber_delta, 1.0, huber_delta / np.maximum(np.abs(r), 1e-12))
        h = jac.T @ (jac * wgt[:, None])
        g = jac.T @ (wgt * r)
        try:
            step = -np.linalg.solve(h + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        x += step
        if np.all(np.abs(step) < tolerance):
            converged = True
            break
    x[2] = math.atan2(math.sin(x[2]), math.cos(x[2]))
    r, jac, dist = _linearise(source, x, target, max_distance)
    n = len(r)
    var = float(r @ r / (n - 3)) if n > 3 else math.inf
    rmse = float(np.sqrt(np.mean(dist**2))) if n else math.inf
    return IcpFit((float(x[0]), float(x[1]), float(x[2])), jac.T @ jac, var, rmse, n, iterations, converged)


def _linearise(
    source: FloatArray, x: FloatArray, target: TargetModel, max_distance: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Point-to-line residuals of the paired points at pose x, their Jacobian in (x, y, theta), pair distances."""
    moved = transform_points_2d((x[0], x[1], x[2]), source)
    dist, idx = target.tree.query(moved, k=1, distance_upper_bound=max_distance)
    ok = np.isfinite(dist)
    p, q, n = moved[ok], target.points[idx[ok]], target.normals[idx[ok]]
    r = np.einsum("ij,ij->i", p - q, n)
    rx, ry = p[:, 0] - x[0], p[:, 1] - x[1]  # d(R p + t)/d theta = perp(R p)
    jac = np.column_stack((n[:, 0], n[:, 1], n[:, 1] * rx - n[:, 0] * ry))
    return r, jac, dist[ok]
