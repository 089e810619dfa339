"""Modem frames: lossy/hostile links never yield a wrong message; forged and replayed frames are counted."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from protocol.config import FrameConfig
from protocol.errors import ConfigError, FrameError
from protocol.frames import (
    STANDARD_FRAME_SIZES,
    FrameStats,
    Reassembler,
    crc_ok,
    fragment,
    frame_crc,
    infer_frame_size,
    initial_sequence,
    max_message_bytes,
)
from tools.frame_commands import frame_decode, frame_encode

KEY = "team-secret-key"
EXAMPLE = Path(__file__).parents[1] / "tools" / "examples" / "keyframe_message.json"


def cfg(size: int = 64, key: str | None = None, **kw: object) -> FrameConfig:
    """Plain (version 1) frames unless ``parity`` is given; erasure-coded frames are tests/test_fec.py's."""
    return FrameConfig(frame_size=size, key=key, **({"parity": 0.0} | kw))


def test_clean_round_trip_and_layout() -> None:
    c = cfg(64, KEY)
    msg = bytes(range(256)) * 3
    frames = fragment(msg, 7, 1234, c)
    assert all(len(f) == 64 and crc_ok(f) for f in frames)
    assert len(frames) == -(-(len(msg) + 4) // c.payload_capacity) and c.payload_capacity == 48
    assert frames[0][0] == 0x14 and frames[0][1] == 7 and struct.unpack_from("<I", frames[0], 2)[0] == 1234
    r = Reassembler(c)
    out = [m for f in frames for m in r.feed(f, 0.0)]
    assert out == [(7, 1234, msg)]
    assert r.stats.summary() == {"frames": len(frames), "accepted": len(frames), "rejected": 0, "messages": 1, "incomplete": 0}
    assert r.pending == 0


@st.composite
def link_runs(draw: st.DrawFn) -> tuple[FrameConfig, dict[tuple[int, int], bytes], list[tuple[bytes, bool, int, int]]]:
    """Messages of a few robots, fragmented; each frame dropped, duplicated or bit-flipped; all shuffled."""
    c = cfg(draw(st.sampled_from([32, 64, 128, 256])), draw(st.sampled_from([None, KEY])))
    msgs = {}
    for _ in range(draw(st.integers(1, 6))):
        msgs[(draw(st.integers(0, 3)), draw(st.integers(0, 40)))] = draw(st.binary(max_size=1500))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    loss, dup, flip = draw(st.floats(0, 0.5)), draw(st.floats(0, 0.5)), draw(st.floats(0, 0.5))
    wire: list[tuple[bytes, bool, int, int]] = []  # (frame, intact, message key index, fragment index)
    for k, (robot, seq) in enumerate(msgs):
        for i, f in enumerate(fragment(msgs[(robot, seq)], robot, seq, c)):
            for _ in range(1 + int(rng.random() < dup)):
                if rng.random() < loss:
                    continue
                if rng.random() < flip:
                    b = bytearray(f)
                    for bit in rng.choice(len(f) * 8, size=int(rng.integers(1, 4)), replace=False):
                        b[bit // 8] ^= 1 << (bit % 8)
                    wire.append((bytes(b), False, k, i))
                else:
                    wire.append((f, True, k, i))
    order = rng.permutation(len(wire))
    return c, msgs, [wire[j] for j in order]


@settings(max_examples=200, deadline=None)
@given(link_runs())
def test_lossy_link_never_yields_a_wrong_message_and_loses_no_complete_one(run) -> None:  # type: ignore[no-untyped-def]
    c, msgs, wire = run
    r = Reassembler(c)
    got: list[tuple[int, int, bytes]] = []
    for t, (f, _, _, _) in enumerate(wire):
        got += r.feed(f, float(t))
    for robot, seq, body in got:
        assert msgs[(robot, seq)] == body
    assert len({(rb, s) for rb, s, _ in got}) == len(got)  # each at most once
    keys = list(msgs)
    intact = {(k, i) for _, ok, k, i in wire if ok}
    for k, (robot, seq) in enumerate(keys):
        n = len(fragment(msgs[(robot, seq)], robot, seq, c))
        if all((k, i) in intact for i in range(n)):
            assert (robot, seq, msgs[(robot, seq)]) in got
    s = r.stats
    assert s.frames == len(wire) == s.accepted + s.rejected
    assert s.rejected_crc == sum(not ok for _, ok, _, _ in wire)
    assert s.rejected_auth == s.replayed == s.rejected_message == 0


def test_message_crc_catches_a_fragment_that_passes_its_frame_crc() -> None:
    c = cfg(32)
    frames = fragment(b"A" * 100, 1, 5, c)
    b = bytearray(frames[2])
    b[12] ^= 0xFF
    b[-2:] = frame_crc(bytes(b[:-2])).to_bytes(2, "little")  # a forger fixing the CRC
    r = Reassembler(c)
    out = [m for f in [*frames[:2], bytes(b), *frames[3:]] for m in r.feed(f, 0.0)]
    assert out == [] and r.stats.rejected_message == 1
    out = [m for f in frames for m in r.feed(f, 1.0)]  # the genuine frames still reassemble
    assert out == [(1, 5, b"A" * 100)]


def test_forged_and_untagged_frames_are_rejected_with_a_key() -> None:
    c = cfg(64, KEY)
    r = Reassembler(c)
    forged = fragment(b"evil" * 30, 1, 10, cfg(64, "wrong-key-123"))
    untagged = fragment(b"evil" * 30, 1, 11, cfg(64))
    assert all(r.feed(f, 0.0) == [] for f in forged + untagged)
    assert r.stats.rejected_auth == len(forged) + len(untagged) and r.stats.accepted == 0 and r.pending == 0
    # a genuine frame with one tag byte changed and the CRC fixed is rejected too
    good = fragment(b"ok" * 10, 1, 12, c)
    b = bytearray(good[0])
    b[-3] ^= 1
    b[-2:] = frame_crc(bytes(b[:-2])).to_bytes(2, "little")
    assert r.feed(bytes(b), 0.0) == [] and r.stats.rejected_auth == len(forged) + len(untagged) + 1
    assert r.feed(good[0], 0.0) == [(1, 12, b"ok" * 10)]


def test_replayed_sequences_are_rejected() -> None:
    c = cfg(64, KEY, replay_window=8)
    r = Reassembler(c)
    old = fragment(b"first", 2, 100, c)
    assert r.feed(old[0], 0.0) == [(2, 100, b"first")]
    assert r.feed(old[0], 1.0) == [] and r.stats.duplicates == 1  # within the window: a duplicate
    for seq in range(101, 120):
        assert r.feed(fragment(b"m", 2, seq, c)[0], 2.0) == [(2, seq, b"m")]
    assert r.feed(old[0], 3.0) == [] and r.stats.replayed == 1
    stale_new = fragment(b"never delivered", 2, 105, c)  # authentic but below newest - window
    assert r.feed(stale_new[0], 3.0) == [] and r.stats.replayed == 2
    assert r.feed(fragment(b"other robot", 3, 100, c)[0], 3.0) == [(3, 100, b"other robot")]  # windows are per robot


def test_incomplete_messages_expire_and_the_buffer_is_bounded() -> None:
    c = cfg(32, message_timeout_s=10.0, max_pending_messages=4)
    r = Reassembler(c)
    first = fragment(b"x" * 60, 0, 1, c)
    r.feed(first[0], 0.0)
    r.feed(fragment(b"y" * 60, 0, 2, c)[0], 11.0)
    assert r.stats.expired == 1 and r.pending == 1
    for seq in range(3, 20):
        r.feed(fragment(b"z" * 60, 0, seq, c)[0], 12.0)
    assert r.pending == 4 and r.stats.evicted == 14
    r.finish()
    assert r.pending == 0 and r.stats.incomplete == 1 + 14 + 4
    assert all(r.feed(f, 13.0) == [] for f in first[1:])  # late fragments of an expired message


def test_conflicting_fragment_count_is_counted() -> None:
    c = cfg(32)
    r = Reassembler(c)
    a, b = fragment(b"a" * 50, 0, 1, c), fragment(b"b" * 90, 0, 1, c)
    r.feed(a[0], 0.0)
    assert r.feed(b[1], 0.0) == [] and r.stats.conflicts == 1
    assert r.feed(b[0], 0.0) == [] and r.stats.conflicts == 2  # same index, other bytes
    assert [m for f in a[1:] for m in r.feed(f, 0.0)] == [(0, 1, b"a" * 50)]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.sampled_from([None, KEY]))
def test_random_bytes_never_raise(data: bytes, key: str | None) -> None:
    r = Reassembler(cfg(64, key))
    for size in (len(data), 64):
        assert r.feed(data[:size], 0.0) == []
    assert r.stats.frames == 2 and r.stats.accepted <= 2


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 255),
            st.integers(0, 2**32 - 1),
            st.integers(0, 255),
            st.integers(0, 255),
            st.binary(min_size=52, max_size=52),
        ),
        max_size=60,
    )
)
def test_adversarial_valid_crc_frames_keep_memory_bounded(headers) -> None:  # type: ignore[no-untyped-def]
    c = cfg(64, max_pending_messages=8, replay_window=4)
    r = Reassembler(c)
    for robot, seq, idx, cnt, body in headers:
        f = struct.pack("<BBIBBH", 0x10, robot, seq, idx, cnt, int.from_bytes(body[:2], "little") % 60) + body
        f += frame_crc(f).to_bytes(2, "little")
        for _, _, m in r.feed(f, 0.0):
            assert len(m) <= 255 * 52
    assert r.pending <= 8 and all(len(s.delivered) <= 4 for s in r._robots.values())


def test_fragment_limits() -> None:
    c = cfg(32)
    assert max_message_bytes(c) == 255 * 20 - 4
    assert len(fragment(b"q" * max_message_bytes(c), 1, 1, c)) == 255
    with pytest.raises(FrameError):
        fragment(b"q" * (max_message_bytes(c) + 1), 1, 1, c)
    with pytest.raises(FrameError):
        fragment(b"", 256, 1, c)
    with pytest.raises(FrameError):
        fragment(b"", 1, 2**32, c)
    assert Reassembler(c).feed(fragment(b"", 1, 1, c)[0], 0.0) == [(1, 1, b"")]
    assert initial_sequence(1.7e9 + 0.9) == 1_700_000_000


def test_config_validation() -> None:
    with pytest.raises(ValidationError):
        FrameConfig(key="short")
    with pytest.raises(ValidationError):
        FrameConfig(authenticate=True)
    with pytest.raises(ValidationError):
        FrameConfig(frame_size=24, key=KEY, tag_length=15)
    assert FrameConfig(key=KEY).authenticated and not FrameConfig(key=KEY, authenticate=False).authenticated
    assert FrameConfig(key=KEY, authenticate=False).payload_capacity == 52 and "team" not in repr(FrameConfig(key=KEY))


@pytest.mark.parametrize("size", [32, 64, 100, 256, 1024])
def test_frame_size_is_inferred_even_with_damage(size: int) -> None:
    c = cfg(size)
    frames = [f for seq in range(6) for f in fragment(bytes(range(200)) * 4, 1, seq, c)]
    frames[1] = bytes(len(frames[1]))
    assert infer_frame_size(b"".join(frames)) == size
    if size in STANDARD_FRAME_SIZES:  # other sizes are tried only when they divide the file length
        assert infer_frame_size(b"".join(frames) + b"\x00" * 5) == size
    assert infer_frame_size(bytes(np.random.default_rng(1).integers(0, 256, 1000, dtype=np.uint8))) is None


def test_stats_summary_keys() -> None:
    assert list(FrameStats().summary()) == ["frames", "accepted", "rejected", "messages", "incomplete"]


def _lines(capsys: pytest.CaptureFixture[str]) -> list[dict]:
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_cli_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = json.loads(EXAMPLE.read_text())
    second = json.loads(json.dumps(doc)) | {"keyframe_index": 43, "seq": 7}
    src = tmp_path / "msgs.json"
    src.write_text(json.dumps([doc, second]))
    out = tmp_path / "frames.bin"
    frame_encode(src, 32, out, KEY)
    enc = _lines(capsys)[-1]
    assert enc["messages"] == 2 and out.stat().st_size == 32 * enc["frames"]

    frame_decode(out, None, KEY)
    lines = _lines(capsys)
    # erasure-coded by default (parity 1.0): the data fragments come first and complete each message, so its
    # parity fragments are surplus (counted as duplicates)
    assert lines[-1] == {
        "summary": {
            "frames": enc["frames"],
            "accepted": enc["frames"] // 2,
            "rejected": enc["frames"] // 2,
            "messages": 2,
            "incomplete": 0,
        }
    }
    assert [d["seq"] for d in lines[:-1]] == [42, 7]
    for want, got in zip([doc, second], lines[:-1], strict=True):
        assert got["contacts"] == want["contacts"] and got["keyframe_index"] == want["keyframe_index"]
        assert got["sonar"]["bearings_centideg"] == want["sonar"]["bearings_centideg"]
        assert got["pose"]["x"] == want["pose"]["x"]

    # the printed lines are themselves valid input
    src.write_text(json.dumps(lines[:-1]))
    frame_encode(src, 32, tmp_path / "again.bin", KEY)
    capsys.readouterr()
    assert (tmp_path / "again.bin").read_bytes() == out.read_bytes()

    data = bytearray(out.read_bytes())
    data[40] ^= 0x10  # corrupt frame 1 of message 42
    out.write_bytes(bytes(data[: len(data) - 32]))  # and lose the last frame of message 7
    frame_decode(out, 32, KEY, cells=False)
    lines = _lines(capsys)
    # the parity fragments make up for both: each message still completes from as many frames as it has data
    assert lines[-1]["summary"] == {
        "frames": enc["frames"] - 1,
        "accepted": enc["frames"] // 2,
        "rejected": enc["frames"] - 1 - enc["frames"] // 2,
        "messages": 2,
        "incomplete": 0,
    }

    frame_encode(src, 64, out, None)
    capsys.readouterr()
    frame_decode(out, None, KEY)
    assert _lines(capsys)[-1]["summary"]["messages"] == 0  # unauthenticated frames to a keyed receiver


def test_cli_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(FrameError):
        frame_encode(bad, 64, tmp_path / "o.bin", None)
    with pytest.raises(ConfigError):
        frame_encode(EXAMPLE, 8, tmp_path / "o.bin", None)
    with pytest.raises(FrameError):
        frame_decode(tmp_path / "missing.bin", None, None)


def test_whole_message_crc_is_crc32() -> None:
    c = cfg(256)
    f = fragment(b"hello", 0, 0, c)[0]
    assert f[10:19] == b"hello" + zlib.crc32(b"hello").to_bytes(4, "little")


def test_cli_parity_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    counts = {}
    for parity in (0.0, 1.0):
        frame_encode(EXAMPLE, 64, tmp_path / f"p{parity}.bin", None, parity)
        counts[parity] = _lines(capsys)[-1]["frames"]
        frame_decode(tmp_path / f"p{parity}.bin", 64, None)
        assert _lines(capsys)[-1]["summary"]["messages"] == 1
    assert counts[1.0] == 2 * counts[0.0]
