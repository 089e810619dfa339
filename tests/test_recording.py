"""Recording and replay: exact round trips, crash safety, recovery, interop, and clear errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from drivers.config import RecordingConfig
from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RawMessage
from protocol.errors import RecordingError
from protocol.geometry import Extrinsic
from tests.contract.check_recording import main as check_recording

T0 = 1_765_000_000_123_456_789
ROBOTS = {"usv": "usv", "auv1": "auv"}


def _messages(n: int) -> list[RawMessage]:
    out = []
    for i in range(n):
        out.append(RawMessage("/usv/velodyne/packets", os.urandom(1206), T0 + i * 663_552))
        if i % 7 == 0:
            out.append(RawMessage("/auv1/dvl/raw", bytes([0xA5]) + os.urandom(i % 50 + 1), T0 + i * 663_552 + 17))
    return out


def _write(path: Path, msgs: list[RawMessage], chunk_size: int | None = None) -> None:
    cfg = RecordingConfig() if chunk_size is None else RecordingConfig(chunk_size=chunk_size)
    with Recorder(path, ROBOTS, {"auv1.oculus": Extrinsic(0.4, 0.0, -0.3, 0.0, 0.1745, 0.0)}, config=cfg) as rec:
        for m in msgs:
            rec.write(m)
        rec.write_ground_truth("auv1", T0, (1.0, 2.0, -1.5), (0.0, 0.0, 0.3826834, 0.9238795))


def test_round_trip_bytes_and_times_exact(tmp_path: Path) -> None:
    msgs = _messages(3000)
    _write(tmp_path / "a.mcap", msgs)
    src = ReplaySource([tmp_path / "a.mcap"])
    assert list(src) == msgs
    assert src.info.roles == ROBOTS
    assert src.info.extrinsic("auv1", "oculus") == Extrinsic(0.4, 0.0, -0.3, 0.0, 0.1745, 0.0)
    assert src.info.extrinsic("auv1", "dvl") == Extrinsic()
    gt = src.ground_truth("auv1")
    assert len(gt) == 1 and gt[0].t_ns == T0 and gt[0].xyz == (1.0, 2.0, -1.5)
    assert check_recording([str(tmp_path / "a.mcap")]) == 0


def test_contract_check_reads_clock_offsets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    msgs = _messages(10)
    for name, offsets, problems in (
        ("good", {"usv": "0 0", "auv1": "-93.5 25"}, 0),
        ("unknown_robot", {"auv7": "1.0 2.0"}, 1),
        ("one_number", {"auv1": "1.0"}, 1),
        ("not_numbers", {"auv1": "soon fast"}, 1),
    ):
        path = tmp_path / f"{name}.mcap"
        with Recorder(path, ROBOTS, extra_metadata={"waterline.clock_offsets": offsets}) as rec:
            for m in msgs:
                rec.write(m)
        assert check_recording([str(path)]) == problems, name
        assert ("clock_offsets" in capsys.readouterr().out) == bool(problems), name


def test_replay_merges_files_by_log_time(tmp_path: Path) -> None:
    a = [RawMessage("/usv/imu/raw", b"u%d" % i, T0 + 2 * i) for i in range(500)]
    b = [RawMessage("/auv1/imu/raw", b"a%d" % i, T0 + 2 * i + 1) for i in range(500)]
    _write(tmp_path / "usv.mcap", a)
    _write(tmp_path / "auv.mcap", b)
    merged = list(ReplaySource([tmp_path / "usv.mcap", tmp_path / "auv.mcap"]))
    assert [m.log_time for m in merged] == sorted(m.log_time for m in a + b)
    assert sorted(merged, key=lambda m: m.log_time) == sorted(a + b, key=lambda m: m.log_time)


def test_truncated_file_yields_complete_chunks_and_says_what_it_skipped(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    msgs = _messages(4000)
    _write(tmp_path / "full.mcap", msgs, chunk_size=64 * 1024)
    data = (tmp_path / "full.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.55)])
    src = ReplaySource([cut])
    got = list(src)
    assert 0 < len(got) < len(msgs)
    assert got == msgs[: len(got)]  # a prefix, exactly: nothing invented, nothing reordered
    rep = src.reports[0]
    assert not rep.complete and rep.skipped_bytes > 0
    assert "truncated" in caplog.text and "skipped" in caplog.text
    assert src.info.roles == ROBOTS


def test_one_topic_of_a_truncated_or_damaged_file_reads_as_of_the_complete_one(tmp_path: Path) -> None:
    """Some topics of a file read from the start (truncated or growing) come through the chunks' message indexes:
    exactly the complete file's messages of those topics up to the cut, and a damaged chunk ends the file there."""
    msgs = _messages(4000)
    _write(tmp_path / "full.mcap", msgs, chunk_size=64 * 1024)
    dvl = [m for m in msgs if m.channel == "dvl/raw"]
    assert list(ReplaySource([tmp_path / "full.mcap"], topics=["/auv1/dvl/raw"])) == dvl  # through the index
    data = bytearray((tmp_path / "full.mcap").read_bytes())
    (tmp_path / "cut.mcap").write_bytes(data[: int(len(data) * 0.55)])
    cut = ReplaySource([tmp_path / "cut.mcap"], topics=["/auv1/dvl/raw"])
    assert cut.recorded_topics() == {"/usv/velodyne/packets", "/auv1/dvl/raw"}  # the truth was written last
    assert ReplaySource([tmp_path / "full.mcap"]).recorded_topics() == cut.recorded_topics() | {"/auv1/ground_truth"}
    got = list(cut)
    assert 0 < len(got) < len(dvl)
    assert got == [m for m in ReplaySource([tmp_path / "cut.mcap"]) if m.channel == "dvl/raw"]  # as read whole
    with (tmp_path / "full.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(c.chunk_start_offset for c in summary.chunk_indexes)
    at = chunks[len(chunks) // 3] + 1024  # a flipped byte in the compressed records of a chunk before the cut
    assert at < len(data) * 0.55
    data[at] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(data[: int(len(data) * 0.55)])
    bad = ReplaySource([tmp_path / "bad.mcap"], topics=["/auv1/dvl/raw"])
    got = list(bad)
    assert 0 < len(got) < len(dvl) and got == dvl[: len(got)]
    assert bad.reports[0].error and bad.reports[0].skipped_bytes >= int(len(data) * 0.55) - at


RECORDER_SCRIPT = (
    textwrap.dedent(
        """
    import sys, time
    from drivers.config import RecordingConfig
    from drivers.record import Recorder
    from drivers.source import RawMessage
    T0 = %d
    rec = Recorder(sys.argv[1], {"usv": "usv"}, config=RecordingConfig(chunk_size=32 * 1024))
    i = 0
    while True:
        rec.write(RawMessage("/usv/velodyne/packets", (i %% 251).to_bytes(1, "little") * 1206, T0 + i * 1000))
        i += 1
        if i %% 200 == 0:
            time.sleep(0.002)
    """
    )
    % T0
)


def test_sigkilled_recorder_leaves_every_complete_chunk_readable(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", RECORDER_SCRIPT, str(path)], cwd=Path(__file__).parents[1])
    try:
        deadline = time.monotonic() + 60
        while (not path.exists() or path.stat().st_size < 300_000) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    size = path.stat().st_size
    src = ReplaySource([path])
    got = list(src)
    # every message of every chunk that reached the file, in order, byte- and time-exact
    assert len(got) >= 200
    for i, m in enumerate(got):
        assert m.log_time == T0 + i * 1000
        assert m.data == (i % 251).to_bytes(1, "little") * 1206
    # what is lost is at most the chunk being written at the kill
    assert src.reports[0].skipped_bytes < 40 * 1024 + 1024
    assert src.reports[0].skipped_bytes <= size


def test_files_open_in_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    msgs = _messages(200)
    _write(tmp_path / "a.mcap", msgs)
    with AnyReader([tmp_path / "a.mcap"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {
            "/usv/velodyne/packets": "velodyne_msgs/msg/VelodynePacket",
            "/auv1/dvl/raw": "waterline_msgs/msg/RawPacket",
            "/auv1/ground_truth": "geometry_msgs/msg/PoseStamped",
        }
        got = []
        for conn, t, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/auv1/ground_truth":
                assert (m.pose.position.x, m.pose.orientation.w) == (1.0, 0.9238795)
                continue
            assert m.stamp.sec * 1_000_000_000 + m.stamp.nanosec == t
            got.append(RawMessage(conn.topic, bytes(m.data), t))
        assert got == msgs
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = [(ch.topic, bytes(d.data)) for _, ch, _, d in reader.iter_decoded_messages(topics=["/usv/velodyne/packets"])]
    assert decoded == [(m.topic, m.data) for m in msgs if m.topic == "/usv/velodyne/packets"]


def test_bad_files_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such file"):
        ReplaySource([tmp_path / "missing.mcap"])
    (tmp_path / "text.mcap").write_text("hello, not mcap")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        ReplaySource([tmp_path / "text.mcap"])
    with pytest.raises(RecordingError, match="not a raw channel"):
        with Recorder(tmp_path / "x.mcap", ROBOTS) as rec:
            rec.write(RawMessage("/ghost/dvl/raw", b"x", T0))


@pytest.mark.parametrize("content", [None, b"garbage bytes", b"\x89MCAP0\r\n" + b"\x00" * 5])
def test_cli_bad_input_is_one_line_exit_2(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "info", str(path)], capture_output=True, text=True, cwd=Path(__file__).parents[1]
    )
    if content is None or not content.startswith(b"\x89MCAP"):
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0] and "Traceback" not in r.stderr
    else:  # magic only: an empty truncated recording; recovered (nothing) with a warning
        assert r.returncode == 0, r.stderr
        assert "truncated" in r.stderr


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).parent / "fuzz" / "findings" / "mcap").iterdir()))
def test_damaged_files_found_by_fuzzing_give_recording_errors(name: str) -> None:
    path = Path(__file__).parent / "fuzz" / "findings" / "mcap" / name
    try:
        src = ReplaySource([path])
        for _ in src:
            pass
    except RecordingError:
        pass  # a clear error naming the file; anything else escaping fails the test


def _slow_writer(path: Path, msgs: list[RawMessage]) -> tuple[threading.Thread, threading.Event]:
    """A recorder writing ``msgs`` to ``path`` 500 at a time, 0.3 s apart, started once its first 500 are
    written; the event is set once it has closed the file."""
    rec = Recorder(path, ROBOTS, config=RecordingConfig(chunk_size=64 * 1024))
    started, finished = threading.Event(), threading.Event()

    def write() -> None:
        for i in range(0, len(msgs), 500):
            for m in msgs[i : i + 500]:
                rec.write(m)
            started.set()
            time.sleep(0.3)
        rec.close()
        finished.set()

    writer = threading.Thread(target=write)
    writer.start()
    started.wait(10)
    return writer, finished


def test_follow_reads_a_file_while_it_is_written_and_ends_at_its_footer(tmp_path: Path) -> None:
    msgs = _messages(3000)
    path = tmp_path / "growing.mcap"
    writer, _ = _slow_writer(path, msgs)
    t0 = time.monotonic()
    src = ReplaySource([path], follow_s=5.0)  # opened while the writer is still at work
    got = list(src)
    writer.join()
    assert got == msgs
    assert time.monotonic() - t0 < 4.0  # it ended at the footer, not on the idle timeout


def test_a_followed_file_s_topics_are_read_at_once_and_a_robot_s_later_channels_still_reach_its_stream(
    tmp_path: Path,
) -> None:
    """What a replay of a file still being written needs before its first message (the topics, to group the
    robots and choose the link) is read from what is written, never waiting for the writer; each robot's stream
    then selects the robot, so a channel the writer defines later (an AUV's DVL here) still reaches it."""
    from drivers.replay import RobotTopics

    msgs = _messages(3000)
    first_dvl = next(k for k, m in enumerate(msgs) if m.topic == "/auv1/dvl/raw" and k > len(msgs) // 2)
    usv_only = [m for m in msgs[:first_dvl] if m.topic.startswith("/usv/")] + msgs[first_dvl:]
    path = tmp_path / "growing.mcap"
    writer, finished = _slow_writer(path, usv_only)
    src = ReplaySource([path], follow_s=5.0)
    assert src.recorded_topics() == {"/usv/velodyne/packets"}  # the DVL's channel is not written yet
    assert not finished.is_set()  # ... and the topics were read without waiting for the writer
    got = list(src.select(RobotTopics(frozenset({"auv1"}))))
    writer.join()
    assert got == [m for m in usv_only if m.topic.startswith("/auv1/")] and got


def test_follow_ends_a_file_that_stopped_growing_after_the_idle_time(tmp_path: Path) -> None:
    msgs = _messages(3000)
    path = tmp_path / "killed.mcap"
    _write(path, msgs, chunk_size=64 * 1024)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a writer that died mid-chunk
    t0 = time.monotonic()
    src = ReplaySource([path], follow_s=0.6)
    got = list(src)
    assert time.monotonic() - t0 >= 0.6
    assert 0 < len(got) < len(msgs) and got == msgs[: len(got)]
    assert src.reports[0].skipped_bytes > 0


def test_complete_files_stream_when_ordered_and_use_the_index_when_chunks_overlap(tmp_path: Path) -> None:
    from drivers.replay import McapFile

    msgs = _messages(2000)
    with Recorder(tmp_path / "ordered.mcap", ROBOTS, config=RecordingConfig(chunk_size=32 * 1024)) as rec:
        for m in msgs:
            rec.write(m)
    assert McapFile(tmp_path / "ordered.mcap")._ordered
    assert list(ReplaySource([tmp_path / "ordered.mcap"])) == msgs
    # the second half written first: chunks overlap in time, so the index puts the messages in order
    half = len(msgs) // 2
    _write(tmp_path / "overlap.mcap", msgs[half:] + msgs[:half], chunk_size=32 * 1024)
    assert not McapFile(tmp_path / "overlap.mcap")._ordered
    got = list(ReplaySource([tmp_path / "overlap.mcap"]))
    assert [m.log_time for m in got] == sorted(m.log_time for m in msgs) and sorted(got, key=lambda m: m.log_time) == msgs
