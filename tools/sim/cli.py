"""``waterline sim``: write a simulated mission recording (the command ``tools/cli.py`` registers)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from tools.clocks import CLOCK_OFFSETS_METADATA
from tools.sim.config import SimConfig
from tools.sim.encode import GroundTruth, to_raw_messages
from tools.sim.mission import mission_info, simulate


def sim(
    env: str,
    seed: int = 0,
    duration: float = 300.0,
    auvs: int = 2,
    out: Path = Path("mission.mcap"),
    split: bool = False,
    cfg: SimConfig | None = None,
    progress: Callable[[float], None] | None = None,
) -> list[Path]:
    """Simulate a mission in ENV (bridge, waterfront or harbor) and write it as a raw-sensor MCAP recording.

    With --split, one file per robot (OUT's stem + _<robot>.mcap), as each vehicle records on board.
    """
    from drivers.record import Recorder

    cfg = cfg or SimConfig()
    info = mission_info(env, seed, auvs, cfg)
    robots = list(info.robots) if split else [None]
    paths = [out.with_name(f"{out.stem}_{r}{out.suffix}") if r else out for r in robots]
    recs = {}
    for r, p in zip(robots, paths, strict=True):
        roles = {r: info.robots[r]} if r else dict(info.robots)
        ext = {k: v for k, v in info.extrinsics.items() if r is None or k.startswith(f"{r}.")}
        clocks = {k: v for k, v in info.clocks.metadata().items() if r is None or k == r}
        recs[r] = Recorder(p, roles, ext, extra_metadata={CLOCK_OFFSETS_METADATA: clocks} if clocks else None)
    try:
        for unit in to_raw_messages(simulate(env, seed, duration, auvs, cfg, info=info), info):
            robot = unit.robot
            rec = recs[robot if split else None]
            if progress is not None and isinstance(unit, GroundTruth):
                progress(info.clocks.to_reference(unit.robot, unit.t_ns * 1e-9) - info.start_time_unix)
            if isinstance(unit, GroundTruth):
                rec.write_ground_truth(unit.robot, unit.t_ns, unit.xyz, unit.quat_xyzw)
            else:
                rec.write(unit)
    finally:
        for rec in recs.values():
            rec.close()
    return paths
