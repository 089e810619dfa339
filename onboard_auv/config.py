"""Tunable parameters of the AUV sonar front end: CFAR detection and contact compression."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.mavlink_depth import DepthConfig
from onboard_auv.ekf_config import EkfConfig
from protocol.keyframes import KeyframeConfig


class CfarConfig(BaseModel):
    """CFAR detection run along each beam (the range axis) of the polar sonar image.

    Window sizes count cells on *both* sides of the cell under test together, as in BRUCE: the defaults
    (40 train, 10 guard) mean 20 training and 5 guard cells on each side. With these values and Pfa 0.1
    the SOCA threshold factor is 2.749, the value quoted in the paper.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    method: Literal["CA", "SOCA", "GOCA", "OS"] = Field(
        "SOCA", description="CFAR variant: cell averaging, smallest-of, greatest-of, or ordered statistic."
    )
    train_cells: int = Field(40, ge=2, description="Training cells, both sides together (even; half on each side).")
    guard_cells: int = Field(10, ge=0, description="Guard cells, both sides together (even; half on each side).")
    pfa: float = Field(0.1, gt=0.0, lt=1.0, description="Design probability of false alarm per cell.")
    rank: int = Field(10, ge=1, description="OS only: 1-based rank of the training cell used as the noise level.")
    intensity_threshold: float = Field(
        100.0,
        ge=0.0,
        description=(
            "Cells darker than this (image sample units, 0..255 for 8-bit pings) are never contacts; 0 disables. "
            "CFAR alone passes ~Pfa of pure speckle, so this gate is what keeps the contact set sparse."
        ),
    )

    background_factor: float | None = Field(
        8.0,
        gt=1.0,
        le=64.0,
        description=(
            "A contact must also be this many times the median of the image around it (``background_window_cells`` "
            "square): an extended return (the seabed, volume scattering) is its own background, a structure's thin "
            "echo stands above it. Exponential speckle passes 2^-factor of it; None disables. 8 with a 61-cell "
            "window: chosen on the train harbour mission's pings rendered with a 10x and 30x brighter seabed "
            "(python -m benchmarks.contact_structure)."
        ),
    )
    background_window_cells: int = Field(
        61, ge=3, le=255, description="Side of the square (ranges x beams) whose median is a cell's background; odd."
    )

    @model_validator(mode="after")
    def _check_windows(self) -> CfarConfig:
        if self.train_cells % 2 or self.guard_cells % 2:
            raise ValueError("train_cells and guard_cells count both sides together and must be even")
        if self.background_window_cells % 2 == 0:
            raise ValueError("background_window_cells must be odd (the window is centred on its cell)")
        if self.rank > self.train_cells:
            raise ValueError(f"rank {self.rank} exceeds train_cells {self.train_cells}")
        return self


class CompressionConfig(BaseModel):
    """Lossless contact compression (``protocol.contacts``). The format is self-describing and has no tunables
    (the quadtree coder beat every rectangle / zlib / lzma / bz2 variant on every ping measured), so
    this section is intentionally empty; it exists so the composed YAML config has a stable place for it."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class HeadingConfig(BaseModel):
    """The heading the EKF is given (``protocol.heading``): the gyro's integrated yaw rate held to the compass."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    compass_time_constant_s: float | None = Field(
        2400.0,
        gt=0.0,
        le=86400.0,
        description=(
            "Over times shorter than this the heading turns as the gyro does, over longer ones it is the compass's "
            "mean (a complementary filter learning the gyro's bias), so a magnetic disturbance next to steel does not "
            "bend the track; a gyro bias is learned over about twice this. 2400 s: chosen on the train missions "
            "(seed 0) of all three environments (python -m benchmarks.heading_sweep). None: the IMU's heading as it is."
        ),
    )
    gyro_max_gap_s: float = Field(
        0.5, gt=0.0, le=10.0, description="A gap in the IMU's samples longer than this (s) restarts the heading at the compass."
    )


class AuvConfig(BaseModel):
    """Everything the AUV half runs with."""

    model_config = ConfigDict(extra="forbid")

    ekf: EkfConfig = Field(default_factory=EkfConfig)
    heading: HeadingConfig = Field(default_factory=HeadingConfig)
    keyframes: KeyframeConfig = Field(default_factory=KeyframeConfig)
    cfar: CfarConfig = Field(default_factory=CfarConfig)
    compression: CompressionConfig = Field(default_factory=CompressionConfig)
    depth: DepthConfig = Field(default_factory=DepthConfig)
    max_ping_dt: float = Field(
        0.5,
        gt=0,
        description="A keyframe takes the ping nearest in time if it is at most this far (s); else it carries no contacts.",
    )
    ping_buffer: int = Field(16, ge=1, description="Recent pings kept to choose the one nearest a keyframe.")
    yaw_jump_rad: float = Field(
        0.35,
        gt=0,
        description="An IMU heading change larger than this between consecutive samples is counted and logged as a jump; the "
        "heading (auv.heading) starts again at the new one.",
    )
