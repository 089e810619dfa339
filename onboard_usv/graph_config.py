"""Configuration of pairwise consistency maximisation (PCM) and of the merged pose graph."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Sigmas = tuple[float, float, float]


class PcmConfig(BaseModel):
    """Outlier rejection of loop closures by pairwise consistency maximisation."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="Run PCM; when false every candidate closure is kept.")
    pairwise_confidence: float = Field(
        0.99,
        gt=0.0,
        lt=1.0,
        description="Chi-square confidence of the pairwise test; the bound is chi2(dof, confidence) with dof 3 "
        "for SE(2) and 6 for SE(3) (lineage: 11.34 = chi2(3, 0.99)).",
    )
    pairwise_threshold: float | None = Field(
        None,
        ge=0.0,
        description="Explicit bound on the squared Mahalanobis distance of the pairwise test "
        "(overrides pairwise_confidence). A pair is consistent when its distance is strictly below it.",
    )
    odometry_check: bool = Field(
        True, description="Check intra-robot closures against the robot's odometry chain before the pairwise test."
    )
    odometry_confidence: float = Field(
        0.99, gt=0.0, lt=1.0, description="Chi-square confidence of the odometry check of intra-robot closures."
    )
    odometry_threshold: float | None = Field(
        None,
        ge=0.0,
        description="Explicit bound on the squared Mahalanobis distance of the odometry check (overrides odometry_confidence).",
    )
    incremental: bool = Field(
        True,
        description="Grow each robot pair's consistent set closure by closure (a clique search only when a new closure "
        "conflicts with it): flat cost per closure on long missions. False: the exact maximum clique over all of the "
        "pair's closures after each new one (the offline batch).",
    )
    min_clique_size: int = Field(
        3,
        ge=1,
        description="A robot pair's maximum clique smaller than this is rejected as a whole (an AUV merges only on "
        "at least this many mutually consistent closures).",
    )
    min_independent_submaps: int = Field(
        2,
        ge=1,
        description="... and only when the kept closures come from at least this many source submaps that share no "
        "keyframe (source keyframes more than submaps.sonar_window apart): one sonar submap matched to several "
        "LiDAR keyframes, or submaps of overlapping windows, repeat one registration hypothesis (an alias of "
        "evenly spaced pilings is consistent with itself), so they count once.",
    )
    rival_ratio: float | None = Field(
        2.0,
        ge=1.0,
        description="... and only while the kept clique's closures come from at least this many times as many source "
        "places (distinct keyframes) as the largest rival clique: closures consistent with none of the kept ones, "
        "i.e. another frame offset the same kind of evidence supports (a repeated structure's alias). Re-tested as "
        "closures arrive, so an AUV whose rival overtakes its clique leaves the merged frame. None: no rival test. 2: at the default "
        "gates it changes nothing on the train seeds; at overlap_min 0.7 without the ambiguity gate it removed one of "
        "their false merges (`python -m benchmarks.acceptance_sweep`).",
    )


class GraphConfig(BaseModel):
    """The merged GTSAM pose graph of the USV and the AUVs."""

    model_config = ConfigDict(extra="forbid")

    prior_sigmas: Sigmas = Field(
        (0.1, 0.1, 0.01), description="Prior on the anchor robot's first pose: sigma x, y (m), theta (rad)."
    )
    odometry_sigmas: Sigmas = Field(
        (0.2, 0.2, 0.02), description="LiDAR-odometry between factors of the USV, per keyframe: x, y (m), theta (rad)."
    )
    dvl_odometry_sigmas: Sigmas = Field(
        (0.2, 0.2, 0.02),
        description="DVL-odometry between factors per keyframe step when the keyframes carry no covariance "
        "(or auv_odometry_covariance is 'config'); variances scale with the keyframe-index gap.",
    )
    auv_odometry_covariance: Literal["keyframes", "config"] = Field(
        "keyframes",
        description="'keyframes': DVL-odometry covariance from the two received keyframes' covariances; "
        "'config': from dvl_odometry_sigmas.",
    )
    min_odometry_sigmas: Sigmas = Field(
        (0.0378, 0.0108, 0.0021),
        description="Added in quadrature to the DVL-odometry sigmas derived from keyframe covariances: x, y (m), theta "
        "(rad) per keyframe step. The EKF treats its heading input as white noise, which the gyro-compass heading's "
        "slow error is not: the dead reckoning's RMS error per keyframe step on the train seeds (`waterline calibrate`).",
    )
    dvl_scale_sigma: float = Field(
        0.02,
        ge=0.0,
        le=0.2,
        description="1-sigma error of an AUV's DVL-odometry scale, one factor per AUV (a DVL computes velocity with "
        "the sound speed it is set to; seawater's 1,450-1,540 m/s around a 1,500 m/s setting is up to 3 %): the "
        "odometry between two keyframes is uncertain by this fraction of the displacement between them, exactly so "
        "in PCM's consistency tests, and per step in the graph's DVL-odometry factors. 0: steps independent only.",
    )
    dvl_scale: Literal["fixed", "estimated"] = Field(
        "fixed",
        description="'estimated': a merged AUV's DVL scale is a variable of the merged graph (one per AUV segment, "
        "prior 1 with sigma dvl_scale_sigma), every DVL-odometry factor's translation times it, so closures far "
        "apart along the AUV's track stretch its odometry as one; 'fixed': the odometry as measured, each step "
        "carrying its share of dvl_scale_sigma. Its own-frame solve (revisits, before it merges) keeps the steps as "
        "measured: revisits cannot tell a scale. With dvl_scale_sigma 0 the scale stays fixed.",
    )
    registration_sigmas: Sigmas = Field(
        (0.1, 0.1, 0.01), description="Inter-robot (registration) factors when closure_noise is 'fixed'."
    )
    closure_noise: Literal["fixed", "information"] = Field(
        "information",
        description="'fixed': registration_sigmas for every closure (lineage); 'information': the covariance the "
        "closure carries (the registration's fit plus registration.accuracy_sigmas), as PCM tests it.",
    )
    robust_kernel: Literal["none", "huber", "cauchy"] = Field(
        "huber",
        description="Robust kernel on loop-closure factors (odometry and prior stay Gaussian). 'huber': closures "
        "that PCM kept but that sit several sigmas off (a registration of a distorted sonar submap) pull with a "
        "bounded force instead of bending the USV's trajectory.",
    )
    robust_kernel_width: float = Field(
        1.345, gt=0.0, description="Kernel parameter k, in whitened units (sigmas); 1.345: Huber's 95 % efficiency."
    )
    solver: Literal["isam2", "batch"] = Field(
        "isam2", description="'isam2': incremental smoothing; 'batch': Levenberg-Marquardt over the whole graph."
    )
    relinearize_threshold: float = Field(
        0.01,
        gt=0.0,
        le=1.0,
        description="iSAM2 relinearises a variable whose update exceeds this in any component (m for x, y; rad for "
        "theta). 0.01: on the graph benchmark's 60-minute missions iSAM2's final error is within 11 % of the batch "
        "optimum's (at 0.1, GTSAM's default, a heading could move 5.7 degrees on its old linearisation and the error "
        "ended 1.6-1.9x the optimum's, poses up to 2.1 m from it).",
    )
    relinearize_skip: int = Field(1, ge=1, description="iSAM2 checks for relinearisation every this many updates.")
    merge_iterations: int = Field(3, ge=0, description="Extra iSAM2 iterations after a robot joins or leaves the merged graph.")
    batch_max_iterations: int = Field(100, ge=1, description="Levenberg-Marquardt iteration limit (batch solver).")
