"""Repetition and erasure coding: the AUV's defences against loss, since it never hears back."""

from __future__ import annotations

import numpy as np

from protocol.config import FrameConfig
from protocol.frames import Reassembler, fragment
from tools.link import AcousticLink
from tools.link_config import LinkConfig


def _delivered(repeats: int, seed: int = 3, parity: float = 0.0) -> tuple[int, int]:
    cfg = FrameConfig(frame_size=64, repeats=repeats, parity=parity)
    link = AcousticLink(LinkConfig(loss=0.3, dup=0.1, reorder=0.1, bitflip=0.1, bandwidth_bps=1e6), np.random.default_rng(seed))
    rx = Reassembler(cfg)
    rng = np.random.default_rng(seed)
    sent = {}
    for seq in range(200):
        msg = rng.integers(0, 256, size=int(rng.integers(150, 300)), dtype=np.uint8).tobytes()
        sent[seq] = msg
        for f in fragment(msg, 7, seq, cfg) * cfg.repeats:
            link.send(f, seq * 10.0)
    got = [(s, m) for t, f in link.deliver_until(float("inf")) for _, s, m in rx.feed(f, t)]
    assert all(sent[s] == m for s, m in got), "a wrong message was accepted"
    assert len({s for s, _ in got}) == len(got), "a message was delivered twice"
    return len(got), rx.stats.duplicates


def test_repeats_recover_messages_under_30_percent_loss_and_never_accept_a_wrong_one() -> None:
    once, _ = _delivered(1)
    four, dups = _delivered(4)
    assert once < 0.3 * 200  # 4-5 frames per message at 30 % loss and 10 % corruption: most are lost
    assert four > 0.8 * 200 and four > 3 * once
    assert dups > 0


def test_parity_beats_repetition_at_the_same_bandwidth() -> None:
    twice, _ = _delivered(2)  # two copies of 4-6 frames
    coded, _ = _delivered(1, parity=1.0)  # the same number of frames: k data + k parity
    assert coded > 0.75 * 200 and coded > 1.4 * twice, (coded, twice)
