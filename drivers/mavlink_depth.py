"""Bar02 depth via MAVLink (ArduSub ``SCALED_PRESSURE2``): framing, tlog reading, depth, encoder.

Frames (docs/WIRE_FORMATS.md §5): MAVLink 1 ``FE len seq sys comp msgid payload crc16`` (8 + len bytes) and MAVLink 2
``FD len incompat compat seq sys comp msgid(3) payload crc16 [signature 13]`` (12 + len [+ 13] bytes). The
framer slices a frame from its length byte and lets pymavlink validate it (X.25 CRC with the message's
CRC_EXTRA); a frame of a message the dialect does not know cannot be validated and is rejected.

ArduSub sends the external depth sensor (Bar02/Bar30) as ``SCALED_PRESSURE2`` and overloads
``SCALED_PRESSURE3`` with the water temperature (press_abs = 0), so SCALED_PRESSURE3 is never a depth source.
"""

from __future__ import annotations

import mmap
import re
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.stream import BAD, NEED, NOT, OK, ParserStats, ScanFramer, UnitParser
from protocol.errors import DecodeError, WaterlineError

STX_V1 = 0xFE
STX_V2 = 0xFD
_STX_RE = re.compile(rb"[\xfd\xfe]")
DepthMessage = Literal["SCALED_PRESSURE", "SCALED_PRESSURE2"]


class DepthConfig(BaseModel):
    """How a MAVLink pressure message becomes a depth."""

    model_config = ConfigDict(extra="forbid")

    message: DepthMessage = Field(
        "SCALED_PRESSURE2",
        description="MAVLink message carrying the external depth sensor (ArduSub: SCALED_PRESSURE2; "
        "SCALED_PRESSURE3 is water temperature and never a depth).",
    )
    fluid_density: float = Field(1025.0, gt=0, description="Water density, kg/m^3 (fresh 997, sea 1025).")
    surface_pressure_hpa: float = Field(1013.25, gt=0, description="Atmospheric pressure at the surface, hPa.")
    g: float = Field(9.80665, gt=0, description="Gravity, m/s^2.")

    @model_validator(mode="before")
    @classmethod
    def _drop_listen(cls, data: Any) -> Any:
        """``listen`` named the live link before ``live.robots.<robot>.mavlink.connection`` did; it is ignored."""
        if isinstance(data, dict) and "listen" in data:
            warnings.warn(
                "depth.listen is ignored: the live MAVLink link is live.robots.<robot>.mavlink.connection",
                DeprecationWarning,
                stacklevel=2,
            )
            data = {k: v for k, v in data.items() if k != "listen"}
        return data


def _frame_length(buf: bytes | bytearray | mmap.mmap, pos: int) -> int:
    """Length of the frame starting at ``pos`` from its header; 0 if more bytes are needed, -1 if not a frame."""
    if len(buf) < pos + 3:
        return 0
    if buf[pos] == STX_V1:
        return 8 + buf[pos + 1]
    flags = buf[pos + 2]
    if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
        return -1
    return 12 + buf[pos + 1] + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if flags else 0)


class _Validator:
    """pymavlink's decoder used as the frame validator (CRC with CRC_EXTRA, known message id)."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)

    def decode(self, frame: bytes) -> mavlink.MAVLink_message | None:
        try:
            msg = self._mav.decode(bytearray(frame))
        except Exception:  # pymavlink raises MAVError, struct.error, UnicodeError... on bad bytes
            return None
        return None if isinstance(msg, mavlink.MAVLink_unknown) else msg


_VALIDATOR = _Validator()


def decode_frame(frame: bytes) -> mavlink.MAVLink_message:
    """Decode one complete frame with pymavlink; raises :class:`DecodeError` if invalid."""
    if _frame_length(frame, 0) != len(frame) or frame[:1] not in (b"\xfd", b"\xfe"):
        raise DecodeError(f"MAVLink: {len(frame)} B is not one complete frame")
    msg = _VALIDATOR.decode(frame)
    if msg is None:
        raise DecodeError("MAVLink: bad CRC or unknown message id")
    return msg


class MavlinkFramer(ScanFramer):
    """Bytes in, validated MAVLink v1/v2 frames out (exactly as on the wire, signed ones included).

    On a bad frame the framer counts a rejection and resumes one byte after its start marker.
    """

    SYNC_PATTERN = _STX_RE

    def __init__(self) -> None:
        super().__init__()
        self._validator = _Validator()

    def _unit_at(self, buf: bytearray, pos: int) -> tuple[int, int]:
        n = _frame_length(buf, pos)
        if n < 0:
            return NOT, 0  # not a plausible header: skip the marker without counting a reject
        if n == 0 or len(buf) < pos + n:
            return NEED, 0
        return (OK if self._validator.decode(bytes(buf[pos : pos + n])) is not None else BAD), n


# ---------------------------------------------------------------------------------------------- depth


def depth_from_scaled_pressure(press_abs_hpa: float, config: DepthConfig) -> float:
    """Depth in metres (positive down) from absolute pressure: (p - p_surface) / (rho g)."""
    return (press_abs_hpa - config.surface_pressure_hpa) * 100.0 / (config.fluid_density * config.g)


@dataclass(frozen=True, slots=True)
class DepthReading:
    """One depth sample: autopilot boot time (ms), absolute pressure (hPa), temperature (°C), depth (m)."""

    time_boot_ms: int
    pressure_hpa: float
    temperature_c: float
    depth_m: float

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "depth",
            "time_boot_ms": self.time_boot_ms,
            "pressure_hpa": self.pressure_hpa,
            "temperature_c": self.temperature_c,
            "depth_m": self.depth_m,
        }


def depth_from_message(msg: Any, config: DepthConfig | None = None) -> DepthReading | None:
    """The :class:`DepthReading` of a decoded pymavlink message, or None if it is not the configured type."""
    cfg = config or DepthConfig()
    if msg.get_type() != cfg.message:
        return None
    return DepthReading(
        time_boot_ms=int(msg.time_boot_ms),
        pressure_hpa=float(msg.press_abs),
        temperature_c=msg.temperature / 100.0,
        depth_m=depth_from_scaled_pressure(float(msg.press_abs), cfg),
    )


def depth_from_frame(frame: bytes, config: DepthConfig | None = None) -> DepthReading | None:
    """The :class:`DepthReading` in one wire frame (None if another message); :class:`DecodeError` if invalid."""
    return depth_from_message(decode_frame(frame), config)


class DepthParser(UnitParser[DepthReading]):
    """Streaming decoder: MAVLink bytes in, :class:`DepthReading` out. ``stats.accepted`` counts readings,
    ``rejected`` bad frames; other valid messages are not rejected but counted in ``other_messages``."""

    UNDECODED_IS_REJECTED = False

    def __init__(self, config: DepthConfig | None = None) -> None:
        super().__init__(MavlinkFramer())
        self.config = config or DepthConfig()

    @property
    def other_messages(self) -> int:
        return self.undecoded

    def decode(self, unit: bytes) -> DepthReading | None:
        return depth_from_frame(unit, self.config)


def message_json(frame: bytes) -> dict[str, Any]:
    """A frame as JSON (pymavlink's ``to_dict``, bytes fields as hex) for ``waterline decode mavlink``."""
    d = decode_frame(frame).to_dict()
    return {k: (v.hex() if isinstance(v, bytes | bytearray) else v) for k, v in d.items()}


# ---------------------------------------------------------------------------------------------- tlog


@dataclass(frozen=True, slots=True)
class TlogRecord:
    """One tlog entry: the logger's UNIX time (µs) and the frame exactly as received."""

    timestamp_us: int
    frame: bytes


class TlogReader:
    """Iterate a ``.tlog`` (8-byte big-endian µs timestamp + one MAVLink frame, repeated).

    A structurally complete frame that fails validation is one BAD_DATA (``stats.rejected``) and is skipped
    whole, as pymavlink does; otherwise the reader resyncs on the next position where a timestamp is followed
    by a valid frame. The file is memory-mapped, not read into memory.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise WaterlineError(f"tlog {self.path} does not exist")
        self.stats = ParserStats()

    def __iter__(self) -> Iterator[TlogRecord]:
        self.stats = st = ParserStats()
        with self.path.open("rb") as f:
            if self.path.stat().st_size == 0:
                return
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                validator = _Validator()
                pos, size = 0, len(buf)
                while pos + 8 < size:
                    frame = self._frame_at(buf, pos + 8, validator)
                    if frame is not None:
                        st.accepted += 1
                        yield TlogRecord(int.from_bytes(buf[pos : pos + 8], "big"), frame)
                        pos += 8 + len(frame)
                        continue
                    st.rejected += 1
                    nxt = self._next_record(buf, pos, validator)
                    st.skipped_bytes += min(nxt, size) - pos
                    pos = nxt
                st.skipped_bytes += max(0, size - pos)

    def _next_record(self, buf: mmap.mmap, pos: int, validator: _Validator) -> int:
        """Where to go on after a bad record at ``pos``: past its frame if a valid record follows, else resync."""
        n = _frame_length(buf, pos + 8) if buf[pos + 8] in (STX_V1, STX_V2) else -1
        nxt = pos + 8 + n
        if n > 0 and (nxt + 8 >= len(buf) or self._frame_at(buf, nxt + 8, validator) is not None):
            return nxt
        return self._resync(buf, pos + 1, validator)

    @staticmethod
    def _frame_at(buf: mmap.mmap, pos: int, validator: _Validator) -> bytes | None:
        if buf[pos] not in (STX_V1, STX_V2):
            return None
        n = _frame_length(buf, pos)
        if n <= 0 or pos + n > len(buf):
            return None
        frame = buf[pos : pos + n]
        return frame if validator.decode(frame) is not None else None

    def _resync(self, buf: mmap.mmap, start: int, validator: _Validator) -> int:
        """The next record start at or after ``start`` (a timestamp followed by a valid frame), or EOF."""
        pos = start
        while True:
            i = _find_stx(buf, pos + 8)
            if i < 0:
                return len(buf)
            if self._frame_at(buf, i, validator) is not None:
                return i - 8
            pos = i - 7


def _find_stx(buf: mmap.mmap, start: int) -> int:
    a, b = buf.find(b"\xfd", start), buf.find(b"\xfe", start)
    return min(a, b) if a >= 0 and b >= 0 else max(a, b)


def tlog_depth_readings(path: str | Path, config: DepthConfig | None = None) -> Iterator[tuple[int, DepthReading]]:
    """(tlog timestamp µs, reading) for every depth message of a tlog."""
    for rec in TlogReader(path):
        reading = depth_from_frame(rec.frame, config)
        if reading is not None:
            yield rec.timestamp_us, reading


def frames_json(
    frames: Iterable[tuple[bytes, dict[str, Any]]], stats: Callable[[], ParserStats], config: DepthConfig | None = None
) -> Iterator[dict[str, Any]]:
    """One JSON object per frame (``extra`` fields first, depth messages with ``depth_m``), then
    ``{"summary": {"decoded", "rejected", "skipped_bytes", "depth_readings"}}`` from ``stats()``."""
    cfg = config or DepthConfig()
    depth = 0
    for frame, extra in frames:
        out = {**extra, **message_json(frame)}
        reading = depth_from_frame(frame, cfg)
        if reading is not None:
            depth += 1
            out["depth_m"] = reading.depth_m
        yield out
    st = stats()
    yield {"summary": {"decoded": st.accepted, "rejected": st.rejected, "skipped_bytes": st.skipped_bytes,
                       "depth_readings": depth}}  # fmt: skip


def stream_json(chunks: Iterable[bytes], config: DepthConfig | None = None) -> Iterator[dict[str, Any]]:
    """:func:`frames_json` of a raw MAVLink byte stream given in chunks split anywhere."""
    framer = MavlinkFramer()
    frames: Iterator[tuple[bytes, dict[str, Any]]] = ((frame, {}) for chunk in chunks for frame in framer.feed(chunk))
    return frames_json(frames, lambda: framer.stats, config)


def decode_file_json(path: str | Path, config: DepthConfig | None = None) -> Iterator[dict[str, Any]]:
    """``waterline decode mavlink FILE``: one JSON object per message (a ``.tlog`` with its ``timestamp_us``,
    anything else as a raw MAVLink byte stream), depth messages with ``depth_m``, then
    ``{"summary": {"decoded", "rejected", "skipped_bytes", "depth_readings"}}``."""
    path = Path(path)
    if path.suffix == ".tlog":
        reader = TlogReader(path)
        yield from frames_json(((r.frame, {"timestamp_us": r.timestamp_us}) for r in reader), lambda: reader.stats, config)
        return
    with path.open("rb") as f:
        yield from stream_json(iter(lambda: f.read(1 << 16), b""), config)


# ---------------------------------------------------------------------------------------------- encoder


def encode_scaled_pressure2(
    time_boot_ms: int,
    press_abs_hpa: float,
    press_diff_hpa: float,
    temperature_cdeg: int,
    *,
    seq: int,
    sysid: int = 1,
    compid: int = 1,
    temperature_press_diff_cdeg: int = 0,
) -> bytes:
    """A MAVLink 2 ``SCALED_PRESSURE2`` frame as ArduSub sends it (payload zero-truncated by pymavlink)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq % 256
    msg = mavlink.MAVLink_scaled_pressure2_message(
        time_boot_ms, press_abs_hpa, press_diff_hpa, temperature_cdeg, temperature_press_diff_cdeg
    )
    return bytes(msg.pack(mav))
