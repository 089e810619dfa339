"""Tunable parameters of the USV half's LiDAR front end (a section of the one YAML config)."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.config import VelodyneConfig
from onboard_usv.graph_config import GraphConfig, PcmConfig
from onboard_usv.registration_config import (
    CandidateConfig,
    RegistrationConfig,
    SubmapConfig,
)
from protocol.config import RenamedKeys
from protocol.keyframes import KeyframeConfig


class LidarPreprocessConfig(BaseModel):
    """Waterline correction of each LiDAR scan (paper: USV state estimation, step 1; loop closure, step 1)."""

    model_config = ConfigDict(extra="forbid")

    lidar_height_m: float = Field(1.0, description="Calibrated height of the LiDAR origin above the water plane (m).")
    z_min_m: float = Field(
        0.2,
        description="Keep points higher than this above the water plane (m); removes the water surface and its mirror reflections.",
    )
    h_max_m: float = Field(2.0, description="Waterline slice for loop closure: drop points higher than this (m), then drop z.")
    min_range_m: float = Field(1.0, ge=0.0, description="Drop points closer to the LiDAR than this (m): the vessel itself.")
    max_range_m: float = Field(100.0, gt=0.0, description="Drop points farther from the LiDAR than this (m).")


class LidarOdometryConfig(RenamedKeys):
    """KISS-ICP settings (kiss_icp.config.KISSConfig fields) for the 10 Hz VLP-32C: the range on a 40 s simulated
    harbour (seed 1; ``python -m benchmarks.kiss_icp_sweep``, against KISS-ICP's own 100 m, a third of the time per
    revolution and less drift), points per voxel on the 600 s field missions of train seed 0 of all three
    environments (10: drift no worse than with KISS-ICP's 20, less work per revolution), the voxel on the train
    missions of seeds 0, 3 and 4 (``python -m benchmarks.lidar_drift --voxel-size-m ...``); the rest are KISS-ICP's
    defaults."""

    model_config = ConfigDict(extra="forbid")
    RENAMED: ClassVar[dict[str, str]] = {
        "max_range": "max_range_m",
        "min_range": "min_range_m",
        "voxel_size": "voxel_size_m",
        "initial_threshold": "initial_threshold_m",
        "min_motion_th": "min_motion_m",
    }

    max_range_m: float = Field(
        60.0, gt=0.0, description="KISS-ICP data.max_range (m): farther returns are not used for odometry."
    )
    min_range_m: float = Field(0.0, ge=0.0, description="KISS-ICP data.min_range (m).")
    deskew: bool = Field(True, description="KISS-ICP data.deskew: motion-compensate each scan with its per-point times.")
    voxel_size_m: float = Field(
        1.25,
        gt=0.0,
        description="KISS-ICP mapping.voxel_size (m); KISS-ICP's default is max_range / 100. 1.25: the best mean "
        "front-end RMSE of 0.75, 1.0, 1.25 and 1.5 m on the train missions (seeds 0, 3 and 4 of all three "
        "environments; `python -m benchmarks.lidar_drift --voxel-size-m ...`), and cheaper than the smaller two. With "
        "1.5 m the keyframe steps along the bridge channel came out 3-6 % short.",
    )
    max_points_per_voxel: int = Field(10, ge=1, description="KISS-ICP mapping.max_points_per_voxel (KISS-ICP's default: 20).")
    initial_threshold_m: float = Field(2.0, gt=0.0, description="KISS-ICP adaptive_threshold.initial_threshold (m).")
    min_motion_m: float = Field(0.1, ge=0.0, description="KISS-ICP adaptive_threshold.min_motion_th (m).")
    max_num_iterations: int = Field(500, ge=1, description="KISS-ICP registration.max_num_iterations.")
    convergence_criterion: float = Field(1e-4, gt=0.0, description="KISS-ICP registration.convergence_criterion.")
    max_num_threads: int = Field(
        0,
        ge=0,
        description="KISS-ICP registration.max_num_threads (0 = all cores; one in a replay's LiDAR front-end process, "
        "beside the replay's other processes).",
    )
    static_confirm_s: float = Field(
        10.0,
        ge=0.0,
        le=120.0,
        description="A voxel (voxel_size_m) of the odometry frame must have held returns without a gap for this long "
        "(s) before its points enter the odometry's local map and the loop-closure submaps "
        "(onboard_usv.static_voxels): longer than a moving hull takes to pass over one spot (a 9 m hull at 1 m/s "
        "takes about 10 s), so boats never become map or registration targets. 0 keeps every point.",
    )
    static_gap_s: float = Field(
        1.0,
        gt=0.0,
        le=30.0,
        description="A voxel not hit for longer than this (s) starts its static confirmation again.",
    )
    static_face_margin_voxels: float = Field(
        0.2,
        ge=0.0,
        lt=0.5,
        description="A return closer than this fraction of voxel_size_m to a static voxel's face also counts as a hit "
        "for the voxel across it, so a wall lying along a face stays confirmed while the registration's error moves it "
        "from side to side (0.2: 0.25 m at 1.25 m voxels, about twice the LiDAR keyframes' position jitter on the "
        "field missions, 0.13-0.15 m).",
    )
    motion_time_constant_s: float = Field(
        2.0,
        ge=0.0,
        le=10.0,
        description="Time constant (s) of the motion that predicts and deskews each scan: the scan-to-scan motions "
        "averaged exponentially (a hull's velocity changes over seconds, one registration's error does not persist). "
        "0: the last scan's motion alone, KISS-ICP's own model, which carries each registration's error into the next "
        "prediction, so along a structure that holds the registration only weakly the error builds into the velocity. "
        "2: the best mean front-end RMSE over 0, 0.5, 1, 2 and 4 s on the train missions, seeds 0, 3 and 4 of all "
        "three environments (`python -m benchmarks.lidar_drift --motion-time-constant-s ...`).",
    )
    gyro_heading: bool = Field(
        True,
        description="Fuse the IMU's integrated yaw rate into each keyframe step's heading (onboard_usv.gyro_heading), "
        "weighted against graph.odometry_sigmas' theta; without rates in the IMU records the LiDAR's heading stays.",
    )
    gyro_bias_deg_per_h: float = Field(
        10.0,
        gt=0.0,
        description="1-sigma gyro bias over a keyframe step (deg/h): the gyro's heading change over dt seconds has "
        "sigma bias x dt. 10 deg/h is the VN-100's in-run bias stability class, not fitted to a mission.",
    )
    gyro_max_gap_s: float = Field(
        0.5, gt=0.0, description="A gap between IMU rate samples longer than this (s) breaks the integrated heading."
    )
    compass_time_constant_s: float | None = Field(
        None,
        gt=0.0,
        le=86400.0,
        description=(
            "The gyro's integrated heading is held to the compass over this time constant (s), the gyro's bias "
            "learned (protocol.heading): over a keyframe step it turns as the gyro does, so a compass off by degrees "
            "next to steel does not reach the step, while a bias does not turn every step the same way. None: the "
            "gyro's rates alone, chosen on the train missions (seeds 0, 3 and 4 of all three environments, python -m "
            "benchmarks.lidar_drift --compass-time-constant-s ...): the simulated VN-100's heading wanders more than "
            "its gyro's bias turns it. A USV with a heading reference that does not wander (a GNSS compass) sets one."
        ),
    )


class UsvConfig(BaseModel):
    """Everything the USV half runs with."""

    model_config = ConfigDict(extra="forbid")

    velodyne: VelodyneConfig = Field(default_factory=VelodyneConfig)
    backend_queue: int = Field(
        512,
        ge=1,
        description="Live (usv run): keyframes and modem frames waiting for loop closure and the graph, which run in "
        "their own thread; when full, the LiDAR front end waits (counted in metrics timings backend_queue_waits).",
    )
    velodyne_batch: int = Field(
        128,
        ge=1,
        le=1507,
        description="VLP packets decoded together (vectorised); 128 packets are ~85 ms of data (a revolution is "
        "~151): decoding and assembling 40 s of the 300 s bridge mission's packets took 1.41 s in batches of 128, "
        "1.91 s in batches of 32; a revolution waits at most this long more before its odometry.",
    )
    lidar_preprocess: LidarPreprocessConfig = Field(default_factory=LidarPreprocessConfig)
    odometry: LidarOdometryConfig = Field(default_factory=LidarOdometryConfig)
    keyframes: KeyframeConfig = Field(default_factory=KeyframeConfig)
    candidates: CandidateConfig = Field(default_factory=CandidateConfig)
    submaps: SubmapConfig = Field(default_factory=SubmapConfig)
    registration: RegistrationConfig = Field(default_factory=RegistrationConfig)
    pcm: PcmConfig = Field(default_factory=PcmConfig, description="PCM of the loop closures of each robot pair.")
    graph: GraphConfig = Field(default_factory=GraphConfig)
    auv_revisits: bool = Field(
        True,
        description="An AUV's own revisits (sonar-to-sonar closures within one AUV segment, proposed near its estimate "
        "as the single-robot baseline finds them, with PCM's odometry check) become factors of the merged graph once "
        "the AUV is merged: the drift its dead reckoning built between revisits is corrected there too.",
    )
    usv_revisits: bool = Field(
        True,
        description="The USV's own revisits: LiDAR-to-LiDAR closures where it passes a place again more than "
        "submaps.sonar_window keyframes later (proposed near its estimate, registered around it, PCM with its odometry "
        "check), factors of the merged graph: the LiDAR odometry's drift over a lap is taken out at its end.",
    )
    inter_auv: bool = Field(
        False,
        description="Sonar-to-sonar closures between AUV segments (descriptor candidates, global registration within "
        "the compass window, the same gates, PCM and joining rule per pair): factors of the merged graph once both "
        "are merged, and an AUV that never sees the USV's structures joins the frame through another AUV. Off: on the "
        "train harbour mission (seed 0) the two AUVs never come within 46 m of each other, yet 143 of 865 registrations "
        "passed the gates, all aliases of the harbour's repeated piers, and PCM kept a rigid clique of them (auv1 merged "
        "89 m off); the LiDAR-to-sonar gates do not carry over to two sonar submaps.",
    )

    @model_validator(mode="before")
    @classmethod
    def _moved_heading_gate(cls, data: Any) -> Any:
        """`heading_gate_deg` (the compass gate, now also the search's rotation window) moved to
        `registration.heading_window_deg`; the old key is still read."""
        if not isinstance(data, dict) or "heading_gate_deg" not in data:
            return data
        data = dict(data)
        gate = data.pop("heading_gate_deg")
        reg = data.get("registration", {})
        if isinstance(reg, RegistrationConfig):
            reg = reg.model_dump(exclude_unset=True)
        if "heading_window_deg" in reg:
            raise ValueError(
                "heading_gate_deg and registration.heading_window_deg both given: keep registration.heading_window_deg"
            )
        data["registration"] = {**reg, "heading_window_deg": gate}
        return data
