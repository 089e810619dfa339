"""Simulated AUV -> USV acoustic links: serialisation at a bit rate, propagation delay, and faults.

:class:`AcousticLink` is one modem on a channel of its own: frames are transmitted one after another (a
frame sent while the modem is busy waits its turn). :class:`SharedChannel` is the one acoustic channel all
AUVs share: time-division slots, one per AUV in turn, so each AUV gets 1/N of the bit rate; an AUV's frames
wait in its sender queue for its slots and are dropped (and counted) when they have waited too long.

Either way a frame reaches the receiver after its last bit plus the propagation delay (range / sound speed,
or ``latency_s`` without a range), and may be lost (on the shared channel also with a probability growing
with range), duplicated, held back (reordered) or corrupted with bit
flips, each with its own probability from ``LinkConfig``. Lost frames still occupy the channel. Times are
seconds on one reference clock (convert robot clocks with :class:`tools.clocks.ClockModel`).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from protocol.errors import ConfigError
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


@dataclass(slots=True)
class ChannelStats(LinkStats):
    """One AUV's share of a shared channel: the link counters, frames its queue dropped by age, and how
    long sent frames waited for their slot (seconds)."""

    dropped_age: int = 0
    wait_s_total: float = 0.0
    wait_s_max: float = 0.0

    def as_dict(self) -> dict[str, float]:  # type: ignore[override]
        return asdict(self)


class _Faults:
    """The per-frame faults of ``LinkConfig``, drawn from one generator, into one arrival queue."""

    def __init__(self, cfg: LinkConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.queue: list[tuple[float, int, str, bytes]] = []
        self._order = itertools.count()

    def transmit(self, st: LinkStats, robot: str, frame: bytes, end_s: float, range_m: float | None, range_loss: bool) -> None:
        """A frame whose last bit leaves at end_s: lost (with ``range_loss``, more so the farther it goes), or
        queued for arrival (with its faults)."""
        c, rng = self.cfg, self.rng
        st.sent += 1
        st.bytes_sent += len(frame)
        p_loss = c.loss
        if range_loss and range_m is not None and c.loss_range_m > 0:
            p_loss = 1.0 - (1.0 - c.loss) * math.exp(-range_m / c.loss_range_m)
        if rng.random() < p_loss:
            st.lost += 1
            return
        arrival = end_s + (c.latency_s if range_m is None else range_m / c.sound_speed_mps)
        if rng.random() < c.reorder:
            st.reordered += 1
            arrival += rng.uniform(0.0, c.reorder_delay_s)
        copies = [arrival]
        if rng.random() < c.dup:
            st.duplicated += 1
            copies.append(arrival + rng.uniform(0.0, c.dup_delay_s))
        for t in copies:
            heapq.heappush(self.queue, (t, next(self._order), robot, self._maybe_flip(st, bytes(frame))))

    def _maybe_flip(self, st: LinkStats, frame: bytes) -> bytes:
        if not frame or self.rng.random() >= self.cfg.bitflip:
            return frame
        n = int(self.rng.integers(1, min(self.cfg.bitflip_max_bits, 8 * len(frame)) + 1))
        bits = self.rng.choice(8 * len(frame), size=n, replace=False)
        b = np.frombuffer(frame, dtype=np.uint8).copy()
        np.bitwise_xor.at(b, bits // 8, (1 << (bits % 8)).astype(np.uint8))
        st.corrupted += 1
        st.bits_flipped += n
        return b.tobytes()

    def pop_until(self, t_s: float) -> list[tuple[float, str, bytes]]:
        out = []
        while self.queue and self.queue[0][0] <= t_s:
            t, _, robot, f = heapq.heappop(self.queue)
            out.append((t, robot, f))
        return out


class AcousticLink:
    """One half-duplex link: ``send`` frames at their times, collect them with ``deliver_until``."""

    def __init__(self, cfg: LinkConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.stats = LinkStats()
        self._free_at = -np.inf
        self._faults = _Faults(cfg, rng)

    def send(self, frame: bytes, t_s: float, range_m: float | None = None) -> float:
        """Transmit ``frame`` at ``t_s`` (or when the modem is free); returns the end of its transmission."""
        start = max(float(t_s), self._free_at)
        self._free_at = end = start + 8.0 * len(frame) / self.cfg.bandwidth_bps
        self._faults.transmit(self.stats, "", frame, end, range_m, range_loss=False)
        return end

    def deliver_until(self, t_s: float) -> list[tuple[float, bytes]]:
        """Every copy arriving at or before ``t_s``, in arrival order, as ``(t_arrival, frame)``."""
        out = [(t, f) for t, _, f in self._faults.pop_until(t_s)]
        self.stats.delivered += len(out)
        return out


class SharedChannel:
    """One acoustic channel shared by `robots` in TDMA: robot i transmits only in its slots, which start at
    i * slot_s + k * N * slot_s (seconds since the UNIX epoch, reference clock) and leave ``guard_s`` at
    their end silent. A frame is sent in the first slot of its robot that has room for all of it after the
    frames queued before it; one that would wait longer than ``max_age_s`` is dropped from the queue instead.

    Calls must come in non-decreasing time (per robot for ``send``).
    """

    def __init__(self, cfg: LinkConfig, robots: Sequence[str], rng: np.random.Generator) -> None:
        if not robots or len(set(robots)) != len(robots):
            raise ConfigError(f"a shared channel needs distinct robots, got {list(robots)}")
        if cfg.guard_s >= cfg.slot_s:
            raise ConfigError(f"link guard_s {cfg.guard_s} must be shorter than slot_s {cfg.slot_s}")
        self.cfg = cfg
        self.robots = list(robots)
        self.stats = {r: ChannelStats() for r in self.robots}
        self._cycle_s = cfg.slot_s * len(self.robots)
        self._free_at = dict.fromkeys(self.robots, -math.inf)
        self._faults = _Faults(cfg, rng)

    def slot_start(self, robot: str, t_s: float) -> float:
        """Start of the robot's slot that contains t_s, or of the last one before it."""
        phase = self.robots.index(robot) * self.cfg.slot_s
        return phase + math.floor((t_s - phase) / self._cycle_s) * self._cycle_s

    def send(self, robot: str, frame: bytes, t_ref_s: float, range_m: float | None = None) -> float | None:
        """Queue ``frame`` of ``robot`` at ``t_ref_s`` (receiver at ``range_m``); returns the end of its
        transmission, or None when the queue drops it by age."""
        if robot not in self.stats:
            raise ConfigError(f"robot {robot!r} has no slot on the channel (robots: {', '.join(self.robots)})")
        c, st = self.cfg, self.stats[robot]
        duration = 8.0 * len(frame) / c.bandwidth_bps
        usable = c.slot_s - c.guard_s
        if duration > usable:
            raise ConfigError(
                f"a {len(frame)}-byte frame takes {duration:.3f} s at {c.bandwidth_bps:g} bit/s, more than "
                f"a slot's {usable:.3f} s (slot_s - guard_s)"
            )
        start = max(float(t_ref_s), self._free_at[robot])
        slot = self.slot_start(robot, start)
        if start + duration > slot + usable:
            start = slot + self._cycle_s
        wait = start - float(t_ref_s)
        if wait > c.max_age_s:
            st.dropped_age += 1
            return None
        st.wait_s_total += wait
        st.wait_s_max = max(st.wait_s_max, wait)
        self._free_at[robot] = end = start + duration
        self._faults.transmit(st, robot, frame, end, range_m, range_loss=True)
        return end

    def deliver_until(self, t_ref_s: float) -> list[tuple[float, str, bytes]]:
        """Every copy arriving at or before ``t_ref_s``, in arrival order, as ``(t_arrival_ref_s, robot, frame)``."""
        out = self._faults.pop_until(t_ref_s)
        for _, robot, _ in out:
            self.stats[robot].delivered += 1
        return out

    def as_dict(self) -> dict[str, dict[str, float]]:
        """Per-robot counters."""
        return {r: s.as_dict() for r, s in self.stats.items()}
