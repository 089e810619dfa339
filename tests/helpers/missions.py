"""Simulated missions and link settings shared by several test modules."""

from __future__ import annotations

from dataclasses import dataclass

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
