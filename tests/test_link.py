"""Simulated acoustic link: timing, fault rates, counters, and the frame layer behind it."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from protocol.config import FrameConfig
from protocol.frames import Reassembler, fragment
from tools.link import AcousticLink
from tools.link_config import LinkConfig


def test_ideal_link_serialises_frames_and_adds_latency() -> None:
    link = AcousticLink(LinkConfig(bandwidth_bps=1000.0, latency_s=0.5), np.random.default_rng(0))
    frames = [bytes([i]) * 64 for i in range(5)]
    ends = [link.send(f, 10.0) for f in frames]
    np.testing.assert_allclose(ends, 10.0 + 0.512 * np.arange(1, 6))
    assert link.deliver_until(10.9) == []
    got = link.deliver_until(100.0)
    assert [f for _, f in got] == frames
    np.testing.assert_allclose([t for t, _ in got], np.array(ends) + 0.5)
    link.send(b"x" * 64, 200.0, range_m=3000.0)  # an idle modem starts at once; delay from the range
    ((t, _),) = link.deliver_until(300.0)
    assert t == pytest.approx(200.512 + 2.0)
    assert link.stats.sent == 6 and link.stats.delivered == 6 and link.stats.lost == 0


def test_fault_rates_and_counters() -> None:
    cfg = LinkConfig(loss=0.3, dup=0.2, reorder=0.25, bitflip=0.1, bandwidth_bps=1e6)
    link = AcousticLink(cfg, np.random.default_rng(42))
    n = 5000
    sent = {i: i.to_bytes(4, "little") * 8 for i in range(n)}
    for i, f in sent.items():
        link.send(f, i * 0.01)
    got = link.deliver_until(1e9)
    s = link.stats
    assert s.sent == n and s.delivered == len(got) == n - s.lost + s.duplicated
    assert s.lost / n == pytest.approx(0.3, abs=0.03)
    assert s.duplicated / (n - s.lost) == pytest.approx(0.2, abs=0.03)
    assert s.reordered / (n - s.lost) == pytest.approx(0.25, abs=0.03)
    assert s.corrupted / len(got) == pytest.approx(0.1, abs=0.02)

    def ident(f: bytes) -> int:  # 8 copies of the index and at most 3 flipped bits: the majority is right
        return Counter(f[k : k + 4] for k in range(0, 32, 4)).most_common(1)[0][0]

    flips = [sum(bin(a ^ b).count("1") for a, b in zip(f, sent[int.from_bytes(ident(f), "little")])) for _, f in got]
    assert max(flips) <= 3 and sum(x > 0 for x in flips) == s.corrupted and sum(flips) == s.bits_flipped
    order = [int.from_bytes(ident(f), "little") for _, f in got]
    assert any(b < a for a, b in zip(order, order[1:]))  # some frames overtaken
    assert all(a <= b for a, b in zip([t for t, _ in got], [t for t, _ in got][1:]))


def test_same_seed_same_run() -> None:
    def run(seed: int) -> list[tuple[float, bytes]]:
        link = AcousticLink(LinkConfig(loss=0.3, dup=0.3, reorder=0.3, bitflip=0.3), np.random.default_rng(seed))
        for i in range(200):
            link.send(bytes([i % 256]) * 32, i * 0.1)
        return link.deliver_until(1e9)

    assert run(3) == run(3) != run(4)


def test_frames_over_a_bad_link_give_only_right_messages() -> None:
    rng = np.random.default_rng(7)
    link = AcousticLink(LinkConfig(loss=0.3, dup=0.2, reorder=0.2, bitflip=0.2, bandwidth_bps=2000.0), rng)
    fcfg = FrameConfig(frame_size=64, key="team-secret-key")
    re = Reassembler(fcfg)
    msgs = {seq: rng.integers(0, 256, int(rng.integers(20, 200)), dtype=np.uint8).tobytes() for seq in range(60)}
    got = []
    for seq, m in msgs.items():
        for f in fragment(m, 1, seq, fcfg):
            link.send(f, seq * 5.0)
        for t, f in link.deliver_until(seq * 5.0 + 5.0):
            got += re.feed(f, t)
    for t, f in link.deliver_until(1e9):
        got += re.feed(f, t)
    assert got and all(msgs[seq] == body for _, seq, body in got)
    assert re.stats.rejected_crc > 0 and re.stats.duplicates > 0 and re.stats.frames == link.stats.delivered
