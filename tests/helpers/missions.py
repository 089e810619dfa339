"""Simulated missions and link settings shared by several test modules."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from tools.config import WaterlineConfig

# what a replay (or `usv run --out`) of a one-AUV mission writes, at least
REPLAY_OUTPUTS = (
    "metrics.json",
    "closures.json",
    "inter_auv_closures.json",
    "revisit_closures.json",
    "map.png",
    "results.mcap",
    "trajectories/usv.tum",
    "trajectories/auv1.tum",
    "baselines/auv1.dead_reckoning.tum",
)

# a lossy, duplicating, reordering and corrupting acoustic link (``replay.link`` overrides)
FAULTS = {"loss": 0.3, "dup": 0.1, "reorder": 0.1, "bitflip": 0.1}


@dataclass(frozen=True, slots=True)
class SimMission:
    """The arguments of ``tools.sim.cli.sim`` for one simulated mission."""

    env: str
    seed: int
    duration_s: float
    auvs: int

    def file_name(self) -> str:
        return f"{self.env}_seed{self.seed}_{self.duration_s:.0f}s_{self.auvs}auv.mcap"


# harbour, seed 0, 90 s, one AUV: it passes the quay the USV scans and merges after about 80 s
MERGING_MISSION = SimMission("harbor", 0, 90.0, 1)


def merging_config() -> WaterlineConfig:
    """The config the merging mission is replayed with: the defaults, except that every source submap counts as
    independent evidence (``pcm.min_independent_submaps`` 1). The AUV's 15 keyframes over 90 s lie within one
    sonar window, so no two of its submaps are disjoint and the default rule could not merge it there. No
    single-robot baseline (the tests do not read it)."""
    cfg = WaterlineConfig()
    usv = cfg.usv.model_copy(update={"pcm": cfg.usv.pcm.model_copy(update={"min_independent_submaps": 1})})
    return cfg.model_copy(update={"usv": usv, "replay": cfg.replay.model_copy(update={"single_robot_baseline": False})})


def usv_units(mission: Path, cfg: WaterlineConfig, delay_ns: int = 500_000_000) -> tuple[list[RawMessage], ReplaySource]:
    """What the USV's recorder would hold of a one-AUV mission of one clock: its own sensors plus the frames
    the AUV's pipeline sends, heard ``delay_ns`` later as ``/usv/modem/rx``; in log-time order."""
    src = ReplaySource([mission])
    auv = AuvPipeline("auv1", 1, src.info, cfg.auv, cfg.frames)
    units: list[RawMessage] = []
    for msg in src:
        if msg.robot == "usv":
            units.append(msg)
        else:
            units += [RawMessage("/usv/modem/rx", f.data, f.log_time + delay_ns) for f in auv.process(msg)]
    units.sort(key=lambda m: m.log_time)
    return units, src
