"""``waterline decode oculus|dvl``: byte chunks (a raw capture, or the units of an MCAP channel) -> JSON lines."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from drivers.nortek import NortekParser
from drivers.oculus import OculusParser, OculusPing

CHUNK = 1 << 20


def read_chunks(path: Path, size: int = CHUNK) -> Iterator[bytes]:
    """A file's bytes in chunks."""
    with open(path, "rb") as f:
        while chunk := f.read(size):
            yield chunk


def decode_oculus(chunks: Iterable[bytes], out: Path | None = None) -> Iterator[dict[str, Any]]:
    """One JSON object per decoded Oculus message, then ``{"summary": ...}``; with ``out``, each ping's polar
    image (nRanges x nBeams, as sent) is written to ``out/ping_NNNN.npy``."""
    parser = OculusParser()
    pings = 0
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    for chunk in chunks:
        for msg in parser.feed(chunk):
            record = msg.as_json()
            if isinstance(msg, OculusPing) and out is not None:
                path = out / f"ping_{pings:04d}.npy"
                np.save(path, msg.image)
                record["image_file"] = str(path)
            pings += isinstance(msg, OculusPing)
            yield record
    s = parser.stats
    yield {
        "summary": {
            "decoded": s.accepted,
            "rejected": s.rejected,
            "skipped_bytes": s.skipped_bytes,
            "pings": pings,
            "trailing_bytes": parser.framer.pending,
        }
    }


def decode_dvl(chunks: Iterable[bytes]) -> Iterator[dict[str, Any]]:
    """One JSON object per decoded DVL record (binary DF21/DF22 or $PNORBT/$PNORWT), then ``{"summary": ...}``."""
    parser = NortekParser()
    for chunk in chunks:
        for rec in parser.feed(chunk):
            yield rec.as_json()
    s = parser.stats
    yield {
        "summary": {
            "decoded": s.accepted,
            "rejected": s.rejected,
            "skipped_bytes": s.skipped_bytes,
            "trailing_bytes": parser.framer.pending,
        }
    }
