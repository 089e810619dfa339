"""The live side end to end on one machine: play -> sockets and ptys -> LiveSource -> record / auv run / usv run.

Over loopback UDP/TCP and pseudo-terminal pairs, on free ports, with timeouts so nothing hangs.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from drivers.live import LiveSource
from drivers.live_config import LiveConfig, ModemEndpoint
from drivers.mavlink_depth import TlogReader
from drivers.modem import ModemFramer, ModemSink
from drivers.pcap import read_udp
from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RawMessage
from drivers.vectornav import VectorNavFramer
from protocol.config import FrameConfig
from protocol.frames import Reassembler, fragment
from protocol.message import decode_message
from tests.contract.check_recording import main as check_recording
from tests.helpers.live import ROOT, Cli, free_port, mission_live, units_by_topic, write_config
from tests.helpers.missions import REPLAY_OUTPUTS
from tools.cli import app
from tools.play import Player, targets_from_config

REAL = Path(__file__).parent / "data" / "real"
T0 = 1_765_000_000_000_000_000


# ---------------------------------------------------------------------------------------------- real units


def real_recording(path: Path) -> dict[str, list[bytes]]:
    """A recording of real captured units: Oculus ping, DVL records (one broken), VN-100, ArduSub MAVLink, VLP-32C."""
    vn = VectorNavFramer().feed((REAL / "vn100_binary_F00294.bin").read_bytes())
    units = {
        "/auv1/oculus/raw": [(REAL / "oculus_one_ping_8bit.raw").read_bytes()] * 2,
        "/auv1/dvl/raw": [
            (REAL / "nortek_dvl_df21_pass.bin").read_bytes(),
            (REAL / "nortek_dvl_df21_fail.bin").read_bytes(),
            (REAL / "nortek_dvl_df21_pass.bin").read_bytes(),
        ],
        "/auv1/imu/raw": vn,
        "/auv1/mavlink/raw": [r.frame for _, r in zip(range(200), TlogReader(REAL / "ardusub_small.tlog"))],
        "/usv/velodyne/packets": [d for _, _, d in read_udp(REAL / "vlp32c_nebula_5scans.pcap", {2368})][:300],
        "/usv/imu/raw": vn[:50],
    }
    with Recorder(path, {"usv": "usv", "auv1": "auv"}) as rec:
        for topic, us in units.items():
            for i, u in enumerate(us):  # spread over 1.2 s
                rec.write(RawMessage(topic, u, T0 + int(1.2e9 * i / len(us))))
    return units


@pytest.mark.slow
def test_play_record_gives_the_same_units_byte_exact(tmp_path: Path) -> None:
    """play -> UDP, TCP, ptys -> `waterline record` (stopped by SIGTERM) and an in-process recorder: same bytes."""
    src = tmp_path / "real.mcap"
    sent = real_recording(src)
    tcp = free_port(socket.SOCK_STREAM)
    live = {
        "robots": {
            "auv1": {
                "oculus": {"host": "127.0.0.1", "port": tcp},
                "dvl": {"transport": "serial", "serial_port": str(tmp_path / "auv1_dvl")},
                "imu": {"port": str(tmp_path / "auv1_imu")},  # default: configures binary output (the player acks)
                "mavlink": {"connection": f"udpin:127.0.0.1:{free_port()}"},
                "extrinsics": {"dvl": "0.2 0 -0.2 3.141592653589793 0 0"},
            },
            "usv": {
                "velodyne": {"host": "127.0.0.1", "port": free_port()},
                "imu": {"port": str(tmp_path / "usv_imu"), "binary_fields": [], "ascii_off": False},
            },
        }
    }
    cfg_path = write_config(tmp_path / "live.yaml", live)
    lc = LiveConfig.model_validate(live)
    player = Player([src], {r: targets_from_config(lc, r) for r in ("auv1", "usv")})
    try:
        assert {t: e.split()[0] for t, e in player.endpoints().items()} == {
            "/auv1/oculus/raw": "tcp",
            "/auv1/dvl/raw": "pty",
            "/auv1/imu/raw": "pty",
            "/auv1/mavlink/raw": "udp",
            "/usv/velodyne/packets": "udp",
            "/usv/imu/raw": "pty",
        }
        rec = Cli("record", "--config", str(cfg_path), "--out", str(tmp_path / "auv1.mcap"), "--robot", "auv1", "--role", "auv")
        usv_src = LiveSource(lc, {"usv": "usv"}, 64)
        assert rec.wait_ready()["topics"] == ["/auv1/oculus/raw", "/auv1/dvl/raw", "/auv1/imu/raw", "/auv1/mavlink/raw"]
        got_usv: list[RawMessage] = []
        t = threading.Thread(target=lambda: got_usv.extend(usv_src))
        t.start()
        stats = player.run(wait_s=10.0)
        assert all(v == 0 for v in stats.dropped.values()), stats
        deadline = time.monotonic() + 10
        while len(got_usv) < 350 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        rec.proc.send_signal(signal.SIGTERM)
        res = rec.result()
        usv_src.close()
        t.join(5)
    finally:
        player.close()
    out = tmp_path / "auv1.mcap"
    assert check_recording([str(out)]) == 0  # closed cleanly: summary, contract
    got = units_by_topic(out)
    broken = sent["/auv1/dvl/raw"][1]
    for topic in ("/auv1/oculus/raw", "/auv1/mavlink/raw"):
        assert got[topic] == sent[topic], topic
    acks = got["/auv1/imu/raw"][: -len(sent["/auv1/imu/raw"])]  # the VN-100's replies to the configuration commands
    assert got["/auv1/imu/raw"][len(acks) :] == sent["/auv1/imu/raw"]
    assert [a[:9] for a in acks] == [b"$VNWRG,06", b"$VNWRG,75"]
    assert got["/auv1/dvl/raw"] == [u for u in sent["/auv1/dvl/raw"] if u != broken]
    assert res["topics"]["/auv1/dvl/raw"]["parser"]["rejected"] == 1
    assert ReplaySource([out]).info.extrinsic("auv1", "dvl").roll == pytest.approx(3.141592653589793)
    by = {}
    for m in got_usv:
        by.setdefault(m.topic, []).append(m.data)
    assert by == {"/usv/velodyne/packets": sent["/usv/velodyne/packets"], "/usv/imu/raw": sent["/usv/imu/raw"]}
    times = [m.log_time for m in got_usv]
    assert times == sorted(times) and abs(times[0] - time.time_ns()) < 60e9  # host receive time, in order


@pytest.mark.slow
def test_waterline_play_cli_and_a_killed_recorder_keeps_complete_chunks(tmp_path: Path) -> None:
    """`waterline play --config` to a `waterline record` that is SIGKILLed: every complete chunk survives."""
    src = tmp_path / "real.mcap"
    sent = real_recording(src)
    live = {
        "robots": {
            "usv": {
                "velodyne": {"host": "127.0.0.1", "port": free_port()},
                "imu": {"port": str(tmp_path / "usv_imu"), "binary_fields": [], "ascii_off": False},
            }
        }
    }
    cfg = tmp_path / "live.yaml"
    cfg.write_text(yaml.safe_dump({"live": live, "recording": {"chunk_seconds": 0.1}}))
    play = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "play", str(src), "--config", str(cfg), "--robot", "usv", "--speed", "2", "--hold"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert play.stdout is not None
    endpoints = json.loads(play.stdout.readline())["endpoints"]  # printed once the ptys exist
    assert endpoints["/usv/imu/raw"].startswith("pty /dev/pts/") and str(tmp_path / "usv_imu") in endpoints["/usv/imu/raw"]
    rec = Cli("record", "--config", str(cfg), "--out", str(tmp_path / "usv.mcap"), "--robot", "usv", "--role", "usv")
    rec.wait_ready()
    play.send_signal(signal.SIGUSR1)
    out, err = play.communicate(timeout=30)
    assert play.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["sent"] == {"/usv/velodyne/packets": 300, "/usv/imu/raw": 50}
    time.sleep(0.5)
    rec.proc.kill()
    rec.proc.wait(10)
    rs = ReplaySource([tmp_path / "usv.mcap"])
    assert not rs.reports[0].complete  # no summary: recovered from the chunks
    got = units_by_topic(tmp_path / "usv.mcap")
    for topic, units in got.items():
        assert units == sent[topic][: len(units)], topic
    assert len(got["/usv/velodyne/packets"]) >= 200  # chunks close every 0.1 s of log time


def test_modem_sink_and_rx_over_a_pty_and_udp(tmp_path: Path) -> None:
    """Fixed-size frames out through ModemSink, back in as /<robot>/modem/rx units (serial realigns after lost bytes)."""
    fc = FrameConfig(frame_size=32)
    frames = fragment(b"keyframe message bytes " * 5, 1, 7, fc)
    master, slave = os.openpty()
    try:
        import tty

        tty.setraw(slave)
        sink = ModemSink(ModemEndpoint(transport="serial", device=os.ttyname(slave)), 32)
        for f in frames:
            sink.write(RawMessage("/auv1/modem/tx", f, 0))
        sink.close()
        wire = b""
        while len(wire) < 32 * len(frames):
            wire += os.read(master, 4096)
    finally:
        os.close(master)
        os.close(slave)
    assert wire == b"".join(frames)
    framer = ModemFramer(32)
    damaged = wire[:40] + wire[45:]  # bytes lost inside the second frame
    got = [u for i in range(0, len(damaged), 7) for u in framer.feed(damaged[i : i + 7])]
    assert got[0] == frames[0] and got[-(len(frames) - 2) :] == frames[2:]
    assert framer.stats.skipped_bytes > 0
    port = free_port()
    lc = LiveConfig.model_validate(
        {"robots": {"usv": {"modem": {"transport": "udp", "listen_host": "127.0.0.1", "listen_port": port}}}}
    )
    src = LiveSource(lc, {"usv": "usv"}, 32, idle_timeout_s=0.5)
    tx = ModemSink(ModemEndpoint(transport="udp", send_port=port), 32)
    for f in frames:
        tx.write(RawMessage("/auv1/modem/tx", f, 0))
    tx.close()
    rx = list(src)
    src.close()
    assert [m.topic for m in rx] == ["/usv/modem/rx"] * len(frames) and [m.data for m in rx] == frames


# ---------------------------------------------------------------------------------------------- mission


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 s of harbour, one AUV, the Oculus pinging at 10 Hz and the VLP-32C at its full 1,507 packets/s (ideal
    world: one clock, so the USV's recording can be compared with what was played)."""
    from tools.sim.cli import sim
    from tools.sim.config import SimConfig, SonarSimConfig

    out = tmp_path_factory.mktemp("live_mission") / "harbor_10hz.mcap"
    cfg = SimConfig(realism="ideal", sonar=SonarSimConfig(ping_rate_hz=10.0))
    return sim("harbor", 2, 12.0, 1, out, cfg=cfg)[0]


@pytest.mark.slow
def test_play_auv_run_usv_run_live_end_to_end(mission: Path, tmp_path: Path) -> None:
    """play -> `auv run` (frames to a UDP modem) -> `usv run` (VLP UDP + modem UDP) -> the replay's outputs."""
    live = mission_live(mission, tmp_path)
    cfg = write_config(tmp_path / "live.yaml", live)
    lc = LiveConfig.model_validate(live)
    player = Player([mission], {r: targets_from_config(lc, r) for r in ("usv", "auv1")})
    try:
        usv = Cli(
            "usv",
            "run",
            "--config",
            str(cfg),
            "--record",
            str(tmp_path / "usv.mcap"),
            "--out",
            str(tmp_path / "out"),
            "--duration",
            "40",
        )
        auv = Cli(
            "auv", "run", "--config", str(cfg), "--robot", "auv1", "--record", str(tmp_path / "auv1.mcap"), "--duration", "40"
        )
        assert usv.wait_ready()["auvs"] == {"auv1": 1}
        auv.wait_ready()
        stats = player.run(wait_s=15.0)
        auv_res, usv_res = auv.result(), usv.result(timeout=60)
    finally:
        player.close()
    assert all(v == 0 for v in stats.dropped.values()), stats
    sent = units_by_topic(mission)
    assert len(sent["/auv1/oculus/raw"]) >= 115 and len(sent["/usv/velodyne/packets"]) >= 12 * 1500  # 10 Hz, full rate
    got_auv = units_by_topic(tmp_path / "auv1.mcap")
    for topic in ("/auv1/oculus/raw", "/auv1/dvl/raw", "/auv1/imu/raw", "/auv1/mavlink/raw"):
        assert got_auv[topic] == sent[topic], topic
    # the AUV's frames decode to keyframe messages
    tx = got_auv["/auv1/modem/tx"]
    assert auv_res["keyframes"] >= 1 and auv_res["frames_sent"] == len(tx)
    re_ = Reassembler(FrameConfig())
    msgs = [decode_message(body) for f in tx for _, _, body in re_.feed(f, 0.0)]
    assert len(msgs) == auv_res["keyframes"] and all(m.robot_id == 1 for m in msgs)
    assert [m.keyframe_index for m in msgs] == sorted(m.keyframe_index for m in msgs)
    # the USV received those frames over UDP and its LiDAR over UDP
    got_usv = units_by_topic(tmp_path / "usv.mcap")
    assert got_usv["/usv/modem/rx"] == tx
    assert got_usv["/usv/velodyne/packets"] == sent["/usv/velodyne/packets"]
    assert usv_res["messages"] == {"auv1": len(msgs)} and usv_res["scans"] >= 20
    assert check_recording([str(tmp_path / "auv1.mcap"), str(tmp_path / "usv.mcap")]) == 0
    out = tmp_path / "out"
    for name in REPLAY_OUTPUTS:
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["auvs"]["auv1"]["keyframes_received"] == len(msgs) and metrics["keyframes"]["usv"] >= 1
    assert "usv run" in json.loads((out / "waterline.json").read_text()) and (out / "config.yaml").is_file()


def test_live_errors_are_one_line(tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "bad.yaml", {"robots": {"auv1": {"imu": {"port": "/dev/does-not-exist-waterline"}}}})
    r = CliRunner().invoke(
        app, ["record", "--config", str(cfg), "--out", str(tmp_path / "x.mcap"), "--robot", "auv1", "--role", "auv"]
    )
    assert r.exit_code == 2 and "does-not-exist-waterline" in r.output
    r = CliRunner().invoke(app, ["auv", "run", "--config", str(cfg), "--robot", "auv9"])
    assert r.exit_code == 2 and "no robot 'auv9'" in r.output
