"""Tunable parameters of the drivers: the Velodyne decoder and the MCAP recorder (sections of the one YAML config)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class VelodyneConfig(BaseModel):
    """How Velodyne data packets become revolutions."""

    model_config = ConfigDict(extra="forbid")

    calibration: str | None = Field(
        None, description="ROS-velodyne calibration yaml; None = the bundled generic calibration of the packet's product."
    )
    scan_phase_deg: float = Field(
        180.0, ge=0.0, lt=360.0, description="Velodyne azimuth (deg, clockwise from forward) where revolutions are cut."
    )
    min_range_m: float = Field(0.4, ge=0.0, description="Drop returns closer than this (m).")
    max_range_m: float = Field(200.0, gt=0.0, description="Drop returns farther than this (m).")
    returns: Literal["strongest", "last", "all"] = Field(
        "strongest",
        description="Dual-return packets: keep the strongest (odd) blocks, the last (even) blocks, or both "
        "(dropping strongest returns identical to the last). Single-return packets keep what they carry.",
    )
    azimuth_window_deg: tuple[float, float] | None = Field(
        None,
        description="Keep blocks whose azimuth lies in [start, end] (deg, Velodyne convention; wraps through 0 when "
        "start > end), e.g. to mask the vessel's own superstructure. None keeps the full circle.",
    )


class RecordingConfig(BaseModel):
    """How recorders write MCAP."""

    model_config = ConfigDict(extra="forbid")
    chunk_size: int = Field(256 * 1024, gt=0, description="Uncompressed bytes per MCAP chunk (smaller loses less on a crash).")
    chunk_seconds: float = Field(1.0, gt=0, description="Close a chunk once it spans this much log time.")
    fsync: bool = Field(False, description="fsync after every chunk (survives power loss, costs I/O).")
