"""What every streaming decoder shares: its counters and the shape of its interface.

A decoder takes bytes in chunks split anywhere and returns the records completed so far. It never raises
on bad bytes, never loops forever and never allocates from an unchecked length field; it counts instead.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol, TypeVar

R_co = TypeVar("R_co", covariant=True)


@dataclass(slots=True)
class ParserStats:
    """Counts of a streaming decoder: units accepted, units rejected, garbage bytes skipped while resyncing."""

    accepted: int = 0
    rejected: int = 0
    skipped_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class StreamParser(Protocol[R_co]):
    """Bytes in, records out."""

    stats: ParserStats

    def feed(self, data: bytes) -> list[R_co]:
        """Consume a chunk; return every record it completed. Never raises on bad bytes."""
        ...


class Framer(Protocol):
    """Bytes in, complete wire units out, each exactly as it was on the wire (what the recorder stores)."""

    stats: ParserStats

    def feed(self, data: bytes) -> list[bytes]: ...


class JsonRecord(Protocol):
    """A decoded record that ``waterline decode`` can print."""

    def as_json(self) -> dict[str, Any]: ...


# What a framer's ``unit_at(buf, pos)`` says of the candidate that starts at a sync match: incomplete, a unit of n
# bytes, a unit that fails its check (rejected), or not a unit at all (skipped).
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
        stats.rejected += status == BAD
        stats.skipped_bytes += 1
        pos += 1
    del buf[:pos]
    return out
