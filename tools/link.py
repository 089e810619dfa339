"""A simulated AUV -> USV acoustic link: serialisation at a bit rate, propagation delay, and faults.

Frames are transmitted one after another (a frame sent while the modem is busy waits its turn), reach the
receiver ``latency`` after their last bit, and may be lost, duplicated, held back (reordered) or corrupted
with bit flips, each with its own probability from ``LinkConfig``. Lost frames still occupy the channel.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import asdict, dataclass

import numpy as np

from tools.link_config import LinkConfig


@dataclass(slots=True)
class LinkStats:
    """What the link did: frames sent, delivered copies, and each kind of fault it applied."""

    sent: int = 0
    bytes_sent: int = 0
    delivered: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    bits_flipped: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class AcousticLink:
    """One half-duplex link: ``send`` frames at their times, collect them with ``deliver_until``."""

    def __init__(self, cfg: LinkConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.stats = LinkStats()
        self._free_at = -np.inf
        self._queue: list[tuple[float, int, bytes]] = []
        self._order = itertools.count()

    def send(self, frame: bytes, t_s: float, range_m: float | None = None) -> float:
        """Transmit ``frame`` at ``t_s`` (or when the modem is free); returns the end of its transmission."""
        c, rng, st = self.cfg, self.rng, self.stats
        start = max(float(t_s), self._free_at)
        self._free_at = end = start + 8.0 * len(frame) / c.bandwidth_bps
        st.sent += 1
        st.bytes_sent += len(frame)
        if rng.random() < c.loss:
            st.lost += 1
            return end
        arrival = end + (c.latency_s if range_m is None else range_m / c.sound_speed_mps)
        if rng.random() < c.reorder:
            st.reordered += 1
            arrival += rng.uniform(0.0, c.reorder_delay_s)
        copies = [arrival]
        if rng.random() < c.dup:
            st.duplicated += 1
            copies.append(arrival + rng.uniform(0.0, c.dup_delay_s))
        for t in copies:
            heapq.heappush(self._queue, (t, next(self._order), self._maybe_flip(bytes(frame))))
        return end

    def _maybe_flip(self, frame: bytes) -> bytes:
        if not frame or self.rng.random() >= self.cfg.bitflip:
            return frame
        n = int(self.rng.integers(1, min(self.cfg.bitflip_max_bits, 8 * len(frame)) + 1))
        bits = self.rng.choice(8 * len(frame), size=n, replace=False)
        b = np.frombuffer(frame, dtype=np.uint8).copy()
        np.bitwise_xor.at(b, bits // 8, (1 << (bits % 8)).astype(np.uint8))
        self.stats.corrupted += 1
        self.stats.bits_flipped += n
        return b.tobytes()

    def deliver_until(self, t_s: float) -> list[tuple[float, bytes]]:
        """Every copy arriving at or before ``t_s``, in arrival order, as ``(t_arrival, frame)``."""
        out = []
        while self._queue and self._queue[0][0] <= t_s:
            t, _, f = heapq.heappop(self._queue)
            out.append((t, f))
        self.stats.delivered += len(out)
        return out
