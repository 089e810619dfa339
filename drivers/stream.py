"""What every streaming decoder shares: its counters and the shape of its interface.

A decoder takes bytes in chunks split anywhere and returns the records completed so far. It never raises
on bad bytes, never loops forever and never allocates from an unchecked length field; it counts instead.
"""

from __future__ import annotations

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
