"""A USV killed mid-run and restarted with its own recording ends where an uninterrupted run ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.pipeline import UsvPipeline
from tools.config import WaterlineConfig
from tools.live_run import resume_from


def _usv_units(mission: Path, cfg: WaterlineConfig) -> tuple[list[RawMessage], ReplaySource]:
    """What the USV's recorder would hold: its own sensors plus the AUV frames it received."""
    src = ReplaySource([mission])
    auv = AuvPipeline("auv1", 1, src.info, cfg.auv, cfg.frames)
    units = []
    for msg in src:
        if msg.robot == "usv":
            units.append(msg)
        else:
            units += [RawMessage("/usv/modem/rx", f.data, f.log_time + 500_000_000) for f in auv.process(msg)]
    units.sort(key=lambda m: m.log_time)
    return units, src


def _final(pipe: UsvPipeline) -> tuple[int, dict[str, int], np.ndarray]:
    pipe.finish()
    est = pipe.graph.estimate()
    return len(pipe.lidar.keyframes), dict(pipe.auvs.stats.messages), est["usv"].pose


def test_restarted_usv_resumes_from_its_own_recording(short_mission: Path, tmp_path: Path) -> None:
    cfg = WaterlineConfig()
    units, src = _usv_units(short_mission, cfg)
    ids = {1: "auv1"}
    whole = UsvPipeline("usv", src.info, cfg.usv, cfg.frames, ids)
    for m in units:
        whole.process(m)
    expected = _final(whole)

    cut = len(units) // 2
    rec_path = tmp_path / "usv_before_kill.mcap"
    with Recorder(rec_path, {"usv": "usv"}, {k: v for k, v in src.info.extrinsics.items() if k.startswith("usv.")}) as rec:
        for m in units[:cut]:
            rec.write(m)
    restarted = UsvPipeline("usv", src.info, cfg.usv, cfg.frames, ids)
    assert resume_from(restarted, [rec_path]) == cut
    for m in units[cut:]:
        restarted.process(m)
    got = _final(restarted)
    assert got[0] == expected[0] and got[1] == expected[1]
    np.testing.assert_allclose(got[2], expected[2], atol=1e-6)
    assert expected[0] >= 2
