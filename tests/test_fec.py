"""Erasure-coded frames: any k of a message's k + m fragments rebuild it, in any order, through damage."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.config import FrameConfig
from protocol.errors import FrameError
from protocol.fec import encode_parity, parity_count, recover
from protocol.frames import FEC_FORMAT_VERSION, FORMAT_VERSION, Reassembler, fragment, frame_crc, max_message_bytes


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 12), st.integers(0, 8), st.integers(1, 60), st.randoms(use_true_random=False))
def test_any_k_blocks_rebuild_the_data(k: int, m: int, size: int, rnd: random.Random) -> None:
    data = [rnd.randbytes(size) for _ in range(k)]
    blocks = dict(enumerate(data + encode_parity(data, m)))
    for i in rnd.sample(range(k + m), m):
        del blocks[i]
    assert recover(blocks, k, m) == data


def test_too_few_blocks_is_an_error() -> None:
    data = [b"abcd", b"efgh", b"ijkl"]
    blocks = dict(enumerate(data + encode_parity(data, 2)))
    del blocks[0], blocks[2], blocks[4]
    with pytest.raises(FrameError, match="2 of 5 blocks, need 3"):
        recover(blocks, 3, 2)


def test_parity_count_rounds_up() -> None:
    assert [parity_count(k, 1.0) for k in (1, 2, 5)] == [1, 2, 5]
    assert [parity_count(k, 0.5) for k in (1, 2, 5)] == [1, 1, 3]
    assert parity_count(7, 0.0) == 0


def test_coded_frames_layout_and_capacity() -> None:
    cfg = FrameConfig(frame_size=64, parity=1.0)
    msg = bytes(range(200))  # 204 bytes with its CRC-32: 4 data fragments of 52 bytes
    frames = fragment(msg, 7, 1000, cfg)
    assert len(frames) == 8 and all(len(f) == 64 for f in frames)
    assert {f[0] >> 4 for f in frames} == {FEC_FORMAT_VERSION}
    assert {f[7] for f in frames} == {8} and {int.from_bytes(f[8:10], "little") for f in frames} == {204}
    assert {fragment(msg, 7, 1000, FrameConfig(frame_size=64, parity=0.0))[0][0] >> 4} == {FORMAT_VERSION}
    assert max_message_bytes(cfg) == 127 * 52 - 4  # 127 data + 127 parity frames fit in 255
    assert len(fragment(b"x" * max_message_bytes(cfg), 1, 1, cfg)) == 254
    with pytest.raises(FrameError):
        fragment(b"x" * (max_message_bytes(cfg) + 1), 1, 1, cfg)


@pytest.mark.parametrize("key", [None, "team-key-for-fec"])
def test_any_half_of_the_frames_in_any_order_deliver_the_message_once(key: str | None) -> None:
    cfg = FrameConfig(frame_size=64, parity=1.0, key=key)
    rnd = random.Random(5)
    msgs = [rnd.randbytes(rnd.randint(1, 400)) for _ in range(30)]
    r = Reassembler(cfg)
    got = []
    for seq, msg in enumerate(msgs):
        frames = fragment(msg, 3, seq, cfg)
        k = len(frames) // 2
        keep = rnd.sample(frames, k)  # exactly k of the 2k: the message must come out
        dup = rnd.choice(frames)
        for f in keep + [dup]:
            got += [body for _, _, body in r.feed(f, float(seq))]
    assert got == msgs
    assert r.stats.messages == len(msgs) and r.stats.rejected_message == 0 and r.pending == 0


def test_fewer_than_k_frames_stay_incomplete_and_damage_is_rejected() -> None:
    cfg = FrameConfig(frame_size=64, parity=0.5)
    msg = bytes(range(256)) * 2  # 516 bytes: 10 data + 5 parity fragments
    frames = fragment(msg, 1, 9, cfg)
    assert len(frames) == 15
    r = Reassembler(cfg)
    flipped = bytearray(frames[0])
    flipped[20] ^= 0x10
    assert r.feed(bytes(flipped), 0.0) == [] and r.stats.rejected_crc == 1
    for f in frames[1:10]:  # 9 of the 10 needed
        assert r.feed(f, 0.0) == []
    assert r.pending == 1
    # a forged fragment with a valid CRC-16 but a different message length is a conflict, not a part
    forged = bytearray(frames[10])
    forged[8:10] = (517).to_bytes(2, "little")
    forged[-2:] = frame_crc(bytes(forged[:-2])).to_bytes(2, "little")
    assert r.feed(bytes(forged), 0.0) == [] and r.stats.conflicts == 1
    assert [b for _, _, b in r.feed(frames[14], 0.0)] == [msg]
    assert r.feed(frames[11], 0.0) == [] and r.stats.duplicates == 1  # a surplus frame of a delivered message
