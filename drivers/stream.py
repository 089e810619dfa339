"""What every streaming decoder shares: its counters, the resync loop, the framer and the parser bases.

A decoder takes bytes in chunks split anywhere and returns the records completed so far. It never raises
on bad bytes, never loops forever and never allocates from an unchecked length field; it counts instead.

Two layers, one way of counting for every byte-stream sensor (Nortek, Oculus, VectorNav, MAVLink):

- a :class:`ScanFramer` turns bytes into complete wire units exactly as on the wire (what the recorder
  stores): ``stats.accepted`` counts units, ``stats.rejected`` candidates that failed their check,
  ``stats.skipped_bytes`` every byte not emitted in a unit (resync garbage, rejected starts, banners);
- a :class:`UnitParser` decodes the framer's units into records: ``stats.accepted`` counts records returned,
  ``stats.rejected`` the framer's rejects plus framed units that did not decode, ``stats.skipped_bytes`` is
  the framer's.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import ClassVar, Generic, Protocol, TypeVar

R = TypeVar("R")


@dataclass(slots=True)
class ParserStats:
    """Counts of a streaming decoder: units accepted, units rejected, garbage bytes skipped while resyncing."""

    accepted: int = 0
    rejected: int = 0
    skipped_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Framer(Protocol):
    """Bytes in, complete wire units out, each exactly as it was on the wire (what the recorder stores)."""

    stats: ParserStats

    def feed(self, data: bytes) -> list[bytes]: ...


# What a framer's ``unit_at(buf, pos)`` says of the candidate that starts at a sync match: incomplete (NEED), a
# unit of n bytes (OK), a unit of n bytes that fails its check (BAD: rejected), or not a unit at all (NOT: skip
# max(n, 1) bytes without counting a reject).
NEED, OK, BAD, NOT = range(4)
UnitAt = Callable[[bytearray, int], tuple[int, int]]


def scan_units(buf: bytearray, sync: re.Pattern[bytes], unit_at: UnitAt, stats: ParserStats) -> list[bytes]:
    """The resync loop byte-stream framers share: find the next sync pattern, ask ``unit_at`` what starts there,
    emit complete units exactly as on the wire, count rejects and skipped bytes, resume one byte after a bad
    start. Consumes what it has decided from ``buf`` (in place) and keeps an incomplete tail."""
    out: list[bytes] = []
    pos = 0
    while True:
        m = sync.search(buf, pos)
        if m is None:
            stats.skipped_bytes += len(buf) - pos
            pos = len(buf)
            break
        stats.skipped_bytes += m.start() - pos
        pos = m.start()
        status, n = unit_at(buf, pos)
        if status == NEED:
            break
        if status == OK:
            out.append(bytes(buf[pos : pos + n]))
            stats.accepted += 1
            pos += n
            continue
        step = max(n, 1) if status == NOT else 1
        stats.rejected += status == BAD
        stats.skipped_bytes += step
        pos += step
    del buf[:pos]
    return out


class ScanFramer:
    """A byte-stream framer on :func:`scan_units`: a subclass gives ``SYNC_PATTERN`` and ``_unit_at``."""

    SYNC_PATTERN: ClassVar[re.Pattern[bytes]]

    def __init__(self) -> None:
        self.stats = ParserStats()
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes buffered while waiting for the rest of a unit."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop a partial unit (the link was reopened), counting its bytes as skipped."""
        self.stats.skipped_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes) -> list[bytes]:
        """Consume a chunk; return every complete unit it finished. Never raises on bad bytes."""
        self._buf += data
        return scan_units(self._buf, self.SYNC_PATTERN, self._unit_at, self.stats)

    def _unit_at(self, buf: bytearray, pos: int) -> tuple[int, int]:
        raise NotImplementedError


class UnitParser(Generic[R]):
    """Bytes in, records out: a :class:`ScanFramer`, then ``decode`` on each unit (None: not a record).

    A unit that decodes to None counts as rejected; a parser that returns only some kinds of valid unit sets
    ``UNDECODED_IS_REJECTED = False`` and reads their count from ``undecoded`` instead.
    """

    UNDECODED_IS_REJECTED: ClassVar[bool] = True

    def __init__(self, framer: ScanFramer) -> None:
        self.framer = framer
        self.undecoded = 0

    def decode(self, unit: bytes) -> R | None:
        """The record of one framed unit, or None."""
        raise NotImplementedError

    @property
    def stats(self) -> ParserStats:
        f = self.framer.stats
        rejected = f.rejected + (self.undecoded if self.UNDECODED_IS_REJECTED else 0)
        return ParserStats(f.accepted - self.undecoded, rejected, f.skipped_bytes)

    def feed(self, data: bytes) -> list[R]:
        """Consume a chunk; return every record it completed. Never raises on bad bytes."""
        out: list[R] = []
        for unit in self.framer.feed(data):
            record = self.decode(unit)
            if record is None:
                self.undecoded += 1
            else:
                out.append(record)
        return out
