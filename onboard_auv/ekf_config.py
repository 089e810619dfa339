"""Parameters of the AUV dead-reckoning EKF and of the keyframe rule shared by AUVs and the USV."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class EkfConfig(BaseModel):
    """Noise model and input handling of ``onboard_auv.ekf.AuvEkf`` (sensor extrinsics are given separately)."""

    model_config = ConfigDict(extra="forbid")
    accel_noise: float = Field(0.1, gt=0, description="Free-particle model: white acceleration, m/s^2 per sqrt(Hz).")
    angular_accel_noise: float = Field(
        0.2, gt=0, description="White angular acceleration of the Euler angles, rad/s^2 per sqrt(Hz)."
    )
    dvl_noise_mps: float = Field(0.02, gt=0, description="DVL bottom-track velocity noise per axis, m/s.")
    roll_pitch_noise_rad: float = Field(0.005, gt=0, description="IMU roll and pitch noise, rad.")
    yaw_noise_rad: float = Field(0.02, gt=0, description="IMU yaw (magnetic heading) noise, rad.")
    rate_noise_radps: float = Field(0.005, gt=0, description="Gyro angular rate noise per axis, rad/s.")
    depth_noise_m: float = Field(0.05, gt=0, description="Depth sensor noise, m.")
    initial_position_std_m: float = Field(
        0.01,
        gt=0,
        description="The AUV's own frame starts at its first pose: x, y std there, m (z is set by the first depth reading).",
    )
    initial_velocity_std_mps: float = Field(1.0, gt=0, description="Velocity std before the first DVL fix, m/s.")
    max_lag_s: float = Field(
        0.25,
        ge=0,
        description="Inputs up to this much older than the filter time are applied at the filter time; older ones are dropped.",
    )
    dvl_gate_chi2: float | None = Field(
        16.27,
        gt=0,
        description="Reject a DVL velocity whose innovation exceeds this chi^2 (3 dof, 0.999); None disables the gate.",
    )
    water_sound_speed_mps: float | None = Field(
        None,
        ge=1300.0,
        le=1700.0,
        description="Sound speed of the water, m/s: each DVL velocity is scaled by it over the sound speed the record says the DVL "
        "used (DF21, $PNORBT8/9); None trusts the DVL's (records without a sound speed are never scaled).",
    )
    dvl_gate_max_rejects: int = Field(
        5,
        ge=1,
        description="After this many DVL rejections in a row the next one is applied anyway (the filter, not the DVL, is off).",
    )
