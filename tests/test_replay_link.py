"""``replay --link``: a USV's own recording replays with the modem frames it heard, at their log times."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_usv.outputs import read_tum
from onboard_usv.pipeline import UsvPipeline
from protocol.errors import WaterlineError
from tests.helpers.missions import usv_units
from tools.config import WaterlineConfig
from tools.live_run import run_usv
from tools.mission_replay import run_replay
from tools.play import Player, targets_from_config


@pytest.fixture(scope="module")
def usv_recording(short_mission: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[RawMessage]]:
    """What ``usv run --record`` keeps: the USV's sensors and the AUV frames its modem heard (0.5 s late)."""
    units, src = usv_units(short_mission, WaterlineConfig())
    path = tmp_path_factory.mktemp("usv_rec") / "usv.mcap"
    with Recorder(
        path, {"usv": "usv", "auv1": "auv"}, {k: v for k, v in src.info.extrinsics.items() if k.startswith("usv.")}
    ) as rec:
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
        np.testing.assert_allclose(res.result.estimate[robot].se2, tr.se2, atol=1e-9)
    assert metrics["auvs"]["auv1"]["keyframes_received"] == len(expected.auv_keyframes["auv1"])


def test_simulated_link_ignores_recorded_frames(usv_recording: tuple[Path, list[RawMessage]], tmp_path: Path) -> None:
    path, _ = usv_recording
    res = run_replay([path], tmp_path / "out", WaterlineConfig(), link="simulated")
    assert res.metrics["link_source"] == "simulated"
    assert sum(res.result.chains.messages.values()) == 0  # no AUV sensors here to simulate a link from


def test_recorded_link_needs_recorded_frames(short_mission: Path, tmp_path: Path) -> None:
    with pytest.raises(WaterlineError, match="modem/rx"):
        run_replay([short_mission], tmp_path / "out", WaterlineConfig(), link="recorded")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_usv_run_recording_made_from_play_replays_with_its_recorded_link(
    usv_recording: tuple[Path, list[RawMessage]], tmp_path: Path
) -> None:
    """play (VLP-32C on UDP, VN-100 on a pty, modem frames on UDP) -> ``usv run --record --out`` -> replay of
    that recording alone: the recorded link, and the live run's estimate."""
    path, _ = usv_recording
    ext = {k.split(".")[1]: e.format() for k, e in ReplaySource([path]).info.extrinsics.items()}
    live_section = {
        "idle_timeout_s": 1.5,
        "robots": {
            "usv": {
                "velodyne": {"host": "127.0.0.1", "port": _free_udp_port()},
                "imu": {"port": str(tmp_path / "usv_imu"), "binary_fields": [], "ascii_off": False},
                "modem": {"transport": "udp", "listen_host": "127.0.0.1", "listen_port": _free_udp_port()},
                "extrinsics": ext,
            }
        },
    }
    cfg = WaterlineConfig.model_validate({"live": live_section, "team": {"robot_ids": {"auv1": 1}}})
    player = Player([path], {"usv": targets_from_config(cfg.live, "usv")})
    ready, result = threading.Event(), {}

    def usv_run() -> None:
        result.update(
            run_usv(
                cfg,
                cfg.live,
                "usv",
                record=tmp_path / "live_usv.mcap",
                out_dir=tmp_path / "live_out",
                duration_s=60.0,
                ready=lambda _: ready.set(),
            )
        )

    worker = threading.Thread(target=usv_run, daemon=True)
    try:
        worker.start()
        assert ready.wait(30)
        player.run(wait_s=0.0)
        worker.join(timeout=90)
    finally:
        player.close()
    assert not worker.is_alive() and result["messages"]["auv1"] > 0
    live_metrics = json.loads((tmp_path / "live_out" / "metrics.json").read_text())

    res = run_replay(
        [tmp_path / "live_usv.mcap"],
        tmp_path / "replay_out",
        WaterlineConfig.model_validate({"team": {"robot_ids": {"auv1": 1}}}),
    )
    assert res.metrics["link_source"] == "recorded"
    assert res.metrics["messages_received"] == live_metrics["messages_received"] == result["messages"]
    assert res.metrics["keyframes"] == live_metrics["keyframes"]
    for robot in res.trajectories:
        live_tum = read_tum(tmp_path / "live_out" / "trajectories" / f"{robot}.tum")
        mine = res.trajectories[robot]
        np.testing.assert_allclose(
            np.column_stack([mine.stamp, mine.se2]), np.column_stack([live_tum.stamp, live_tum.se2]), atol=1e-6
        )
