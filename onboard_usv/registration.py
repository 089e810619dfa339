"""Register a sonar submap (source) to a LiDAR submap (target) in 2-D, with or without an initial guess.

A globally optimal correlative search (`correlative.branch_and_bound`) finds the best pose on a grid, then
point-to-line ICP refines it. The result carries an information matrix from the fit and the overlap O_s that
gates the closure.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from onboard_usv.correlative import SearchWindow, branch_and_bound, build_problem, exhaustive_search
from onboard_usv.icp2d import TargetModel, refine
from onboard_usv.registration_config import RegistrationConfig
from onboard_usv.submaps import voxel_downsample_2d
from protocol.errors import WaterlineError
from protocol.geometry import transform_points_2d

FloatArray = NDArray[np.float64]
Pose2 = tuple[float, float, float]


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of one registration.

    pose: (x, y, theta) mapping source points into the target frame (T_target_source).
    information: 3x3 inverse covariance of `pose` in GTSAM Pose2 tangent order and convention (local
        vx, vy, omega; T * Exp(xi)): the ICP Hessian J^T J over the inliers divided by the residual variance.
    overlap: O_s, the fraction of source points with a target point within `overlap_radius` after alignment.
    rmse: RMS distance of the ICP pairs (m). n_points: ICP pairs in the final fit.
    score: global-search score in [0, 1] (mean likelihood of the search points at the grid optimum).
    success: the overlap gate passed and the fit is well posed.
    timings: milliseconds of the global search ("global_ms") and of the refinement ("refine_ms").
    """

    pose: Pose2
    information: FloatArray
    overlap: float
    rmse: float
    n_points: int
    score: float
    success: bool
    timings: dict[str, float] = field(default_factory=dict)


def search_points(source: FloatArray, config: RegistrationConfig) -> FloatArray:
    """The source points the global search scores: voxelised to its cell, then a fixed random subset."""
    pts = voxel_downsample_2d(source, config.cell)
    if len(pts) > config.max_global_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), config.max_global_points, replace=False)]
    return pts


def search_window(
    source: FloatArray, target: FloatArray, config: RegistrationConfig, initial_guess: Pose2 | None
) -> SearchWindow:
    """The discrete pose set: no guess, the target's box plus a margin and a full turn; else a window around it."""
    rel = source - source.mean(axis=0)
    radius = float(np.sqrt((rel**2).sum(axis=1).max()))
    if config.angular_step_deg is not None:
        step = math.radians(config.angular_step_deg)
    else:
        step = min(config.cell / max(radius, 1e-6), math.radians(config.max_angular_step_deg))
    if initial_guess is None:
        n_rot = math.ceil(2.0 * math.pi / step)
        lo = target.min(axis=0) - config.search_margin
        hi = target.max(axis=0) + config.search_margin
        return SearchWindow((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])), 0.0, 2.0 * math.pi / n_rot, n_rot)
    half = math.radians(config.search_angle_deg)
    n_half = math.ceil(half / step)
    c = transform_points_2d(initial_guess, source.mean(axis=0)[None, :])[0]
    r = config.search_radius
    return SearchWindow(
        (float(c[0] - r), float(c[1] - r)), (float(c[0] + r), float(c[1] + r)), initial_guess[2] - n_half * step, step, 2 * n_half + 1
    )


def register(
    source: FloatArray,
    target: FloatArray,
    config: RegistrationConfig | None = None,
    initial_guess: Pose2 | None = None,
    method: Literal["branch_and_bound", "exhaustive"] = "branch_and_bound",
) -> RegistrationResult:
    """Align `source` (N, 2) to `target` (M, 2): global search (no guess needed), then ICP.

    With `initial_guess` (T_target_source) the search covers only `search_radius` / `search_angle_deg` around it.
    `method="exhaustive"` scores every pose of the same discrete set (a slow reference for benchmarks).
    """
    cfg = config or RegistrationConfig()
    src = np.asarray(source, dtype=np.float64).reshape(-1, 2)
    tgt = np.asarray(target, dtype=np.float64).reshape(-1, 2)
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(tgt))):
        raise WaterlineError("registration: source and target points must be finite")
    if len(src) < cfg.min_points or len(tgt) < cfg.min_points:
        return RegistrationResult(initial_guess or (0.0, 0.0, 0.0), np.zeros((3, 3)), 0.0, math.inf, 0, 0.0, False)

    t0 = time.perf_counter()
    pts = search_points(src, cfg)
    window = search_window(pts, tgt, cfg, initial_guess)
    problem = build_problem(pts, tgt, window, cfg.cell, cfg.score_radius, cfg.translation_levels, cfg.rotation_rings)
    found = branch_and_bound(problem, cfg.batch_size) if method == "branch_and_bound" else exhaustive_search(problem)
    t1 = time.perf_counter()

    model = TargetModel.build(tgt, cfg.normal_neighbours)
    fit = refine(src, model, found.pose, cfg.icp_max_iterations, cfg.icp_tolerance, cfg.max_correspondence_distance, cfg.huber_delta)
    dist, _ = model.tree.query(transform_points_2d(fit.pose, src), k=1, distance_upper_bound=cfg.overlap_radius)
    overlap = float(np.mean(np.isfinite(dist)))
    information = _tangent_information(fit.pose, fit.hessian, max(fit.residual_var, cfg.min_residual_sigma**2))
    t2 = time.perf_counter()

    well_posed = fit.n_inliers >= cfg.min_points and bool(np.all(np.isfinite(information)))
    return RegistrationResult(
        pose=fit.pose,
        information=information,
        overlap=overlap,
        rmse=fit.rmse,
        n_points=fit.n_inliers,
        score=found.score,
        success=well_posed and overlap >= cfg.overlap_min,
        timings={"global_ms": 1e3 * (t1 - t0), "refine_ms": 1e3 * (t2 - t1)},
    )


def _tangent_information(pose: Pose2, hessian: FloatArray, residual_var: float) -> FloatArray:
    """J^T J / sigma^2 moved from the (x, y, theta) parameters to Pose2's local tangent (dt = R v, dtheta = w)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    info = b.T @ hessian @ b / residual_var
    return 0.5 * (info + info.T)

