"""Register a sonar submap (source) to a LiDAR submap (target) in 2-D, with or without an initial guess.

A globally optimal correlative search (`correlative.branch_and_bound`) finds the best pose on a grid, then
point-to-line ICP refines it. The result carries an information matrix from the fit and the overlap O_s that
gates the closure.

What is known bounds the search: a compass window (`compass_window`) limits its rotations, the distance a
candidate pair's keyframes can be apart (`keyframe_distance_m`) its translations, and the LiDAR target is cropped
to what a sonar submap can reach (`crop_mask`). A target is prepared once (`prepare_target`: crop, score grids,
ICP model) and shared by every candidate against it (`TargetCache`).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from onboard_usv.correlative import (
    ScoreGrids,
    SearchWindow,
    Separation,
    branch_and_bound,
    build_problem,
    exhaustive_search,
)
from onboard_usv.icp2d import TargetModel, refine, rotate_vectors
from onboard_usv.nearest_grid import NeighbourGrid
from onboard_usv.registration_config import RegistrationConfig
from onboard_usv.submaps import Submap, voxel_downsample_2d
from protocol.errors import WaterlineError
from protocol.geometry import FloatArray, Pose2, transform_points_2d, wrap_angle


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of one registration.

    pose: (x, y, theta) mapping source points into the target frame (T_target_source).
    information: 3x3 inverse covariance of `pose` in GTSAM Pose2 tangent order and convention (local
        vx, vy, omega; T * Exp(xi)): the ICP Hessian J^T J over the inliers divided by the residual variance.
    overlap: O_s, the fraction of source points with a target point within `overlap_radius` after alignment (with
        both submaps' views, a target surface seen from the other side does not count: `TargetModel.facing`).
    rmse: RMS distance of the ICP pairs (m). n_points: ICP pairs in the final fit.
    score: global-search score in [0, 1] (mean likelihood of the search points at the grid optimum).
    ambiguity: the best score of a pose separated from the optimum (`ambiguity_separation_m` / `_deg`) over
        `score`, in [0, 1]; 0 when no separated pose reaches `ambiguity_floor` of the optimum. Near 1 another
        place or heading fits as well (repeated structure, or sliding along a straight wall).
    conditioning: smallest over largest eigenvalue of the translational block of `information`, in [0, 1]
        (near 0: the fit does not fix the position along one direction).
    target_overlap: O_t, the fraction of target points near the aligned source (within
        `target_footprint_m` of a source point) that have a source point within `overlap_radius_m`: the
        overlap seen from the target (1.0 when no target point is near the source).
    success: every gate passed (overlap, ambiguity, conditioning, target overlap), the fit is well posed and
        (with a rotation window) its rotation lies in it.
    rotation_window: the global search covered only a rotation window (compass), not the full turn.
    nodes: branch-and-bound nodes scored by the global search (0 when it did not run): a deterministic
        measure of its cost.
    timings: milliseconds of the target's preparation when `register` had to do it ("prepare_ms"), of the
        global search ("global_ms") and of the refinement ("refine_ms").
    """

    pose: Pose2
    information: FloatArray
    overlap: float
    rmse: float
    n_points: int
    score: float
    success: bool
    ambiguity: float = 0.0
    conditioning: float = 0.0
    target_overlap: float = 0.0
    rotation_window: bool = False
    nodes: int = 0
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RotationWindow:
    """Rotations of T_target_source within `half_width_rad` of `centre_rad`."""

    centre_rad: float
    half_width_rad: float

    def contains(self, theta_rad: float) -> bool:
        return abs(float(wrap_angle(theta_rad - self.centre_rad))) <= self.half_width_rad


def compass_window(auv_yaw_rad: float, usv_heading_rad: float | None, config: RegistrationConfig) -> RotationWindow | None:
    """The rotation window the two compasses give a sonar submap (source) against a LiDAR submap (target).

    The AUV's own frame is north-aligned (its EKF yaw is the VN-100's), so the source frame (AUV keyframe body)
    has yaw `auv_yaw_rad` in ENU; the target frame (USV keyframe body) has the USV's compass yaw
    `usv_heading_rad`. T_target_source then rotates by their difference, to within `heading_window_deg`.
    None (search the full turn) without a USV heading or with `heading_window_deg` None.
    """
    if usv_heading_rad is None or config.heading_window_deg is None:
        return None
    return RotationWindow(float(wrap_angle(auv_yaw_rad - usv_heading_rad)), math.radians(config.heading_window_deg))


@dataclass(frozen=True)
class PreparedTarget:
    """A LiDAR submap ready to be registered against, built once and shared by every candidate pair.

    points: the submap cropped to `target_radius_m` around its frame's origin (the USV keyframe).
    grids: the global search's likelihood grid and its max-filtered copies (None with too few points).
    model: the ICP model, the target's grid of cells for nearest neighbours and its normals (None with too few points).
    prepared_for: the configuration values the grids and model depend on (checked by `register`).
    """

    points: FloatArray
    grids: ScoreGrids | None
    model: TargetModel | None
    prepared_for: tuple[object, ...]
    prepare_ms: float

    @property
    def nbytes(self) -> int:
        """Memory held: points, score grids (grows as filtered copies are built) and the ICP model."""
        model = 0 if self.model is None else self.model.nbytes
        return self.points.nbytes + (0 if self.grids is None else self.grids.nbytes) + model


def _prepared_for(config: RegistrationConfig) -> tuple[object, ...]:
    return (
        config.cell_m,
        config.score_radius_m,
        config.translation_levels,
        config.target_radius_m,
        config.min_points,
        config.normal_neighbours,
        config.max_correspondence_distance_m,
        config.facing_line_ratio_max,
    )


def crop_mask(points: FloatArray, config: RegistrationConfig) -> NDArray[np.bool_]:
    """Which target points a sonar submap can overlap: those within `target_radius_m` of the target frame's origin.

    A candidate pair comes from range-histogram descriptors that see ranges up to `candidates.r_max_m`, so its two
    keyframes are close (within `keyframe_distance_m`); a sonar submap reaches a bounded distance from its own
    keyframe (sonar range plus the track of its window of keyframes). LiDAR returns beyond the sum cannot meet
    it, and keeping them would make every search grow with the LiDAR's range and the size of the scene.
    None keeps every point.
    """
    if config.target_radius_m is None:
        return np.ones(len(points), dtype=bool)
    out: NDArray[np.bool_] = np.hypot(points[:, 0], points[:, 1]) <= config.target_radius_m
    return out


def prepare_target(points: FloatArray | Submap, config: RegistrationConfig) -> PreparedTarget:
    """Crop a LiDAR submap (`crop_mask`) and build its score grids and ICP model (with a `Submap`'s views, its
    surfaces' sides)."""
    t0 = time.perf_counter()
    tgt = np.asarray(points.points if isinstance(points, Submap) else points, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(tgt)):
        raise WaterlineError("registration: target points must be finite")
    keep = crop_mask(tgt, config)
    views = points.views[keep] if isinstance(points, Submap) else None
    tgt = tgt[keep]
    grids = model = None
    if len(tgt) >= config.min_points:
        grids = ScoreGrids(tgt, config.cell_m, config.score_radius_m, config.translation_levels)
        model = TargetModel.build(
            tgt, config.normal_neighbours, config.max_correspondence_distance_m, views, config.facing_line_ratio_max
        )
    return PreparedTarget(tgt, grids, model, _prepared_for(config), 1e3 * (time.perf_counter() - t0))


class TargetCache:
    """The most recently used prepared targets, at most `target_cache_size`, by key (the USV keyframe index).

    A USV submap is fixed once its keyframe exists, so a key names one target for good; a loop closer whose
    submaps can change puts the version in the key. `get` returns exactly what `prepare_target` would.
    """

    def __init__(self, config: RegistrationConfig) -> None:
        self.config = config
        self._items: OrderedDict[Hashable, PreparedTarget] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._items

    @property
    def nbytes(self) -> int:
        return sum(t.nbytes for t in self._items.values())

    def get(self, key: Hashable, points: FloatArray | Submap) -> PreparedTarget:
        """The prepared target of `key`, built from `points` if it is not held (evicting the least recently used)."""
        item = self._items.get(key)
        if item is not None:
            self.hits += 1
            self._items.move_to_end(key)
            return item
        self.misses += 1
        item = self._items[key] = prepare_target(points, self.config)
        if len(self._items) > self.config.target_cache_size:
            self._items.popitem(last=False)
        return item


def search_points(source: FloatArray, config: RegistrationConfig) -> FloatArray:
    """The source points the global search scores: voxelised to its cell, then a fixed random subset."""
    pts = voxel_downsample_2d(source, config.cell_m)
    if len(pts) > config.max_global_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), config.max_global_points, replace=False)]
    return pts


def search_window(
    source: FloatArray,
    target: FloatArray,
    config: RegistrationConfig,
    initial_guess: Pose2 | None,
    rotation_window: RotationWindow | None = None,
) -> SearchWindow | None:
    """The discrete pose set of the global search over `source` (search points) against `target` (points).

    With `initial_guess`: `search_radius` / `search_angle_deg` around it (`rotation_window` is not used).
    Without: rotations over `rotation_window` (the full turn when None or wider), and source-centroid positions
    in the target's bounding box plus `search_margin`, intersected with the square of half-side
    `keyframe_distance_m` + |source centroid| around the target frame's origin: the source frame's origin (the
    AUV keyframe) lies within `keyframe_distance_m` of the target's (the USV keyframe), so its centroid lies
    within that plus its own offset from the keyframe. None when that leaves no position at all.
    """
    centroid = source.mean(axis=0)
    rel = source - centroid
    radius = float(np.sqrt((rel**2).sum(axis=1).max()))
    if config.angular_step_deg is not None:
        step = math.radians(config.angular_step_deg)
    else:
        step = min(config.cell_m / max(radius, 1e-6), math.radians(config.max_angular_step_deg))
    if initial_guess is not None:
        half = math.radians(config.search_angle_deg)
        n_half = math.ceil(half / step)
        c = transform_points_2d(initial_guess, centroid[None, :])[0]
        r = config.search_radius_m
        return SearchWindow(
            (float(c[0] - r), float(c[1] - r)),
            (float(c[0] + r), float(c[1] + r)),
            initial_guess[2] - n_half * step,
            step,
            2 * n_half + 1,
        )
    lo = target.min(axis=0) - config.search_margin_m
    hi = target.max(axis=0) + config.search_margin_m
    if config.keyframe_distance_m is not None:
        reach = config.keyframe_distance_m + float(np.hypot(*centroid))
        lo, hi = np.maximum(lo, -reach), np.minimum(hi, reach)
        if np.any(hi < lo):
            return None
    box = ((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))
    n_full = math.ceil(2.0 * math.pi / step)
    if rotation_window is None or 2 * math.ceil(rotation_window.half_width_rad / step) + 1 >= n_full:
        return SearchWindow(*box, 0.0, 2.0 * math.pi / n_full, n_full)
    n_half = math.ceil(rotation_window.half_width_rad / step)
    return SearchWindow(*box, rotation_window.centre_rad - n_half * step, step, 2 * n_half + 1)


def register(
    source: FloatArray | Submap,
    target: FloatArray | Submap | PreparedTarget,
    config: RegistrationConfig | None = None,
    initial_guess: Pose2 | None = None,
    rotation_window: RotationWindow | None = None,
    method: Literal["branch_and_bound", "exhaustive"] = "branch_and_bound",
) -> RegistrationResult:
    """Align `source` (N, 2) to `target` (M, 2 points, or a `PreparedTarget` of the same config): global search
    (no guess needed), then ICP.

    With `initial_guess` (T_target_source) the search covers only `search_radius` / `search_angle_deg` around it.
    Without, `rotation_window` (`compass_window`) limits the rotations searched, and a refined pose whose
    rotation leaves it is not a success. A `PreparedTarget` (`prepare_target`, `TargetCache`) gives exactly the
    result its points would, without rebuilding the grids. `method="exhaustive"` scores every pose of the same
    discrete set (a slow reference for benchmarks). When both are `Submap`s, ICP pairs, O_s and O_t leave out
    the target surfaces the two sensors saw from opposite sides (`TargetModel.facing`): the far face of a pylon
    is not the near face another sensor saw.
    """
    cfg = config or RegistrationConfig()
    src = np.asarray(source.points if isinstance(source, Submap) else source, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(src)):
        raise WaterlineError("registration: source points must be finite")
    timings: dict[str, float] = {}
    if isinstance(target, PreparedTarget):
        if target.prepared_for != _prepared_for(cfg):
            raise WaterlineError("registration: the target was prepared with another registration config")
        prepared = target
    else:
        prepared = prepare_target(target, cfg)
        timings["prepare_ms"] = prepared.prepare_ms
    failed = RegistrationResult(initial_guess or (0.0, 0.0, 0.0), np.zeros((3, 3)), 0.0, math.inf, 0, 0.0, False, timings=timings)
    if len(src) < cfg.min_points or prepared.grids is None or prepared.model is None:
        return failed

    t0 = time.perf_counter()
    pts = search_points(src, cfg)
    window = search_window(pts, prepared.points, cfg, initial_guess, rotation_window)
    if window is None:
        return failed
    windowed = initial_guess is None and rotation_window is not None and window.n_rot < math.ceil(2.0 * math.pi / window.step)
    problem = build_problem(pts, prepared.grids, window, cfg.rotation_rings)
    if method == "branch_and_bound":
        found = branch_and_bound(problem, cfg.batch_size, _separation(cfg, window.step))
    else:
        found = exhaustive_search(problem, _separation(cfg, window.step))
    t1 = time.perf_counter()

    model = prepared.model
    views = np.asarray(source.views, dtype=np.float64).reshape(-1, 2) if isinstance(source, Submap) else np.zeros_like(src)
    fit = refine(
        src,
        model,
        found.pose,
        cfg.icp_max_iterations,
        cfg.icp_tolerance,
        cfg.max_correspondence_distance_m,
        cfg.huber_delta_m,
        views,
    )
    aligned = transform_points_2d(fit.pose, src)
    turned = rotate_vectors(views, fit.pose[2])
    dist, idx = model.grid.query(aligned, cfg.overlap_radius_m)
    near = np.isfinite(dist)
    near[near] = model.facing(idx[near], turned[near])
    overlap = float(np.mean(near))
    target_overlap = _target_overlap(aligned, turned, model, cfg)
    information = _tangent_information(fit.pose, fit.hessian, max(fit.residual_var, cfg.min_residual_sigma_m**2))
    conditioning = _conditioning(information)
    ambiguity = found.second_score / found.score if found.score > 0.0 else 1.0
    t2 = time.perf_counter()

    well_posed = fit.n_inliers >= cfg.min_points and bool(np.all(np.isfinite(information)))
    in_window = rotation_window is None or not windowed or rotation_window.contains(fit.pose[2])
    overlap_min = cfg.overlap_min if initial_guess is None or cfg.guided_overlap_min is None else cfg.guided_overlap_min
    gates = (
        overlap >= overlap_min
        and (cfg.ambiguity_max is None or ambiguity <= cfg.ambiguity_max)
        and conditioning >= cfg.conditioning_min
        and target_overlap >= cfg.target_overlap_min
    )
    return RegistrationResult(
        pose=fit.pose,
        information=information,
        overlap=overlap,
        rmse=fit.rmse,
        n_points=fit.n_inliers,
        score=found.score,
        success=well_posed and gates and in_window,
        ambiguity=ambiguity,
        conditioning=conditioning,
        target_overlap=target_overlap,
        rotation_window=windowed,
        nodes=found.nodes,
        timings=timings | {"global_ms": 1e3 * (t1 - t0), "refine_ms": 1e3 * (t2 - t1)},
    )


def _separation(config: RegistrationConfig, step_rad: float) -> Separation | None:
    """The global search's notion of another peak, in its own cells and rotation steps (None: not searched)."""
    if config.ambiguity_floor is None:
        return None
    return Separation(
        math.ceil(config.ambiguity_separation_m / config.cell_m),
        math.ceil(math.radians(config.ambiguity_separation_deg) / step_rad),
        config.ambiguity_floor,
    )


def _target_overlap(aligned: FloatArray, views: FloatArray, target: TargetModel, config: RegistrationConfig) -> float:
    """O_t: of the target points within `target_footprint_m` of an aligned source point, those within
    `overlap_radius_m` of one that faces them (`TargetModel.facing`; `views` the aligned source points' unit vectors
    toward their sensor), 1.0 when none is near."""
    lo, hi = aligned.min(axis=0) - config.target_footprint_m, aligned.max(axis=0) + config.target_footprint_m
    rows = np.flatnonzero(np.all((target.points >= lo) & (target.points <= hi), axis=1))
    if len(rows) == 0:
        return 1.0
    dist, idx = NeighbourGrid.build(aligned, config.target_footprint_m).query(target.points[rows], config.target_footprint_m)
    seen = np.isfinite(dist)
    if not seen.any():
        return 1.0
    close = dist[seen] <= config.overlap_radius_m
    close[close] = target.facing(rows[seen][close], views[idx[seen][close]])
    return float(np.mean(close))


def _conditioning(information: FloatArray) -> float:
    """Smallest over largest eigenvalue of the translational 2x2 block (0.0 when not finite or not positive)."""
    block = information[:2, :2]
    if not np.all(np.isfinite(block)):
        return 0.0
    ev = np.linalg.eigvalsh(0.5 * (block + block.T))
    return float(ev[0] / ev[1]) if ev[1] > 0.0 and ev[0] > 0.0 else 0.0


def _tangent_information(pose: Pose2, hessian: FloatArray, residual_var: float) -> FloatArray:
    """J^T J / sigma^2 moved from the (x, y, theta) parameters to Pose2's local tangent (dt = R v, dtheta = w)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    info: FloatArray = b.T @ hessian @ b / residual_var
    return 0.5 * (info + info.T)
