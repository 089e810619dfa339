"""A replay's AUV halves in a child process: the same results as inline, errors reported, the child reaped."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from protocol.errors import WaterlineError
from tools.auv_halves import PROCESS_NAME, AuvHalves
from tools.config import WaterlineConfig
from tools.mission_replay import run_replay
from tools.sim.cli import sim
from tools.sim.config import SimConfig


def _config(auv_halves: str) -> WaterlineConfig:
    cfg = WaterlineConfig()
    odometry = cfg.usv.odometry.model_copy(update={"max_num_threads": 1})  # KISS-ICP's sums in one order
    return cfg.model_copy(
        update={
            "usv": cfg.usv.model_copy(update={"odometry": odometry}),
            "replay": cfg.replay.model_copy(update={"auv_halves": auv_halves}),
        }
    )


@pytest.mark.slow
def test_the_auv_halves_in_a_process_give_the_inline_results(tmp_path: Path) -> None:
    """A field mission with robot clocks and two AUVs on the simulated channel: every frame reaches the channel
    at the same time with the same range, so the USV hears the same and the outputs are the same."""
    mission = sim("harbor", 6, 14, 2, tmp_path / "m.mcap", cfg=SimConfig(realism="field"))[0]
    inline = run_replay([mission], tmp_path / "inline", _config("inline"))
    process = run_replay([mission], tmp_path / "process", _config("process"))
    assert not inline.auv_pipes.keys() - process.auv_pipes.keys() and len(inline.auv_pipes) == 2
    for robot, pipe in inline.auv_pipes.items():
        other = process.auv_pipes[robot]
        assert pipe.stats.units == other.stats.units and sum(pipe.stats.units.values()) > 0
        assert pipe.stats.frames_sent == other.stats.frames_sent > 0
        np.testing.assert_array_equal(pipe.trajectory().se2, other.trajectory().se2)
    for robot, tr in inline.trajectories.items():
        np.testing.assert_array_equal(tr.se2, process.trajectories[robot].se2)
    skip = {"wall_s", "realtime_factor", "timings", "keyframe_latency_ms"}
    a, b = ({k: v for k, v in r.metrics.items() if k not in skip} for r in (inline, process))
    assert a == b
    assert any(auv["link"]["delivered"] for auv in a["auvs"].values())
    for name in ("closures.json", "revisit_closures.json"):
        assert json.loads((tmp_path / "inline" / name).read_text()) == json.loads((tmp_path / "process" / name).read_text())


def test_a_failing_child_is_a_clear_error(tmp_path: Path) -> None:
    halves = AuvHalves([tmp_path / "gone.mcap"], WaterlineConfig(), {"auv1": 1}, truth=False)
    try:
        with pytest.raises(WaterlineError, match="AUV halves failed in their process") as err:
            list(halves.items())
        assert "gone.mcap" in str(err.value)
    finally:
        halves.close()
    assert not halves._proc.is_alive()


def test_a_run_that_stops_early_stops_the_child(short_mission: Path) -> None:
    halves = AuvHalves([short_mission], WaterlineConfig(), {"auv1": 1}, truth=True)
    try:
        kind, key, _ = next(iter(halves.items()))
        assert kind in ("frame", "truth") and key[1] >= 0
    finally:
        halves.close()
    assert not halves._proc.is_alive() and halves._proc.exitcode is not None


def test_the_child_s_log_reaches_the_parent_s_loggers(short_mission: Path, tmp_path: Path, caplog) -> None:
    """A truncated recording: the child's reader warns of it, and the warning is the parent's to print."""
    cut = tmp_path / "cut.mcap"
    data = short_mission.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    halves = AuvHalves([cut], WaterlineConfig(), {"auv1": 1}, truth=False)
    try:
        with caplog.at_level(logging.WARNING):
            assert any(kind == "frame" for kind, _, _ in halves.items())
    finally:
        halves.close()
    mine = [r for r in caplog.records if r.processName == PROCESS_NAME]
    assert any("truncated" in r.getMessage() and r.name == "drivers.replay" for r in mine), caplog.text
