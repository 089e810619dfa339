"""Crash safety of the live pipelines: `auv run` and `usv run`, fed over loopback, SIGKILLed at random points.

What each killed process recorded is readable without its summary, is an in-order, byte-exact prefix of what
was sent on each topic, and holds at least every unit that must have been in a closed chunk when it died; the
AUV's frames decode; a USV restarted with ``--resume`` on its own recording completes the mission.

Why a unit must be in a closed chunk (K the kill time; each unit stamped just after the player sent it): the
recorder stamps a unit with its host receive time and closes the open chunk when a unit arrives
``chunk_seconds`` of log time after the chunk's first one, or once the chunk passes ``chunk_size`` bytes.
- ``LAG_S`` bounds how far a pipeline's writes trail what it receives (measured: lag and open chunk together
  never cost more than 0.13 s of VLP packets), so every unit sent before ``W = K - LAG_S`` was written. The
  VLP-32C streams ~1500 packets/s without a gap, so the open chunk began after ``W - chunk_seconds``: every
  unit sent before that is in a closed chunk.
- The open chunk holds under ``chunk_size`` bytes, so at most ``chunk_size // 1206`` of the VLP packets
  sent before ``W`` are missing.
- An Oculus ping (~385 KB) alone passes ``chunk_size``: writing it closes its chunk, with every unit the AUV
  received before it. So every ping sent before ``W`` is there, and every AUV unit sent ``RECEIVE_S``
  (loopback / pty delivery) before the last of those pings.

The restarted USV is fed its own sensors from the first VLP packet its recording lacks (the vehicle's sensors
go on while its computer restarts; feeding the mission again from the start would show it old scans with new
receive times), so the killed and the restarted recordings together hold every packet exactly once.
"""

from __future__ import annotations

import json
import os
import random
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from drivers.live_config import LiveConfig
from drivers.record import Recorder
from drivers.replay import ReplaySource
from protocol.config import FrameConfig
from protocol.frames import Reassembler
from protocol.message import decode_message
from tests.helpers.live import Cli, mission_live, units_by_topic, write_config
from tools.config import RecordingConfig
from tools.play import Player, targets_from_config

LAG_S = 1.0  # bound on how far a pipeline's writes trail the units it receives
RECEIVE_S = 0.1  # bound on loopback / pty delivery: a unit sent this long before another is queued before it
VLP_PACKET = 1206
USV_TOPICS = ("/usv/velodyne/packets", "/usv/imu/raw")
AUV_TOPICS = ("/auv1/oculus/raw", "/auv1/dvl/raw", "/auv1/imu/raw", "/auv1/mavlink/raw")


class Stamped:
    """A player output that notes the host time (ns) just after each unit it sent successfully."""

    def __init__(self, out: Any) -> None:
        self.out = out
        self.times: list[int] = []

    @property
    def sent(self) -> int:
        return self.out.sent

    @property
    def dropped(self) -> int:
        return self.out.dropped

    def write(self, msg: Any) -> None:
        before = self.out.sent
        self.out.write(msg)
        if self.out.sent > before:
            self.times.append(time.time_ns())

    def close(self) -> None:
        self.out.close()

    def describe(self) -> str:
        return self.out.describe()


def stamp(player: Player) -> dict[str, Stamped]:
    """Wrap every output of ``player`` (before it runs); the wrappers by topic (``close()`` empties ``player.outs``)."""
    outs = {topic: Stamped(out) for topic, out in player.outs.items()}
    player.outs = dict(outs)
    return outs


def must_be_closed(outs: dict[str, Stamped], topics: tuple[str, ...], kill_ns: int, rec: RecordingConfig) -> dict[str, int]:
    """Per topic, how many units (sent first) must have been in closed chunks at the kill (module docstring)."""
    written_by = kill_ns - int(LAG_S * 1e9)  # every unit sent before this was written
    must = {t: sum(s < written_by - rec.chunk_seconds * 1e9 for s in outs[t].times) for t in topics}
    if "/usv/velodyne/packets" in topics:  # the open chunk holds less than chunk_size bytes of packets
        t = "/usv/velodyne/packets"
        must[t] = max(must[t], sum(s < written_by for s in outs[t].times) - rec.chunk_size // VLP_PACKET - 1)
    ping = "/auv1/oculus/raw"
    if ping in topics:  # each written ping closed its chunk, with every unit received before it
        pings = [s for s in outs[ping].times if s < written_by]
        must[ping] = len(pings)
        if pings:
            for t in topics:
                must[t] = max(must[t], sum(s < pings[-1] - int(RECEIVE_S * 1e9) for s in outs[t].times))
    return must


def check_killed_recording(
    path: Path,
    sent: dict[str, list[bytes]],
    outs: dict[str, Stamped],
    topics: tuple[str, ...],
    kill_ns: int,
    rec: RecordingConfig,
    why: str,
) -> dict[str, list[bytes]]:
    """Readable without a summary; per topic an in-order byte-exact prefix of what was sent before the kill,
    holding at least what must have been in closed chunks."""
    rs = ReplaySource([path])
    assert not rs.reports[0].complete, why  # no summary: recovered from the chunks
    got = units_by_topic(path)
    must = must_be_closed(outs, topics, kill_ns, rec)
    for topic in topics:
        units = got.get(topic, [])
        before_kill = sum(s < kill_ns for s in outs[topic].times)
        assert units == sent[topic][: len(units)], f"{topic}: not a prefix of what was sent; {why}"
        assert must[topic] <= len(units) <= before_kill, (
            f"{topic}: {len(units)} recovered, {must[topic]} closed, {before_kill} sent; {why}"
        )
        print(f"{path.name} {topic}: recovered {len(units)}, must {must[topic]}, sent before kill {before_kill}")
    return got


def rest_recording(path: Path, mission: Path, skip_vlp: int) -> int:
    """The USV's own sensor stream of the mission from its ``skip_vlp``-th VLP packet on (what a restarted
    vehicle computer hears); returns its unit count."""
    src = ReplaySource([mission], USV_TOPICS)
    n = vlp = 0
    with Recorder(path, {"usv": "usv"}, {k: e for k, e in src.info.extrinsics.items() if k.startswith("usv.")}) as rec:
        for m in src:
            vlp += m.topic == USV_TOPICS[0]
            if vlp > skip_vlp:
                rec.write(m)
                n += 1
    return n


def stop(procs: list[Cli], player: Player, play: threading.Thread | None = None) -> None:
    """Leave nothing running, whatever failed: the test's subprocesses, the player and its thread."""
    for cli in procs:
        if cli.proc.poll() is None:
            cli.proc.kill()
            cli.proc.wait(10)
    player.stop()
    if play is not None and play.is_alive():
        play.join(10)
    player.close()


@pytest.mark.slow
def test_sigkilled_live_pipelines_keep_their_chunks_and_the_usv_resumes(short_mission: Path, tmp_path: Path) -> None:
    """play -> `auv run` + `usv run`, each SIGKILLed at its own random point; then `usv run --resume`."""
    seed = int(os.environ.get("WATERLINE_KILL_SEED", time.time_ns()))  # set it to rerun a failed draw
    rng = random.Random(seed)
    kill_after = {"auv": rng.uniform(1.0, 3.5), "usv": rng.uniform(1.0, 3.5)}  # s after the first unit is sent
    why = f"seed {seed}, kills at {kill_after}"
    print(why)
    rec = RecordingConfig()  # the config sets no recording: section, so the recorders use these defaults
    live = mission_live(short_mission, tmp_path)
    cfg = write_config(tmp_path / "live.yaml", live)
    lc = LiveConfig.model_validate(live)
    sent = units_by_topic(short_mission)

    player = Player([short_mission], {r: targets_from_config(lc, r) for r in ("usv", "auv1")})
    outs = stamp(player)
    kills: dict[str, int] = {}
    procs: list[Cli] = []
    play = threading.Thread(target=player.run, kwargs={"wait_s": 15.0})
    try:
        usv = Cli(
            "usv",
            "run",
            "--config",
            str(cfg),
            "--record",
            str(tmp_path / "usv_killed.mcap"),
            "--out",
            str(tmp_path / "out_killed"),
            "--duration",
            "40",
        )
        auv = Cli(
            "auv",
            "run",
            "--config",
            str(cfg),
            "--robot",
            "auv1",
            "--record",
            str(tmp_path / "auv1_killed.mcap"),
            "--duration",
            "40",
        )
        procs += [usv, auv]
        usv.wait_ready()
        auv.wait_ready()
        play.start()
        vlp = outs["/usv/velodyne/packets"].times
        deadline = time.monotonic() + 20
        while not vlp and time.monotonic() < deadline:
            time.sleep(0.005)
        assert vlp, "the player sent nothing"
        start = vlp[0]
        for name, cli in sorted([("auv", auv), ("usv", usv)], key=lambda nc: kill_after[nc[0]]):
            while time.time_ns() < start + kill_after[name] * 1e9:
                time.sleep(0.001)
            assert cli.proc.poll() is None, f"{name} ended before its kill: {''.join(cli.stderr)}; {why}"
            kills[name] = time.time_ns()
            cli.proc.kill()
            cli.proc.wait(10)
        play.join(30)
        assert not play.is_alive()
    finally:
        stop(procs, player, play)
    for name in kills:
        print(f"{name}: killed {(kills[name] - start) * 1e-9:.3f} s after the first unit")

    # 1. each killed recording: readable, a byte-exact prefix, every unit that must have been in a closed chunk
    got_usv = check_killed_recording(tmp_path / "usv_killed.mcap", sent, outs, USV_TOPICS, kills["usv"], rec, why)
    got_auv = check_killed_recording(tmp_path / "auv1_killed.mcap", sent, outs, AUV_TOPICS, kills["auv"], rec, why)

    # 2. the AUV's recorded frames decode; the USV received the same frame stream (both are prefixes of it)
    tx = got_auv.get("/auv1/modem/tx", [])
    re_ = Reassembler(FrameConfig())
    msgs = [decode_message(body) for f in tx for _, _, body in re_.feed(f, 0.0)]
    st = re_.stats
    assert st.frames == len(tx) and st.accepted + st.duplicates == len(tx), f"{st}; {why}"  # every frame valid
    assert all(m.robot_id == 1 for m in msgs), why
    assert [m.keyframe_index for m in msgs] == sorted(m.keyframe_index for m in msgs), why
    rx = got_usv.get("/usv/modem/rx", [])
    k = min(len(rx), len(tx))
    assert rx[:k] == tx[:k], why
    re_ = Reassembler(FrameConfig())
    received = sum(1 for f in rx for _ in re_.feed(f, 0.0))  # the keyframe messages the killed USV had
    print(f"auv1 frames recorded {len(tx)} ({len(msgs)} messages), usv received {len(rx)} ({received} messages)")

    # 3. restart the USV on its own recording, then feed it its sensors from where the recording ends
    resumed = sum(len(v) for v in got_usv.values())
    n_vlp = len(got_usv["/usv/velodyne/packets"])
    assert n_vlp < len(sent[USV_TOPICS[0]]), why  # killed before the last packet was sent
    rest = tmp_path / "usv_rest.mcap"
    n_rest = rest_recording(rest, short_mission, n_vlp)
    player = Player([rest], {"usv": targets_from_config(lc, "usv")})
    try:
        usv2 = Cli(
            "usv",
            "run",
            "--config",
            str(cfg),
            "--resume",
            str(tmp_path / "usv_killed.mcap"),
            "--record",
            str(tmp_path / "usv_restarted.mcap"),
            "--out",
            str(tmp_path / "out"),
            "--duration",
            "40",
        )
        procs = [usv2]
        usv2.wait_ready()
        t0 = time.monotonic()
        stats = player.run(wait_s=5.0)
        res = usv2.result(timeout=40)
        print(f"restarted usv: {n_rest} units played, ended {time.monotonic() - t0:.2f} s after playback started")
    finally:
        stop(procs, player)
    assert all(v == 0 for v in stats.dropped.values()), stats
    assert res["resumed_units"] == resumed, why
    assert res["messages"].get("auv1", 0) == received, why  # the AUV's keyframes came back from the recording
    assert units_by_topic(tmp_path / "usv_restarted.mcap")[USV_TOPICS[0]] == sent[USV_TOPICS[0]][n_vlp:], why
    out = tmp_path / "out"
    for name in ("metrics.json", "closures.json", "map.png", "results.mcap", "trajectories/usv.tum"):
        assert (out / name).is_file(), f"{name}; {why}"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["keyframes"]["usv"] >= 1, why
    assert res["scans"] >= 1, why
