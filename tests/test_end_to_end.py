"""A short simulated mission, end to end: sim -> contract check -> real decoders -> replay -> outputs -> eval."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from drivers.replay import ReplaySource
from onboard_usv.outputs import read_tum
from tests.contract.check_recording import main as check_recording
from tests.helpers.missions import REPLAY_OUTPUTS
from tools.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def mission(short_mission: Path) -> Path:
    return short_mission


def test_sim_mission_follows_the_contract_and_decodes(mission: Path) -> None:
    assert check_recording([str(mission)]) == 0
    src = ReplaySource([mission])
    assert src.info.roles == {"usv": "usv", "auv1": "auv"}
    counts = src.topic_counts()
    assert counts["/usv/velodyne/packets"] > 4 * 1400
    for sensor, topic in (
        ("velodyne", "/usv/velodyne/packets"),
        ("oculus", "/auv1/oculus/raw"),
        ("dvl", "/auv1/dvl/raw"),
        ("imu", "/auv1/imu/raw"),
        ("mavlink", "/auv1/mavlink/raw"),
    ):
        r = runner.invoke(app, ["decode", sensor, str(mission), "--topic", topic])
        assert r.exit_code == 0, r.output
        summary = json.loads(r.stdout.splitlines()[-1])["summary"]
        assert summary["rejected"] == 0 and summary["decoded"] == counts[topic], (sensor, summary)


def test_replay_writes_every_output_and_eval_runs(mission: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = runner.invoke(app, ["replay", str(mission), "--out", str(out)])
    assert r.exit_code == 0, r.output
    for name in REPLAY_OUTPUTS:
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["keyframes"]["usv"] >= 1 and metrics["scans"] >= 30
    assert metrics["auvs"]["auv1"]["keyframes_sent"] == metrics["auvs"]["auv1"]["keyframes_received"] >= 1
    usv = read_tum(out / "trajectories" / "usv.tum")
    assert len(usv) == metrics["keyframes"]["usv"] and np.isfinite(usv.se2).all()
    r = runner.invoke(app, ["eval", str(out), str(mission)])
    assert r.exit_code == 0, r.output
    ev = json.loads((out / "eval.json").read_text())
    # the USV's own LiDAR odometry over 4 s is accurate to well under a metre
    assert ev["multi_robot"]["usv"]["usv_aligned"]["rmse"] < 0.5
    # dead reckoning over 4 s is accurate to a few centimetres
    assert ev["dead_reckoning"]["auv1"]["self_aligned"]["rmse"] < 0.2
    # every output folder says what made it
    made = json.loads((out / "waterline.json").read_text())
    assert set(made) == {"replay", "eval"} and made["replay"]["inputs"][0]["bytes"] == mission.stat().st_size
    assert (out / "config.yaml").is_file() and (out / "truth" / "auv1.tum").is_file() and (out / "eval_auv1_error.png").is_file()


@pytest.mark.slow
def test_split_mission_one_file_per_robot_replays_as_one(tmp_path: Path) -> None:
    out = tmp_path / "m.mcap"
    r = runner.invoke(app, ["sim", "waterfront", "--seed", "4", "--duration", "2", "--auvs", "1", "--out", str(out), "--split"])
    assert r.exit_code == 0, r.output
    files = [tmp_path / "m_usv.mcap", tmp_path / "m_auv1.mcap"]
    assert all(f.is_file() for f in files) and check_recording([str(f) for f in files]) == 0
    assert ReplaySource([files[0]]).info.roles == {"usv": "usv"}
    src = ReplaySource(files)
    assert src.info.roles == {"usv": "usv", "auv1": "auv"}
    times = [m.log_time for m in src]
    assert times == sorted(times) and len(times) > 2800
    r = runner.invoke(app, ["replay", *map(str, files), "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "trajectories" / "usv.tum").is_file()
