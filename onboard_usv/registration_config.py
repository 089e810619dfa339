"""Tunable parameters of inter-robot loop closure on the USV: candidates, submaps, registration."""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import ConfigDict, Field

from protocol.config import RenamedKeys


class CandidateConfig(RenamedKeys):
    """Range-histogram descriptors and the KD-tree that proposes (AUV keyframe, USV keyframe) pairs."""

    model_config = ConfigDict(extra="forbid")
    RENAMED: ClassVar[dict[str, str]] = {"r_max": "r_max_m", "merged_radius": "merged_radius_m"}

    n_bins: int = Field(16, ge=1, description="Range-histogram bins (lineage: 16).")
    r_max_m: float = Field(40.0, gt=0.0, description="Ranges are clipped to this many metres (lineage: 40 m).")
    k: int = Field(5, ge=1, description="USV keyframes proposed per AUV keyframe (lineage: 5).")
    max_distance: float | None = Field(
        None, gt=0.0, description="Reject candidates whose descriptor distance exceeds this (None: keep all k)."
    )
    min_sonar_points: int = Field(
        300,
        ge=1,
        description="AUV submaps with fewer voxels are not matched: small sonar submaps fit almost anywhere in a "
        "harbour (measured on simulated missions: below ~300 voxels of 0.25 m most gated registrations were wrong).",
    )
    merged_radius_m: float = Field(
        30.0,
        gt=0.0,
        description="Once an AUV is merged, USV keyframes whose estimate lies within this many metres of the AUV "
        "keyframe's estimate are proposed too (nearest first, up to k).",
    )


class SubmapConfig(RenamedKeys):
    """Windows of keyframes stacked into the sonar and LiDAR submaps, and their common voxel size."""

    model_config = ConfigDict(extra="forbid")
    RENAMED: ClassVar[dict[str, str]] = {"cell": "cell_m"}

    sonar_window: int = Field(30, ge=0, description="w_s: AUV keyframes i-w_s..i form the sonar submap (paper: 30-50).")
    lidar_window: int = Field(
        3,
        ge=0,
        description="w_L: USV keyframes j-w_L..j form the LiDAR submap (lineage: 3; kept after replays of the train "
        "missions with 2, 3, 5 and 8, README 'Which parameters were chosen on what').",
    )
    cell_m: float = Field(0.25, gt=0.0, description="Voxel size in metres shared by both submaps (lineage: 0.25 m).")
    sonar_elevation: Literal["centre", "leading_edge"] = Field(
        "centre",
        description="Where an AUV's contacts land in its body frame (the sonar loses their elevation, "
        "onboard_usv.sonar): 'centre', each at its own range on the fan's axis, or 'leading_edge', every contact of a "
        "run along a beam at the run's first range on the ray nearest the horizontal, in the level frame (where a "
        "vertical surface stands; tried and not adopted, README 'Where the sonar's contacts land').",
    )
    sonar_vertical_aperture_deg: float = Field(
        20.0,
        gt=0.0,
        le=180.0,
        description="The sonar's vertical fan (deg) 'leading_edge' finds the ray nearest the horizontal in: the Oculus "
        "M750d's 20 deg at 750 kHz (12 deg at 1.2 MHz).",
    )
    sonar_echo_gap_m: float = Field(
        0.12,
        ge=0.0,
        le=5.0,
        description="'leading_edge': contacts of one beam at most this far apart in range (m) belong to one run "
        "(speckle breaks an echo into pieces).",
    )
    closure_anchor: Literal["last", "middle"] = Field(
        "last",
        description="The keyframe a closure attaches to: the submap's last (the keyframe it is built at, as in the "
        "paper), or the middle of its window, the registration's pose carried there by the window's own odometry. The "
        "registration aligns the whole window, so the odometry's drift within it sits on both sides of the middle, "
        "while the last keyframe takes the whole window's drift.",
    )
    sonar_cache: int = Field(
        512,
        ge=1,
        description="AUV submaps kept in memory for re-matching; older ones are rebuilt from their keyframes "
        "when a candidate needs them (the same result, ~1 ms). Bounds memory on long missions.",
    )


class RegistrationConfig(RenamedKeys):
    """Globally optimal 2-D correlative search (branch and bound) followed by point-to-line ICP."""

    model_config = ConfigDict(extra="forbid")
    RENAMED: ClassVar[dict[str, str]] = {
        "cell": "cell_m",
        "score_radius": "score_radius_m",
        "search_margin": "search_margin_m",
        "search_radius": "search_radius_m",
        "max_correspondence_distance": "max_correspondence_distance_m",
        "huber_delta": "huber_delta_m",
        "min_residual_sigma": "min_residual_sigma_m",
        "overlap_radius": "overlap_radius_m",
    }

    cell_m: float = Field(0.5, gt=0.0, description="Grid cell and translation step of the global search, metres.")
    score_radius_m: float = Field(
        1.0, gt=0.0, description="Likelihood kernel radius: a source point scores 1-(d/r)^2 at distance d < r from the target."
    )
    angular_step_deg: float | None = Field(
        None,
        gt=0.0,
        description="Rotation step of the global search; None: cell / (source radius), so no point moves more than one cell.",
    )
    max_angular_step_deg: float = Field(2.0, gt=0.0, description="Upper limit of the automatic rotation step.")
    search_margin_m: float = Field(
        10.0, ge=0.0, description="With no guess, the source centroid may lie this far outside the target's bounding box (m)."
    )
    keyframe_distance_m: float | None = Field(
        40.0,
        gt=0.0,
        description="With no guess: the source frame's origin (the AUV keyframe) is taken to lie within this many metres "
        "of the target frame's (the USV keyframe), so the source centroid is searched only within this plus its own "
        "distance from the AUV keyframe, around the USV keyframe. Candidate pairs come from range histograms clipped at "
        "candidates.r_max (40 m): keyframes farther apart than that see different places. None: the target's box only.",
    )
    target_radius_m: float | None = Field(
        100.0,
        gt=0.0,
        description="LiDAR submap points farther than this from the USV keyframe are dropped before the search grids are "
        "built: keyframe_distance_m (40 m) plus the reach of a sonar submap from its keyframe (30 m of sonar range beyond "
        "~30 m of its keyframes' track). Keeps the cost independent of the LiDAR's range and the scene. None keeps all.",
    )
    heading_window_deg: float | None = Field(
        20.0,
        gt=0.0,
        le=180.0,
        description="Half-width of the rotation window the two compasses give (the AUV's north-aligned own frame vs the "
        "USV's IMU yaw): the global search covers only these rotations and a registration whose rotation leaves the "
        "window is rejected. Without a USV heading, or with None, the search covers the full turn.",
    )
    target_cache_size: int = Field(
        8,
        ge=1,
        description="Prepared LiDAR targets (score grids and ICP model) kept by the loop closer for the next candidates "
        "against the same USV keyframe. Each holds ~0.5 MB when prepared and ~6 MB once full-turn and compass-window "
        "searches have built their filtered grids (0.5 m cells, 100 m crop, large-scene benchmark): ~50 MB at 8.",
    )
    search_radius_m: float = Field(5.0, gt=0.0, description="With an initial guess: translation half-window around it (m).")
    search_angle_deg: float = Field(15.0, gt=0.0, description="With an initial guess: rotation half-window around it (degrees).")
    max_global_points: int = Field(
        300,
        ge=10,
        description="Source points used by the global search (after voxelising to `cell`; a fixed random subset beyond).",
    )
    translation_levels: int = Field(4, ge=0, description="Coarsest translation block is 2^levels cells wide.")
    rotation_rings: int = Field(
        4, ge=1, description="Radius rings of source points, each bounded with its own rotation dilation."
    )
    batch_size: int = Field(
        128,
        ge=1,
        description="Branch-and-bound nodes expanded per vectorised step. Larger batches expand nodes a strict best-first "
        "search would prune: on the large-scene benchmark with the compass window 512 scored 2.5x the nodes of 128 and "
        "took 1.6x the CPU time; full-turn searches of small scenes take ~1.3x longer at 128 (more steps).",
    )
    icp_max_iterations: int = Field(30, ge=1, description="ICP (point-to-line, Gauss-Newton) iteration cap.")
    icp_tolerance: float = Field(1e-4, gt=0.0, description="ICP stops when the update is below this (m and rad).")
    max_correspondence_distance_m: float = Field(1.0, gt=0.0, description="ICP ignores pairs farther apart than this (m).")
    huber_delta_m: float = Field(0.1, gt=0.0, description="Huber threshold on point-to-line residuals (m).")
    normal_neighbours: int = Field(8, ge=3, description="Target neighbours used to estimate line normals.")
    facing_line_ratio_max: float | None = Field(
        0.1,
        ge=0.0,
        le=1.0,
        description="A target point whose neighbours' smaller scatter is at most this fraction of the larger lies on "
        "a straight stretch of surface, seen from the side its sensor stood on; ICP pairs and the overlaps leave it "
        "out for a source point seen from the other side (the far face of a pylon or a hull). A geometric definition "
        "of a surface, not chosen on any mission. None: no side test.",
    )
    min_residual_sigma_m: float = Field(
        0.05, gt=0.0, description="Floor on the residual standard deviation that scales the information matrix (m)."
    )
    overlap_radius_m: float = Field(1.0, gt=0.0, description="O_s counts source points with a target neighbour this close (m).")
    overlap_min: float = Field(
        0.9,
        ge=0.0,
        le=1.0,
        description="O_min: registrations with O_s below this fail. Lineage: 0.55. Chosen with ambiguity_max by "
        "`waterline calibrate --precision 0.9` on field missions of harbour and bridge, seed 0, 600 s (train seeds).",
    )
    guided_overlap_min: float | None = Field(
        0.7,
        ge=0.0,
        le=1.0,
        description="O_min of registrations with an initial guess (places of robots already in one frame): their search "
        "window (search_radius_m) excludes the aliases of repeated structure that overlap_min guards the global search "
        "against, and PCM tests them against the clique that joined the frames. None: overlap_min. 0.7: `waterline "
        "calibrate --precision 0.9` on the train seeds' guided registrations.",
    )
    ambiguity_separation_m: float = Field(
        2.0,
        gt=0.0,
        description="A pose of the global search whose source centroid lies more than this many metres (in x or y) from "
        "the optimum's is another peak (twice the default score_radius_m: the width of a peak of the likelihood).",
    )
    ambiguity_separation_deg: float = Field(
        5.0, gt=0.0, description="... as is a pose rotated more than this many degrees from the optimum."
    )
    ambiguity_floor: float | None = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="The search for the second peak stops below this fraction of the optimum's score (ambiguity reads 0 "
        "then); None: no second peak is searched (ambiguity 0 and ambiguity_max unused).",
    )
    ambiguity_max: float | None = Field(
        0.92,
        ge=0.0,
        le=1.0,
        description="Registrations whose ambiguity (second peak over the optimum) exceeds this fail (chosen with "
        "overlap_min on the train seeds). None: no gate.",
    )
    conditioning_min: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Registrations whose translational information has a smaller eigenvalue ratio than this fail "
        "(degenerate along a straight wall).",
    )
    target_footprint_m: float = Field(
        3.0, gt=0.0, description="O_t counts target points within this many metres of the aligned source (m)."
    )
    target_overlap_min: float = Field(
        0.0, ge=0.0, le=1.0, description="Registrations whose target-side overlap O_t is below this fail."
    )
    accuracy_sigmas: tuple[float, float, float] = Field(
        (0.354, 0.387, 0.0119),
        description="Sigmas x, y (m) and theta (rad), in the source keyframe's frame, added in quadrature to the ICP "
        "covariance of every closure (PCM's consistency test; the graph with closure_noise 'information'): the error a "
        "fit's residuals cannot see (submaps bent by dead reckoning, structures that differ across the waterline). "
        "The RMS error of the correct registrations on the train seeds (`waterline calibrate`).",
    )
    min_points: int = Field(10, ge=3, description="Fewer source or target points than this: no registration.")
    budget_ms_per_s: float = Field(
        200.0,
        gt=0.0,
        le=2000.0,
        description="Registration cost released per second of mission (ms/s). 200 ms/s is a fifth of one of two cores: "
        "the LiDAR front end holds the other core, graph, PCM and decoding share the rest.",
    )
    budget_burst_s: float = Field(
        2.0,
        gt=0.0,
        description="Unspent budget accrues for at most this many seconds, so a quiet spell cannot release a long burst.",
    )
    cost_mode: Literal["model", "wall"] = Field(
        "model",
        description="What a registration is charged: 'model' (cost_base_ms + nodes x cost_ms_per_node; the same run to run, "
        "for replay) or 'wall' (its measured milliseconds, for live).",
    )
    cost_base_ms: float = Field(
        8.0,
        ge=0.0,
        description="Model cost of a registration apart from its search nodes: search grid block, ICP, overlap (ms). "
        "A least-squares fit of CPU time against nodes on the large-scene benchmark (compass window, cached "
        "targets) of an earlier, slower search; kept because the field missions' registrations take about what it "
        "charges (`python -m benchmarks.replay_speed` prints both), where the benchmark's scenes now fit lower.",
    )
    cost_ms_per_node: float = Field(
        0.0016,
        ge=0.0,
        description="Model cost of one branch-and-bound node scored (ms), from the same fit "
        "(`python -m benchmarks.bench_registration` prints the present one).",
    )
    cost_estimate_ms: float = Field(
        25.0,
        gt=0.0,
        description="Cost reserved for a released registration before its real cost is charged, until the first charge "
        "(then the mean charged cost): limits how many one release call hands out.",
    )
    queue_size: int = Field(
        256, ge=1, description="Candidates waiting for budget; beyond this the lowest-priority one is dropped."
    )
    candidate_max_age_s: float = Field(
        120.0, gt=0.0, description="A candidate still waiting this many mission seconds after it was offered is dropped."
    )
