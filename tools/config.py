"""One YAML file holds every parameter of every stage: the sections below, each owned by its package."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from drivers.config import RecordingConfig
from drivers.live_config import LiveConfig
from onboard_auv.config import AuvConfig
from onboard_usv.config import UsvConfig
from protocol.config import FrameConfig
from protocol.errors import ConfigError
from tools.link_config import LinkConfig
from tools.sim.config import SimConfig


class TeamConfig(BaseModel):
    """Who is who on the acoustic link."""

    model_config = ConfigDict(extra="forbid")
    robot_ids: dict[str, int] = Field(
        default_factory=dict, description="Modem id per AUV (1..255); default: the number in its name, e.g. auv2 -> 2."
    )


class ReplayConfig(BaseModel):
    """How ``waterline replay`` simulates what is not in the recording."""

    model_config = ConfigDict(extra="forbid")
    link: LinkConfig = Field(default_factory=LinkConfig)
    seed: int = Field(0, description="Seed of the simulated link's randomness.")
    single_robot_baseline: bool = Field(
        True, description="Also run single-robot sonar SLAM per AUV (baselines/<robot>.single_robot.tum)."
    )
    follow_s: float = Field(
        0.0,
        ge=0.0,
        description="Replay recordings that are still being written (a recorder or `waterline sim` at work): wait for "
        "each new chunk, and end at the footer or once a file has not grown for this many seconds (0 = off).",
    )
    auv_halves: Literal["process", "inline"] = Field(
        "process",
        description="Where a replay runs the AUV halves of recordings with robot clocks: in a child process beside "
        "the USV half (one more core, the same results) or inline in one process. Recordings on one clock run inline.",
    )
    lidar_front_end: Literal["process", "inline"] = Field(
        "process",
        description="Where a replay runs the USV's LiDAR front end (packets -> KISS-ICP -> keyframes) for recordings with "
        "robot clocks: in a child process beside the rest of the USV half (the same keyframes at the same points of the "
        "run) or inline. Recordings on one clock run inline.",
    )


class OutputsConfig(BaseModel):
    """What the results written under an output folder look like."""

    model_config = ConfigDict(extra="forbid")
    lidar_map_voxel_m: float = Field(0.3, gt=0, description="Voxel size of the merged LiDAR map in map.png and results.mcap (m).")
    sonar_map_voxel_m: float = Field(0.2, gt=0, description="Voxel size of each AUV's sonar map in map.png and results.mcap (m).")
    snapshot_s: float = Field(
        5.0,
        ge=0.5,
        le=3600.0,
        description="Log time between snapshots of the growing estimate (paths, maps, closures, statistics) in "
        "results.mcap and the live view (s); the final state is always written at the end.",
    )
    snapshot_poses: int = Field(
        1000,
        ge=1,
        le=1_000_000,
        description="A snapshot redraws every path and map, so its cost grows with the estimate: past this many keyframe "
        "poses (all robots) the next snapshot comes snapshot_s x poses / snapshot_poses later, and a long mission's "
        "snapshots cost no more per second of mission than those of one this size (a 300 s mission with 2 AUVs has "
        "about 250 poses).",
    )


class WaterlineConfig(BaseModel):
    """Every parameter of waterline."""

    model_config = ConfigDict(extra="forbid")
    recording: RecordingConfig = Field(default_factory=RecordingConfig)
    team: TeamConfig = Field(default_factory=TeamConfig)
    frames: FrameConfig = Field(default_factory=FrameConfig)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    outputs: OutputsConfig = Field(default_factory=OutputsConfig)
    auv: AuvConfig = Field(default_factory=AuvConfig)
    usv: UsvConfig = Field(default_factory=UsvConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    live: LiveConfig = Field(default_factory=LiveConfig)


def load_config(path: Path | None) -> WaterlineConfig:
    """Load and validate a YAML config; ``None`` gives the defaults."""
    if path is None:
        return WaterlineConfig()
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    try:
        return WaterlineConfig.model_validate(data)
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"{path}: {where}: {first['msg']} ({e.error_count()} problem(s))") from None


def dump_config(cfg: WaterlineConfig) -> str:
    """YAML text of a configuration."""
    data: dict[str, Any] = cfg.model_dump(mode="json")
    return yaml.safe_dump(data, sort_keys=False)


def dump_defaults() -> str:
    """YAML text of the default configuration, every parameter included."""
    return "# waterline configuration: every parameter with its default (waterline config dump)\n" + dump_config(
        WaterlineConfig()
    )
