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
from tools.clocks import CLOCK_OFFSETS_METADATA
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


@pytest.mark.slow
def test_a_recording_with_robot_clocks_replays_its_recorded_link_beside_the_lidar_front_end_s_process(
    usv_recording: tuple[Path, list[RawMessage]], tmp_path: Path
) -> None:
    """With ``waterline.clock_offsets`` the LiDAR front end runs in a child process, and the rest of the USV half
    reads the USV's received frames only: they reach it at their log times among the keyframes, as inline."""
    path, units = usv_recording
    clocked = tmp_path / "clocked.mcap"
    src = ReplaySource([path])
    with Recorder(
        clocked, {"usv": "usv", "auv1": "auv"}, src.info.extrinsics, extra_metadata={CLOCK_OFFSETS_METADATA: {"usv": "0.0 0.0"}}
    ) as rec:
        for m in units:
            rec.write(m)
    outs = {}
    for mode in ("inline", "process"):
        cfg = WaterlineConfig()
        cfg = cfg.model_copy(update={"replay": cfg.replay.model_copy(update={"lidar_front_end": mode})})
        outs[mode] = run_replay([clocked], tmp_path / mode, cfg)
    inline, process = outs["inline"].result, outs["process"].result
    assert outs["process"].metrics["link_source"] == "recorded" and sum(inline.chains.messages.values()) > 0
    assert process.chains.messages == inline.chains.messages and process.frames == inline.frames
    assert [k.stamp for k in process.usv_keyframes] == [k.stamp for k in inline.usv_keyframes] and process.scans == inline.scans
    for robot, tr in inline.estimate.items():
        np.testing.assert_allclose(process.estimate[robot].se2, tr.se2, atol=1e-6)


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


@pytest.mark.slow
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


def test_simulated_frames_travel_the_true_range(short_mission: Path) -> None:
    """The replay's channel delays each frame by the AUV-USV range of the ground truth over the speed of sound."""
    from tools.link import SharedChannel
    from tools.mission_replay import SimulatedChannel, TruthRanges, clock_model

    clocks = clock_model(ReplaySource([short_mission]).files)
    ranges = TruthRanges("usv", clocks, keep=10**6)
    assert ranges("auv1", 0.0) is None  # nothing read yet
    src = ReplaySource([short_mission], truth=ranges.add)
    assert all(not m.channel.endswith("ground_truth") for m in src)  # the truth reaches the sink, never the units
    assert ranges("auv2", 0.0) is None  # no truth for it: the channel's fixed latency

    def on_reference(robot: str, t_ns: int) -> float:
        return t_ns * 1e-9 if clocks is None else clocks.to_reference(robot, t_ns * 1e-9)

    truth = src.ground_truths(["usv", "auv1"])
    mid = truth["usv"][len(truth["usv"]) // 2]
    t_ref = on_reference("usv", mid.t_ns)
    auv_t = np.array([on_reference("auv1", g.t_ns) for g in truth["auv1"]])
    auv_xyz = np.array([g.xyz for g in truth["auv1"]])
    auv_at = [np.interp(t_ref, auv_t, auv_xyz[:, k]) for k in range(3)]
    assert ranges("auv1", t_ref) == pytest.approx(float(np.linalg.norm(np.subtract(auv_at, mid.xyz))), abs=1e-6)

    cfg = WaterlineConfig().replay.link.model_copy(
        update={"loss": 0.0, "loss_range_m": 0.0, "dup": 0.0, "reorder": 0.0, "bitflip": 0.0}
    )
    arrivals = []
    for metres in (150.0, 1500.0):
        channel = SharedChannel(cfg, ["auv1"], np.random.default_rng(0))
        link = SimulatedChannel("usv", channel, None, lambda robot, t, m=metres: m)
        link.write(RawMessage("/auv1/modem/tx", b"x" * 64, 1_000_000_000))
        (rx,) = link.due(None)
        arrivals.append(rx.log_time * 1e-9)
    assert arrivals[1] - arrivals[0] == pytest.approx(1350.0 / cfg.sound_speed_mps)


def test_truth_ranges_interpolate_the_poses_read_so_far() -> None:
    """Ranges come from the poses passed so far: interpolated between them, the newest held beyond, the oldest
    forgotten past ``keep``."""
    from drivers.replay import GroundTruthPose
    from tools.mission_replay import TruthRanges

    ranges = TruthRanges("usv", None, keep=3)
    ranges.add("usv", GroundTruthPose(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    assert ranges("auv1", 0.0) is None  # the AUV's truth not read yet
    for k in range(5):  # the AUV moves 10 m/s along x from x = 100 m
        ranges.add("auv1", GroundTruthPose(k * 1_000_000_000, (100.0 + 10.0 * k, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    assert ranges("auv1", 3.5) == pytest.approx(135.0)
    assert ranges("auv1", 9.0) == pytest.approx(140.0)  # beyond the newest: held
    assert ranges("auv1", 0.5) == pytest.approx(120.0)  # before the three kept: the oldest kept, at 2 s
