"""Tunable parameters of the mission simulator (one pydantic model per sensor, composed in ``SimConfig``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MotionConfig(_Model):
    usv_speed_mps: float = Field(1.0, gt=0, description="USV speed along its path")
    auv_speed_mps: float = Field(0.5, gt=0, description="AUV speed along its path")
    auv_depth_m: tuple[float, float] = Field((1.0, 3.0), description="range of AUV cruise depths (m below the surface)")
    auv_depth_wander_m: float = Field(0.3, ge=0, description="amplitude of slow AUV depth changes")
    wave_roll_deg: float = Field(3.0, ge=0, description="USV wave roll amplitude")
    wave_pitch_deg: float = Field(2.0, ge=0, description="USV wave pitch amplitude")
    wave_freq_hz: float = Field(0.2, gt=0, description="dominant wave frequency")
    heave_m: float = Field(0.08, ge=0, description="USV heave amplitude")
    auv_attitude_wobble_deg: float = Field(0.8, ge=0, description="AUV roll/pitch wobble amplitude")
    clearance_m: float = Field(2.0, gt=0, description="minimum horizontal clearance of a path from any structure it could hit")


class LidarSimConfig(_Model):
    rotation_hz: float = Field(10.0, gt=0, description="VLP-32C rotation rate (600 rpm = 10 Hz)")
    range_noise_m: float = Field(0.02, ge=0, description="1-sigma range noise")
    max_range_m: float = Field(100.0, gt=0, description="beyond this: no return (distance 0)")
    min_range_m: float = Field(1.0, ge=0, description="below this: no return")
    water_reflection_prob: float = Field(
        0.12, ge=0, le=1, description="fraction of rays hitting the water that reflect specularly"
    )
    water_reflection_gain: float = Field(0.35, ge=0, le=1, description="intensity factor of a mirrored return")
    intensity_noise: float = Field(4.0, ge=0, description="1-sigma reflectivity noise (0-255 scale)")
    packets_per_batch: int = Field(151, ge=1, description="packets rendered together (vectorisation batch; ~1 revolution)")


class SonarSimConfig(_Model):
    ping_rate_hz: float = Field(5.0, gt=0, description="Oculus ping rate")
    n_beams: int = Field(512, description="beams (256 or 512)")
    aperture_deg: float = Field(130.0, gt=0, description="horizontal fan")
    vertical_aperture_deg: float = Field(20.0, gt=0, description="vertical fan")
    range_m: float = Field(30.0, gt=0, description="configured range")
    range_resolution_m: float = Field(0.04, gt=0, description="range bin size (30 m / 0.04 m = 750 ranges)")
    elevation_samples: int = Field(48, ge=4, description="rays per beam across the vertical fan")
    horizontal_beamwidth_deg: float = Field(1.0, gt=0, description="one-way azimuth beamwidth (LF)")
    structure_strength: float = Field(1.0, gt=0, description="backscatter of a structure at normal incidence")
    seabed_strength: float = Field(10.0, gt=0, description="backscatter of the seabed (per unit area it is spread over)")
    incidence_exponent: float = Field(2.0, ge=0, description="structure backscatter ~ cos(incidence)^k")
    seabed_incidence_exponent: float = Field(1.0, ge=0, description="seabed backscatter ~ cos(incidence)^k")
    gain: float = Field(2400.0, gt=0, description="image counts per unit accumulated intensity (8-bit scale)")
    noise_level: float = Field(4.0, ge=0, description="Rayleigh background noise scale (8-bit counts)")
    speckle_smoothing: float = Field(0.7, ge=0, description="Gaussian sigma (cells) correlating the speckle field")
    bits: int = Field(8, description="image depth: 8 or 16")
    frequency_hz: float = Field(750e3, gt=0, description="reported operating frequency (LF)")
    speed_of_sound: float = Field(1500.0, gt=0, description="reported speed of sound")
    gain_percent: float = Field(50.0, ge=0, le=100, description="reported gain")


class DvlSimConfig(_Model):
    rate_hz: float = Field(8.0, gt=0, description="bottom-track ping rate")
    noise_mps: float = Field(0.01, ge=0, description="1-sigma velocity white noise per axis")
    scale_error: float = Field(0.005, description="multiplicative velocity scale error")
    beam_angle_deg: float = Field(25.0, gt=0, description="Janus beam angle from the instrument axis")
    min_altitude_m: float = Field(0.3, ge=0, description="below this: no bottom lock")
    max_altitude_m: float = Field(50.0, gt=0, description="above this: no bottom lock")
    dropout_rate_per_s: float = Field(1.0 / 90.0, ge=0, description="rate of random lost-lock episodes")
    dropout_duration_s: tuple[float, float] = Field((1.0, 6.0), description="uniform range of a lost-lock episode's length")
    sound_speed: float = Field(1500.0, gt=0, description="reported sound speed")
    temperature_c: float = Field(14.0, description="reported water temperature")
    serial: int = Field(100996, ge=0, description="reported serial number")


class ImuSimConfig(_Model):
    rate_hz: float = Field(40.0, gt=0, description="VN-100 output rate")
    yaw_bias_deg: float = Field(1.5, description="initial yaw bias magnitude (sign from the seed)")
    yaw_bias_walk_deg_per_sqrt_s: float = Field(0.02, ge=0, description="yaw bias random walk")
    attitude_noise_deg: float = Field(0.05, ge=0, description="1-sigma roll/pitch noise")
    yaw_noise_deg: float = Field(0.2, ge=0, description="1-sigma yaw noise")
    rate_noise_rps: float = Field(0.002, ge=0, description="1-sigma angular-rate noise")
    mag_disturbance_deg: float = Field(10.0, ge=0, description="yaw error next to a steel hull")
    mag_disturbance_range_m: float = Field(8.0, gt=0, description="decay length of the hull's magnetic disturbance")


class DepthSimConfig(_Model):
    rate_hz: float = Field(10.0, gt=0, description="SCALED_PRESSURE2 rate")
    noise_m: float = Field(0.01, ge=0, description="1-sigma depth-equivalent noise")
    surface_pressure_hpa: float = Field(1013.25, gt=0, description="atmospheric pressure at the surface")
    water_density: float = Field(1025.0, gt=0, description="sea water density kg/m^3")
    temperature_c: float = Field(14.0, description="reported temperature")


class ExtrinsicsConfig(_Model):
    usv_velodyne: str = Field("0.0 0.0 1.8 0.0 0.0 0.0", description="USV LiDAR in the body frame (body origin at the waterline)")
    usv_imu: str = Field("0.0 0.0 0.3 0.0 0.0 0.0", description="USV VN-100")
    auv_oculus: str = Field("0.6 0.0 0.1 0.0 0.17453292519943295 0.0", description="AUV sonar, tilted 10 deg down")
    auv_dvl: str = Field("0.2 0.0 -0.2 3.141592653589793 0.0 0.0", description="AUV DVL, facing down (z down)")
    auv_imu: str = Field("0.0 0.0 0.0 0.0 0.0 0.0", description="AUV VN-100")
    auv_depth: str = Field("-0.4 0.0 0.1 0.0 0.0 0.0", description="AUV Bar02")


class LatencyConfig(_Model):
    base_ms: float = Field(0.8, ge=0, description="mean receive latency (host after sensor)")
    jitter_ms: float = Field(0.4, ge=0, description="exponential receive-latency jitter scale")


class FieldNavConfig(_Model):
    """Field-like dead-reckoning errors (``realism: field``); ``realism: ideal`` uses none of them."""

    heading_walk_deg_per_sqrt_s: float = Field(
        0.3, ge=0, description="random walk of the VN-100 heading bias (gyro random walk that the magnetometer does not remove)"
    )
    mag_disturbance_deg: float = Field(12.0, ge=0, description="heading error next to steel (hulls, sheet pile)")
    gyro_bias_radps: float = Field(
        5e-5,
        ge=0,
        description="per-axis magnitude of the gyro's constant rate bias (a VN-100's in-run bias stability, ~10 deg/h; sign from the seed)",
    )
    mag_disturbance_range_m: float = Field(10.0, gt=0, description="decay length of a steel structure's magnetic disturbance")
    mag_wavelength_m: float = Field(
        25.0, gt=0, description="spatial wavelength of the disturbance's sign pattern along the structure"
    )
    dvl_scale_error: tuple[float, float] = Field(
        (0.005, 0.015), description="range of a DVL's scale error magnitude (per robot, sign from the seed)"
    )
    dvl_structure_dropout_prob: float = Field(
        0.6, ge=0, le=1, description="probability of a lost ping right next to an underwater structure (multipath)"
    )
    dvl_structure_dropout_range_m: float = Field(
        3.0, gt=0, description="decay length of the multipath dropout probability with distance to a structure"
    )
    dvl_max_slope_deg: float = Field(
        20.0, gt=0, le=90, description="no bottom lock when the seabed under the four beams is steeper"
    )
    dvl_outlier_prob: float = Field(0.004, ge=0, le=1, description="probability that a valid ping carries an outlier velocity")
    dvl_outlier_mps: float = Field(0.4, ge=0, description="1-sigma per axis of an outlier's velocity error")


class ClockSimConfig(_Model):
    """Each robot's own clock (``realism: field``): robot = reference + offset + drift * (reference - t0)."""

    max_offset_s: float = Field(180.0, ge=0, description="robot clock offsets are uniform in [-this, this]")
    max_drift_ppm: float = Field(50.0, ge=0, description="robot clock drifts are uniform in [-this, this] ppm")


class SimConfig(_Model):
    realism: Literal["field", "ideal"] = Field(
        "field",
        description="field: world geometry that differs across the waterline, field-like dead-reckoning errors and robot clocks; ideal: vertical prisms, small errors, one clock",
    )
    start_time_unix: float = Field(1_700_000_000.0, description="UNIX time of mission t = 0")
    ground_truth_rate_hz: float = Field(20.0, gt=0, description="rate of ground-truth samples")
    motion: MotionConfig = MotionConfig()
    lidar: LidarSimConfig = LidarSimConfig()
    sonar: SonarSimConfig = SonarSimConfig()
    dvl: DvlSimConfig = DvlSimConfig()
    imu: ImuSimConfig = ImuSimConfig()
    depth: DepthSimConfig = DepthSimConfig()
    extrinsics: ExtrinsicsConfig = ExtrinsicsConfig()
    latency: LatencyConfig = LatencyConfig()
    field_nav: FieldNavConfig = FieldNavConfig()
    clocks: ClockSimConfig = ClockSimConfig()
    parallel_streams: bool = Field(
        True,
        description="render the LiDAR and each sonar in their own processes when more than one CPU is available (the "
        "same mission either way); false: all in one process",
    )

    @property
    def field(self) -> bool:
        """True for ``realism: field``."""
        return self.realism == "field"
