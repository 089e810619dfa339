"""``replay --link``: a USV's own recording replays with the modem frames it heard, at their log times."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.pipeline import UsvPipeline
from protocol.errors import WaterlineError
from tools.config import WaterlineConfig
from tools.mission_replay import run_replay


@pytest.fixture(scope="module")
def usv_recording(short_mission: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[RawMessage]]:
    """What ``usv run --record`` keeps: the USV's sensors and the AUV frames its modem heard (0.5 s late)."""
    cfg = WaterlineConfig()
    src = ReplaySource([short_mission])
    auv = AuvPipeline("auv1", 1, src.info, cfg.auv, cfg.frames)
    units: list[RawMessage] = []
    for msg in src:
        if msg.robot == "usv":
            units.append(msg)
        else:
            units += [RawMessage("/usv/modem/rx", f.data, f.log_time + 500_000_000) for f in auv.process(msg)]
    units.sort(key=lambda m: m.log_time)
    path = tmp_path_factory.mktemp("usv_rec") / "usv.mcap"
    with Recorder(path, {"usv": "usv", "auv1": "auv"}, {k: v for k, v in src.info.extrinsics.items() if k.startswith("usv.")}) as rec:
        for m in units:
            rec.write(m)
    return path, units


def test_recorded_frames_replay_as_if_fed_directly(usv_recording: tuple[Path, list[RawMessage]], tmp_path: Path) -> None:
    path, units = usv_recording
    cfg = WaterlineConfig()
    direct = UsvPipeline("usv", ReplaySource([path]).info, cfg.usv, cfg.frames, {1: "auv1"})
    for m in units:
        direct.process(m)
    direct.finish()
    expected = direct.result()
    assert sum(expected.chains.messages.values()) > 0

    res = run_replay([path], tmp_path / "out", cfg)  # auto: the file holds /usv/modem/rx
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["link_source"] == "recorded"
    assert res.result.chains.messages == expected.chains.messages
    assert set(res.result.estimate) == set(expected.estimate)
    for robot, tr in expected.estimate.items():
        np.testing.assert_array_equal(res.result.estimate[robot].stamp, tr.stamp)
        np.testing.assert_allclose(res.result.estimate[robot].pose, tr.pose, atol=1e-9)
    assert metrics["auvs"]["auv1"]["keyframes_received"] == len(expected.auv_keyframes["auv1"])


def test_simulated_link_ignores_recorded_frames(usv_recording: tuple[Path, list[RawMessage]], tmp_path: Path) -> None:
    path, _ = usv_recording
    res = run_replay([path], tmp_path / "out", WaterlineConfig(), link="simulated")
    assert res.metrics["link_source"] == "simulated"
    assert sum(res.result.chains.messages.values()) == 0  # no AUV sensors here to simulate a link from


def test_recorded_link_needs_recorded_frames(short_mission: Path, tmp_path: Path) -> None:
    with pytest.raises(WaterlineError, match="modem/rx"):
        run_replay([short_mission], tmp_path / "out", WaterlineConfig(), link="recorded")
