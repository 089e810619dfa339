"""Tunable parameters of inter-robot loop closure on the USV: candidates, submaps, registration."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class CandidateConfig(BaseModel):
    """Range-histogram descriptors and the KD-tree that proposes (AUV keyframe, USV keyframe) pairs."""

    model_config = ConfigDict(extra="forbid")

    n_bins: int = Field(16, ge=1, description="Range-histogram bins (lineage: 16).")
    r_max: float = Field(40.0, gt=0.0, description="Ranges are clipped to this many metres (lineage: 40 m).")
    k: int = Field(5, ge=1, description="USV keyframes proposed per AUV keyframe (lineage: 5).")
    max_distance: float | None = Field(
        None, gt=0.0, description="Reject candidates whose descriptor distance exceeds this (None: keep all k)."
    )
    min_sonar_points: int = Field(
        300, ge=1,
        description="AUV submaps with fewer voxels are not matched: small sonar submaps fit almost anywhere in a "
        "harbour (measured on simulated missions: below ~300 voxels of 0.25 m most gated registrations were wrong).",
    )
    merged_radius: float = Field(
        30.0, gt=0.0,
        description="Once an AUV is merged, USV keyframes whose estimate lies within this many metres of the AUV "
        "keyframe's estimate are proposed too (nearest first, up to k).",
    )


class SubmapConfig(BaseModel):
    """Windows of keyframes stacked into the sonar and LiDAR submaps, and their common voxel size."""

    model_config = ConfigDict(extra="forbid")

    sonar_window: int = Field(30, ge=0, description="w_s: AUV keyframes i-w_s..i form the sonar submap (paper: 30-50).")
    lidar_window: int = Field(3, ge=0, description="w_L: USV keyframes j-w_L..j form the LiDAR submap (lineage: 3).")
    cell: float = Field(0.25, gt=0.0, description="Voxel size in metres shared by both submaps (lineage: 0.25 m).")
    sonar_cache: int = Field(
        512, ge=1, description="AUV submaps kept in memory for re-matching; older ones are rebuilt from their keyframes "
        "when a candidate needs them (the same result, ~1 ms). Bounds memory on long missions.",
    )


class RegistrationConfig(BaseModel):
    """Globally optimal 2-D correlative search (branch and bound) followed by point-to-line ICP."""

    model_config = ConfigDict(extra="forbid")

    cell: float = Field(0.5, gt=0.0, description="Grid cell and translation step of the global search, metres.")
    score_radius: float = Field(
        1.0, gt=0.0, description="Likelihood kernel radius: a source point scores 1-(d/r)^2 at distance d < r from the target."
    )
    angular_step_deg: float | None = Field(
        None, gt=0.0, description="Rotation step of the global search; None: cell / (source radius), so no point moves more than one cell."
    )
    max_angular_step_deg: float = Field(2.0, gt=0.0, description="Upper limit of the automatic rotation step.")
    search_margin: float = Field(
        10.0, ge=0.0, description="With no guess, the source centroid may lie this far outside the target's bounding box (m)."
    )
    search_radius: float = Field(5.0, gt=0.0, description="With an initial guess: translation half-window around it (m).")
    search_angle_deg: float = Field(15.0, gt=0.0, description="With an initial guess: rotation half-window around it (degrees).")
    max_global_points: int = Field(
        300, ge=10, description="Source points used by the global search (after voxelising to `cell`; a fixed random subset beyond)."
    )
    translation_levels: int = Field(4, ge=0, description="Coarsest translation block is 2^levels cells wide.")
    rotation_rings: int = Field(4, ge=1, description="Radius rings of source points, each bounded with its own rotation dilation.")
    batch_size: int = Field(512, ge=1, description="Branch-and-bound nodes expanded per vectorised step.")
    icp_max_iterations: int = Field(30, ge=1, description="ICP (point-to-line, Gauss-Newton) iteration cap.")
    icp_tolerance: float = Field(1e-4, gt=0.0, description="ICP stops when the update is below this (m and rad).")
    max_correspondence_distance: float = Field(1.0, gt=0.0, description="ICP ignores pairs farther apart than this (m).")
    huber_delta: float = Field(0.1, gt=0.0, description="Huber threshold on point-to-line residuals (m).")
    normal_neighbours: int = Field(8, ge=3, description="Target neighbours used to estimate line normals.")
    min_residual_sigma: float = Field(
        0.05, gt=0.0, description="Floor on the residual standard deviation that scales the information matrix (m)."
    )
    overlap_radius: float = Field(1.0, gt=0.0, description="O_s counts source points with a target neighbour this close (m).")
    overlap_min: float = Field(
        0.95, ge=0.0, le=1.0,
        description="O_min: registrations with O_s below this fail. Lineage: 0.55; on simulated harbour missions wrong "
        "matches (repeated piers) reached O_s 0.94 while correct ones have O_s ~1, so waterline gates at 0.95.",
    )
    min_points: int = Field(10, ge=3, description="Fewer source or target points than this: no registration.")
