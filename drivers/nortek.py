"""Nortek DVL1000: binary records (AD2CP header, DF21 bottom track, DF22 water track) and $PNOR sentences.

Layouts are in docs/WIRE_FORMATS.md §3. One byte stream can carry binary records, ASCII sentences and the
"Nortek ... Data Interface" banner; :class:`NortekFramer` splits it into wire units and skips the rest.
"""

from __future__ import annotations

import calendar
import math
import re
import struct
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from drivers.nmea import nmea_checksum
from drivers.stream import BAD, NEED, NOT, OK, ScanFramer, UnitParser
from protocol.errors import DecodeError

SYNC = 0xA5
FAMILY = 0x10
ID_BOTTOM_TRACK = 0x1B  # DF21
ID_WATER_TRACK = 0x1D  # DF22
CHECKSUM_SEED = 0xB58C
HEADER10 = struct.Struct("<BBBBHHH")  # sync hdrSize id family dataSize(u16) dataChecksum headerChecksum
HEADER12 = struct.Struct("<BBBBIHH")  # the same with a u32 dataSize
DF21_DATA_SIZE = 212
DF21_RECORD_SIZE = 10 + DF21_DATA_SIZE  # 222
DF21 = struct.Struct("<BBIBBBBBBHHIIfff" + "4f" * 6 + "4f" * 5)
INVALID_VELOCITY = -32.768
INVALID_FOM = 10.0
DEFAULT_MAX_DATA_SIZE = 8192
DEFAULT_MAX_SENTENCE = 512
BANNER_PREFIX = b"Nortek"
BANNER_SUFFIX = b"Data Interface"
WAKEUP_BREAK = 0x2 << 28  # status bits 28-31 of the real in-air record


def nortek_checksum(data: bytes | bytearray | memoryview) -> int:
    """The Nortek 16-bit checksum: 0xB58C plus every LE u16 word, plus the odd last byte shifted left by 8."""
    n = len(data) // 2
    total = CHECKSUM_SEED + int(np.frombuffer(data, "<u2", n).sum(dtype=np.uint64))
    if len(data) % 2:
        total += data[-1] << 8
    return total & 0xFFFF


@dataclass(frozen=True, slots=True)
class NortekHeader:
    header_size: int
    record_id: int
    family: int
    data_size: int
    data_checksum: int
    header_checksum: int


def parse_header(buf: bytes | bytearray | memoryview, offset: int = 0) -> NortekHeader | None:
    """The header at ``offset`` if its sync, size, family and header checksum hold; else None."""
    if len(buf) - offset < 2 or buf[offset] != SYNC or buf[offset + 1] not in (10, 12):
        return None
    size = buf[offset + 1]
    if len(buf) - offset < size:
        return None
    fmt = HEADER10 if size == 10 else HEADER12
    _, _, rid, fam, dsize, dcs, hcs = fmt.unpack_from(buf, offset)
    if fam != FAMILY or nortek_checksum(buf[offset : offset + size - 2]) != hcs:
        return None
    return NortekHeader(size, rid, fam, dsize, dcs, hcs)


_SENTENCE = re.compile(rb"\$([^$*\r\n]{1,600})\*([0-9A-Fa-f]{2})\r?\n")


class NortekFramer(ScanFramer):
    """Bytes -> wire units: binary records (sync byte to end of data) and ``$...*XX\\r\\n`` sentences.

    A unit whose header or data checksum fails, or whose dataSize exceeds ``max_data_size``, is rejected and
    the scan resumes at the next byte. The "Nortek ... Data Interface" banner and other text are skipped.
    """

    SYNC_PATTERN = re.compile(rb"[\xa5$N]")

    def __init__(self, max_data_size: int = DEFAULT_MAX_DATA_SIZE, max_sentence: int = DEFAULT_MAX_SENTENCE) -> None:
        super().__init__()
        self.max_data_size = max_data_size
        self.max_sentence = max_sentence

    def _unit_at(self, buf: bytearray, i: int) -> tuple[int, int]:
        first = buf[i]
        if first == SYNC:
            return self._binary_at(buf, i)
        if first == ord("$"):
            return self._sentence_at(buf, i)
        return self._banner_at(buf, i)

    def _binary_at(self, buf: bytearray, i: int) -> tuple[int, int]:
        avail = len(buf) - i
        if avail < 2:
            return NEED, 0
        size = buf[i + 1]
        if size not in (10, 12):
            return NOT, 0
        if avail < size:
            return NEED, 0
        h = parse_header(buf, i)
        if h is None or h.data_size > self.max_data_size:
            return BAD, 0
        n = size + h.data_size
        if avail < n:
            return NEED, 0
        return (OK if nortek_checksum(memoryview(buf)[i + size : i + n]) == h.data_checksum else BAD), n

    def _line_end(self, buf: bytearray, i: int) -> int:
        """Index just past the next LF within ``max_sentence`` bytes; 0 = wait; -1 = none in range."""
        j = buf.find(b"\n", i, i + self.max_sentence)
        if j >= 0:
            return j + 1
        return 0 if len(buf) - i < self.max_sentence else -1

    def _sentence_at(self, buf: bytearray, i: int) -> tuple[int, int]:
        if len(buf) - i < 2:
            return NEED, 0
        if not 0x41 <= buf[i + 1] <= 0x5A:  # a talker starts with an upper-case letter; a lone '$' is noise
            return NOT, 0
        end = self._line_end(buf, i)
        if end == 0:
            return NEED, 0
        m = _SENTENCE.match(buf, i, end) if end > 0 else None
        if m is None or m.end() != end or nmea_checksum(m.group(1)) != int(m.group(2), 16):
            return BAD, 0
        return OK, end - i

    def _banner_at(self, buf: bytearray, i: int) -> tuple[int, int]:
        head = bytes(buf[i : i + len(BANNER_PREFIX)])
        if not BANNER_PREFIX.startswith(head):
            return NOT, 0
        if len(head) < len(BANNER_PREFIX):
            return NEED, 0
        end = self._line_end(buf, i)
        if end == 0:
            return NEED, 0
        if end > 0 and buf[i:end].rstrip(b"\r\n").endswith(BANNER_SUFFIX):
            return NOT, end - i  # the whole banner line is skipped
        return NOT, 0


def _validity(status: int) -> dict[str, Any]:
    bits = [(status >> k) & 1 == 1 for k in range(20)]
    return {
        "beam_vel_valid": tuple(bits[0:4]),
        "beam_dist_valid": tuple(bits[4:8]),
        "beam_fom_valid": tuple(bits[8:12]),
        "x_valid": bits[12],
        "y_valid": bits[13],
        "z1_valid": bits[14],
        "z2_valid": bits[15],
        "xyz_fom_valid": tuple(bits[16:20]),
    }


def _arr(x: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in x]


@dataclass(frozen=True, slots=True, eq=False)
class BottomTrack:
    """A DF21 bottom-track (or DF22 water-track, same layout) record. Velocities m/s in the DVL frame."""

    record_id: int
    version: int
    serial: int
    time: datetime  # UTC
    microsec: int
    n_beams: int
    error: int
    status: int
    sound_speed: float
    temperature: float
    pressure: float  # bar per WHOI (unverified: may be dbar)
    vel_beam: np.ndarray  # (4,)
    dist_beam: np.ndarray
    fom_beam: np.ndarray
    time_diff1_beam: np.ndarray
    time_diff2_beam: np.ndarray
    time_vel_est_beam: np.ndarray
    vel_xyzz: np.ndarray  # (4,) X, Y, Z1 (beams 1&3), Z2 (beams 2&4) as on the wire
    fom_xyzz: np.ndarray
    time_diff1_xyz: np.ndarray
    time_diff2_xyz: np.ndarray
    time_vel_est_xyz: np.ndarray
    beam_vel_valid: tuple[bool, ...]
    beam_dist_valid: tuple[bool, ...]
    beam_fom_valid: tuple[bool, ...]
    x_valid: bool
    y_valid: bool
    z1_valid: bool
    z2_valid: bool
    xyz_fom_valid: tuple[bool, ...]

    @property
    def kind(self) -> str:
        return "water_track" if self.record_id == ID_WATER_TRACK else "bottom_track"

    @property
    def stamp(self) -> float:
        """Ping time, s since the UNIX epoch."""
        return calendar.timegm(self.time.utctimetuple()) + self.microsec * 1e-6

    @property
    def vel_xyz(self) -> np.ndarray:
        """(vx, vy, vz) in m/s, vz = Z1 when valid, else Z2; check :attr:`valid` before use."""
        vz = self.vel_xyzz[2] if self.z1_valid else self.vel_xyzz[3]
        return np.array([self.vel_xyzz[0], self.vel_xyzz[1], vz])

    @property
    def valid(self) -> bool:
        """X, Y and a Z velocity flagged valid and none holding the invalid marker."""
        flags = self.x_valid and self.y_valid and (self.z1_valid or self.z2_valid)
        v = self.vel_xyz
        return bool(flags and np.all(np.isfinite(v)) and not np.any(np.isclose(v, INVALID_VELOCITY, rtol=0, atol=1e-3)))

    def as_json(self) -> dict[str, Any]:
        return {
            "type": self.kind,
            "serial": self.serial,
            "time": self.time.isoformat(),
            "stamp": self.stamp,
            "version": self.version,
            "n_beams": self.n_beams,
            "error": self.error,
            "status": f"0x{self.status:08X}",
            "valid": self.valid,
            "sound_speed": _arr(np.array([self.sound_speed]))[0],
            "temperature": _arr(np.array([self.temperature]))[0],
            "pressure": _arr(np.array([self.pressure]))[0],
            "vel_xyz": _arr(self.vel_xyz),
            "vel_xyzz": _arr(self.vel_xyzz),
            "fom_xyzz": _arr(self.fom_xyzz),
            "vel_beam": _arr(self.vel_beam),
            "dist_beam": _arr(self.dist_beam),
            "fom_beam": _arr(self.fom_beam),
            "x_valid": self.x_valid,
            "y_valid": self.y_valid,
            "z1_valid": self.z1_valid,
            "z2_valid": self.z2_valid,
            "beam_vel_valid": list(self.beam_vel_valid),
            "beam_dist_valid": list(self.beam_dist_valid),
            "beam_fom_valid": list(self.beam_fom_valid),
        }


def decode_df21(data: bytes) -> BottomTrack:
    """A complete DF21/DF22 record (header + 212 B) -> :class:`BottomTrack`; DecodeError if malformed."""
    h = parse_header(data)
    if h is None:
        raise DecodeError("Nortek record: bad sync, header size, family or header checksum")
    if h.record_id not in (ID_BOTTOM_TRACK, ID_WATER_TRACK) or h.data_size < DF21_DATA_SIZE:
        raise DecodeError(f"Nortek record id 0x{h.record_id:02X} size {h.data_size} is not DF21/DF22")
    body = memoryview(data)[h.header_size : h.header_size + h.data_size]
    if len(body) != h.data_size or nortek_checksum(body) != h.data_checksum:
        raise DecodeError("Nortek record: data checksum mismatch or truncated data")
    v = DF21.unpack_from(body)
    version, _offset, serial, year, month, day, hour, minute, sec, usec100, n_beams, error, status = v[:13]
    try:
        t = datetime(1900 + year, month + 1, day, hour, minute, sec, tzinfo=UTC)
    except ValueError as e:
        raise DecodeError(f"Nortek record: invalid date ({e})") from None
    floats = np.array(v[13:], np.float64)
    sos, temp, press = floats[:3]
    groups = floats[3:].reshape(11, 4)
    return BottomTrack(
        h.record_id,
        version,
        serial,
        t,
        usec100 * 100,
        n_beams,
        error,
        status,
        float(sos),
        float(temp),
        float(press),
        *groups,
        **_validity(status),
    )


def encode_df21(
    *,
    serial: int,
    stamp_unix: float,
    vel_xyz: np.ndarray,
    valid: bool,
    dist_beam: np.ndarray,
    fom: float = 0.002,
    sound_speed: float = 1500.0,
    temperature: float = 15.0,
    pressure: float = 0.0,
    vel_beam: np.ndarray | None = None,
) -> bytes:
    """A 222-byte DF21 record whose checksums verify (for the simulator).

    Invalid -> velocities -32.768, FOMs 10.0 and velocity/FOM status bits cleared, like the real in-air record.
    Distance bits follow ``dist_beam > 0``. Without ``vel_beam`` the beam velocities are marked invalid.
    """
    vel = np.asarray(vel_xyz, np.float64).reshape(3)
    dist = np.asarray(dist_beam, np.float64).reshape(4)
    status = WAKEUP_BREAK | int(np.dot(dist > 0, [1 << 4, 1 << 5, 1 << 6, 1 << 7]))
    if valid:
        vxyz = np.array([vel[0], vel[1], vel[2], vel[2]])
        fxyz = np.full(4, fom)
        status |= 0xF000 | 0xF0000
        if vel_beam is not None:
            vbeam, fbeam = np.asarray(vel_beam, np.float64).reshape(4), np.full(4, fom)
            status |= 0xF0F
        else:
            vbeam, fbeam = np.full(4, INVALID_VELOCITY), np.full(4, INVALID_FOM)
    else:
        vxyz, fxyz = np.full(4, INVALID_VELOCITY), np.full(4, INVALID_FOM)
        vbeam, fbeam = np.full(4, INVALID_VELOCITY), np.full(4, INVALID_FOM)
    whole = math.floor(stamp_unix)
    t = datetime.fromtimestamp(whole, UTC)
    usec100 = min(int(round((stamp_unix - whole) * 1e4)), 9999)
    zeros = np.zeros(4)
    floats = np.concatenate(
        [[sound_speed, temperature, pressure], vbeam, dist, fbeam, zeros, zeros, zeros, vxyz, fxyz, zeros, zeros, zeros]
    )
    body = DF21.pack(
        1, 36, serial, t.year - 1900, t.month - 1, t.day, t.hour, t.minute, t.second, usec100, 4, 0, status, *floats.tolist()
    )
    head = struct.pack("<BBBBHH", SYNC, 10, ID_BOTTOM_TRACK, FAMILY, len(body), nortek_checksum(body))
    return head + struct.pack("<H", nortek_checksum(head)) + body


# ---- ASCII ($PNOR...) --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PnorBeam:
    """$PNORBT0/1: one beam's bottom track."""

    kind: str
    beam: int
    time: datetime
    dt1: float
    dt2: float
    beam_velocity: float
    fom: float
    distance: float
    status: int

    @property
    def valid(self) -> bool:
        return not math.isclose(self.beam_velocity, INVALID_VELOCITY, abs_tol=1e-3)

    def as_json(self) -> dict[str, Any]:
        return {
            "type": self.kind,
            "beam": self.beam,
            "time": self.time.isoformat(),
            "dt1": self.dt1,
            "dt2": self.dt2,
            "beam_velocity": self.beam_velocity,
            "fom": self.fom,
            "distance": self.distance,
            "status": f"0x{self.status:08X}",
            "valid": self.valid,
        }


@dataclass(frozen=True, slots=True)
class PnorSummary:
    """$PNORBT3/4, $PNORWT3/4: times, sound speed, direction, FOM, vertical distance."""

    kind: str
    dt1: float
    dt2: float
    sound_speed: float
    direction: float
    fom: float
    distance: float

    def as_json(self) -> dict[str, Any]:
        return {
            "type": self.kind,
            "dt1": self.dt1,
            "dt2": self.dt2,
            "sound_speed": self.sound_speed,
            "direction": self.direction,
            "fom": self.fom,
            "distance": self.distance,
        }


@dataclass(frozen=True, slots=True)
class PnorVelocity:
    """$PNORBT6/7/8/9, $PNORWT6/7/8/9: XYZ velocity with distances (8/9 add battery, sound speed, p, T, status)."""

    kind: str
    stamp: float  # ping time, s since the UNIX epoch
    dt1: float
    dt2: float
    vel_xyz: tuple[float, float, float]
    fom: float
    dist_beam: tuple[float, float, float, float]
    battery_voltage: float | None = None
    sound_speed: float | None = None
    pressure: float | None = None
    temperature: float | None = None
    status: int | None = None

    @property
    def valid(self) -> bool:
        return not any(math.isclose(v, INVALID_VELOCITY, abs_tol=1e-3) for v in self.vel_xyz)

    def as_json(self) -> dict[str, Any]:
        return {
            "type": self.kind,
            "stamp": self.stamp,
            "dt1": self.dt1,
            "dt2": self.dt2,
            "vel_xyz": list(self.vel_xyz),
            "fom": self.fom,
            "dist_beam": list(self.dist_beam),
            "battery_voltage": self.battery_voltage,
            "sound_speed": self.sound_speed,
            "pressure": self.pressure,
            "temperature": self.temperature,
            "status": None if self.status is None else f"0x{self.status:08X}",
            "valid": self.valid,
        }


PnorSentence = PnorBeam | PnorSummary | PnorVelocity


def _ddmmyy_time(date: str, clock: str) -> datetime:
    """DDMMYY + hhmmss.ssss -> UTC datetime (pynmea2's reading of DF350/351; one vendor table says MMDDYY)."""
    sec = float(clock[4:])
    return datetime(
        2000 + int(date[4:6]),
        int(date[2:4]),
        int(date[0:2]),
        int(clock[0:2]),
        int(clock[2:4]),
        int(sec),
        int(round((sec % 1) * 1e6)) % 1000000,
        tzinfo=UTC,
    )


def _build_sentence(kind: str, f: list[str]) -> PnorSentence | None:
    shape = kind[-1]
    if kind.startswith("PNORBT") and shape in "01" and len(f) == 9:
        return PnorBeam(
            kind,
            int(f[0]),
            _ddmmyy_time(f[1], f[2]),
            float(f[3]),
            float(f[4]),
            float(f[5]),
            float(f[6]),
            float(f[7]),
            int(f[8], 16),
        )
    if shape in "34" and len(f) == 6:
        return PnorSummary(kind, *map(float, f))
    if shape in "6789" and len(f) in (11, 16):
        x = [float(v) for v in f[:11]]
        extra: dict[str, Any] = {}
        if shape in "89":
            if len(f) != 16:
                return None
            extra = dict(
                battery_voltage=float(f[11]),
                sound_speed=float(f[12]),
                pressure=float(f[13]),
                temperature=float(f[14]),
                status=int(f[15], 16),
            )
        elif len(f) != 11:
            return None
        return PnorVelocity(kind, x[0], x[1], x[2], (x[3], x[4], x[5]), x[6], (x[7], x[8], x[9], x[10]), **extra)
    return None


def decode_sentence(line: bytes | str) -> PnorSentence | None:
    """A ``$PNORBT*`` / ``$PNORWT*`` sentence with a verified XOR checksum -> its record, else None.

    Tagged forms (``TIME=...,DT1=...``) are read by position after stripping each ``KEY=``.
    """
    raw = line.encode("ascii", "replace") if isinstance(line, str) else bytes(line)
    m = _SENTENCE.fullmatch(raw if raw.endswith(b"\n") else raw + b"\r\n")
    if m is None or nmea_checksum(m.group(1)) != int(m.group(2), 16):
        return None
    try:
        fields = m.group(1).decode("ascii").split(",")
    except UnicodeDecodeError:
        return None
    kind = fields[0]
    if not re.fullmatch(r"PNOR(BT[01346789]|WT[346789])", kind):
        return None
    values = [v.split("=", 1)[-1] for v in fields[1:]]
    try:
        return _build_sentence(kind, values)
    except (ValueError, IndexError):
        return None


def decode_unit(unit: bytes) -> BottomTrack | PnorSentence | None:
    """One framed unit (binary record or sentence) -> its record; None for other ids or bad bytes."""
    if unit[:1] == b"$":
        return decode_sentence(unit)
    h = parse_header(unit)
    if h is None or h.record_id not in (ID_BOTTOM_TRACK, ID_WATER_TRACK):
        return None
    try:
        return decode_df21(unit)
    except DecodeError:
        return None


class NortekParser(UnitParser[BottomTrack | PnorSentence]):
    """Bytes in, decoded DVL records out (:class:`NortekFramer` then :func:`decode_unit`).

    Framed units that decode to nothing (other record ids, unknown sentences, bad dates) count as rejected.
    """

    def __init__(self, max_data_size: int = DEFAULT_MAX_DATA_SIZE, max_sentence: int = DEFAULT_MAX_SENTENCE) -> None:
        super().__init__(NortekFramer(max_data_size, max_sentence))

    def decode(self, unit: bytes) -> BottomTrack | PnorSentence | None:
        return decode_unit(unit)
