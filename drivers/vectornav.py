"""VectorNav VN-100: binary and ASCII output, the commands that configure it, and a serial transport.

Wire format (docs/WIRE_FORMATS.md §4): a binary packet is ``0xFA | groups u8 | field word u16 LE per set group bit |
payload | CRC-16 XMODEM big-endian``; the payload holds the announced fields group by group, bit by bit, no
padding, little-endian. An ASCII sentence is ``$VN<hdr>,<fields>*<XX>\\r\\n`` with the 8-bit XOR (or a 4-hex
CRC-16) of the bytes between ``$`` and ``*``; ``*XX`` bypasses the check.

Frames. VectorNav reports attitude as body (x fwd, y right, z down) with respect to NED, 3-2-1 yaw/pitch/roll,
quaternion ``(x, y, z, w)`` and a DCM that (reshaped row-major) is the body-to-NED rotation
``Rz(yaw) Ry(pitch) Rx(roll)`` (checked on the real capture). waterline uses body FLU in world ENU:
``R_enu_flu = T @ R_ned_frd @ B`` with ``T = [[0,1,0],[1,0,0],[0,0,-1]]`` and ``B = diag(1,-1,-1)``, which in
angles is ``yaw_enu = pi/2 - yaw_ned``, ``pitch_enu = -pitch_ned``, ``roll_enu = roll_ned``; body rates map
``(p, q, r) -> (p, -q, -r)``. :func:`attitude_from` returns the waterline convention.
"""

from __future__ import annotations

import binascii
import math
import re
import struct
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from drivers.nmea import nmea_checksum
from drivers.stream import BAD, NEED, NOT, OK, ScanFramer, UnitParser
from protocol.errors import DecodeError, WaterlineError
from protocol.geometry import Extrinsic, rotation_rpy, rpy_from_rotation, wrap_angle

SYNC = 0xFA
MAX_ASCII = 256  # longest accepted ASCII sentence, bytes

# (name, struct code, shape) per field bit, per group bit (docs/WIRE_FORMATS.md §4).
_FieldSpec = tuple[str, str, tuple[int, ...]]
_GROUPS: dict[int, tuple[str, dict[int, _FieldSpec]]] = {
    0: (
        "common",
        {
            0: ("time_startup", "Q", ()),
            1: ("time_gps", "Q", ()),
            2: ("time_sync_in", "Q", ()),
            3: ("ypr", "f", (3,)),
            4: ("quaternion", "f", (4,)),
            5: ("angular_rate", "f", (3,)),
            6: ("position", "d", (3,)),
            7: ("velocity", "f", (3,)),
            8: ("accel", "f", (3,)),
            9: ("imu", "f", (6,)),  # uncomp gyro 3, uncomp accel 3
            10: ("mag_pres", "f", (5,)),  # mag 3, temp degC, pres kPa
            11: ("delta_theta_vel", "f", (7,)),  # dt s, dtheta 3 deg, dvel 3 m/s
            12: ("vpe_status", "H", ()),
            13: ("sync_in_cnt", "I", ()),
            14: ("time_gps_pps", "Q", ()),
        },
    ),
    2: (
        "imu",
        {
            0: ("status", "H", ()),
            1: ("uncomp_mag", "f", (3,)),
            2: ("uncomp_accel", "f", (3,)),
            3: ("uncomp_gyro", "f", (3,)),
            4: ("temp", "f", ()),
            5: ("pres", "f", ()),
            6: ("delta_theta", "f", (4,)),  # dt s, dtheta 3 deg
            7: ("delta_vel", "f", (3,)),
            8: ("mag", "f", (3,)),
            9: ("accel", "f", (3,)),
            10: ("angular_rate", "f", (3,)),
            11: ("sens_sat", "H", ()),
            12: ("raw", "B", (40,)),
        },
    ),
    4: (
        "attitude",
        {
            0: ("vpe_status", "H", ()),
            1: ("ypr", "f", (3,)),
            2: ("quaternion", "f", (4,)),  # x, y, z, w (scalar last)
            3: ("dcm", "f", (3, 3)),
            4: ("mag_ned", "f", (3,)),
            5: ("accel_ned", "f", (3,)),
            6: ("linear_accel_body", "f", (3,)),
            7: ("linear_accel_ned", "f", (3,)),
            8: ("ypr_u", "f", (3,)),
        },
    ),
}
_KNOWN_GROUPS = sum(1 << g for g in _GROUPS)
_KNOWN_FIELDS = {g: sum(1 << b for b in fields) for g, (_, fields) in _GROUPS.items()}
_BY_NAME: dict[str, tuple[int, int, _FieldSpec]] = {
    f"{gname}.{spec[0]}": (g, bit, spec) for g, (gname, fields) in _GROUPS.items() for bit, spec in fields.items()
}
FIELD_NAMES: tuple[str, ...] = tuple(_BY_NAME)


def crc16(data: bytes | bytearray | memoryview) -> int:
    """VectorNav CRC-16 (CCITT, XMODEM form: init 0, poly 0x1021)."""
    return binascii.crc_hqx(data, 0)


@dataclass(frozen=True, slots=True)
class _Layout:
    names: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    codec: struct.Struct


@lru_cache(maxsize=256)
def _layout(groups: int, words: tuple[int, ...]) -> _Layout | None:
    """The payload layout a header announces; None if it announces anything unknown or empty."""
    if groups == 0 or groups & ~_KNOWN_GROUPS or len(words) != bin(groups).count("1"):
        return None
    names: list[str] = []
    shapes: list[tuple[int, ...]] = []
    fmt = "<"
    for g, word in zip((g for g in range(8) if groups >> g & 1), words, strict=True):
        if word == 0 or word & ~_KNOWN_FIELDS[g]:
            return None
        gname, fields = _GROUPS[g]
        for bit in range(16):
            if word >> bit & 1:
                name, code, shape = fields[bit]
                names.append(f"{gname}.{name}")
                shapes.append(shape)
                fmt += f"{math.prod(shape)}{code}"
    return _Layout(tuple(names), tuple(shapes), struct.Struct(fmt))


def _header_layout(buf: bytes | bytearray, pos: int) -> tuple[int, _Layout | None]:
    """(header length, layout) of the packet at ``pos``; header length 0 when more bytes are needed."""
    if len(buf) < pos + 2:
        return 0, None
    groups = buf[pos + 1]
    if groups & ~_KNOWN_GROUPS or groups == 0:
        return 2, None
    hlen = 2 + 2 * bin(groups).count("1")
    if len(buf) < pos + hlen:
        return 0, None
    words = struct.unpack_from(f"<{(hlen - 2) // 2}H", buf, pos + 2)
    return hlen, _layout(groups, words)


# ---------------------------------------------------------------------------------------------- framing

_SYNC_RE = re.compile(rb"[\xfa$]")
_PRINTABLE_RE = re.compile(rb"[\x20-\x7e]*")


def _check_ascii(line: bytes | bytearray) -> bool:
    """True if a ``$...*CS`` line (without terminator) carries a valid XOR/CRC checksum or the ``XX`` bypass."""
    star = line.rfind(b"*")
    if star < 1:
        return False
    body, cs = bytes(line[1:star]), bytes(line[star + 1 :])
    if cs == b"XX":
        return True
    if len(cs) not in (2, 4) or not re.fullmatch(rb"[0-9A-Fa-f]+", cs):
        return False
    return int(cs, 16) == (nmea_checksum(body) if len(cs) == 2 else crc16(body))


class VectorNavFramer(ScanFramer):
    """Bytes in, complete VN-100 units out (binary packets and ``$VN`` sentences exactly as on the wire).

    Garbage (e.g. logger text between packets) is skipped; a candidate with a bad checksum is rejected and
    scanning resumes one byte after its start. ``skipped_bytes`` counts every byte not emitted in a unit.
    The buffer never exceeds one maximal unit plus the last chunk.
    """

    SYNC_PATTERN = _SYNC_RE

    def _unit_at(self, buf: bytearray, pos: int) -> tuple[int, int]:
        return self._binary_at(buf, pos) if buf[pos] == SYNC else self._ascii_at(buf, pos)

    @staticmethod
    def _binary_at(buf: bytearray, pos: int) -> tuple[int, int]:
        hlen, layout = _header_layout(buf, pos)
        if hlen == 0:
            return NEED, 0
        if layout is None:
            return NOT, 0
        n = hlen + layout.codec.size + 2
        if len(buf) < pos + n:
            return NEED, 0
        return (OK if crc16(memoryview(buf)[pos + 1 : pos + n]) == 0 else BAD), n

    @staticmethod
    def _ascii_at(buf: bytearray, pos: int) -> tuple[int, int]:
        head = bytes(buf[pos : pos + 3])
        if head != b"$VN":
            return (NEED if b"$VN".startswith(head) else NOT), 0
        end = min(len(buf), pos + MAX_ASCII)
        printable = _PRINTABLE_RE.match(buf, pos, end)
        assert printable is not None  # the pattern matches the empty string
        stop = printable.end()
        if stop == end:
            return (NEED if end < pos + MAX_ASCII else BAD), 0
        if buf[stop] == 0x0D:
            if stop + 1 == len(buf):
                return NEED, 0
            if buf[stop + 1] != 0x0A:
                return BAD, 0
            n = stop + 2 - pos
        elif buf[stop] == 0x0A:
            n = stop + 1 - pos
        else:
            return BAD, 0
        return (OK if _check_ascii(buf[pos:stop]) else BAD), n


# ---------------------------------------------------------------------------------------------- binary


@dataclass(frozen=True, slots=True)
class VnBinary:
    """One decoded binary packet: ``fields`` maps ``group.field`` names to scalars or float64/int arrays."""

    groups: int
    group_fields: tuple[int, ...]
    fields: dict[str, Any]

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "vn_binary",
            "groups": self.groups,
            "group_fields": list(self.group_fields),
            "fields": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.fields.items()},
        }


def decode_binary(packet: bytes) -> VnBinary:
    """Decode one complete binary packet (sync through CRC); raises :class:`DecodeError` if it is not one."""
    if len(packet) < 2 or packet[0] != SYNC:
        raise DecodeError("VN binary: no 0xFA sync byte")
    hlen, layout = _header_layout(packet, 0)
    if hlen == 0 or layout is None:
        raise DecodeError(f"VN binary: unknown or truncated header {packet[:8].hex()}")
    if len(packet) != hlen + layout.codec.size + 2:
        raise DecodeError(f"VN binary: {len(packet)} B, header announces {hlen + layout.codec.size + 2} B")
    if crc16(packet[1:]) != 0:
        raise DecodeError("VN binary: CRC mismatch")
    flat = layout.codec.unpack_from(packet, hlen)
    fields: dict[str, Any] = {}
    i = 0
    for name, shape in zip(layout.names, layout.shapes, strict=True):
        n = math.prod(shape)
        vals = flat[i : i + n]
        i += n
        if not shape:
            fields[name] = vals[0]
        else:
            dtype = np.float64 if isinstance(vals[0], float) else np.int64
            fields[name] = np.asarray(vals, dtype=dtype).reshape(shape)
    groups = packet[1]
    return VnBinary(groups, struct.unpack_from(f"<{(hlen - 2) // 2}H", packet, 2), fields)


def output_words(names: Iterable[str]) -> tuple[int, tuple[int, ...]]:
    """(group byte, field words) announcing the named fields; raises :class:`WaterlineError` on an unknown name."""
    words: dict[int, int] = {}
    for name in names:
        if name not in _BY_NAME:
            raise WaterlineError(f"unknown VectorNav field {name!r}; known: {', '.join(FIELD_NAMES)}")
        g, bit, _ = _BY_NAME[name]
        words[g] = words.get(g, 0) | 1 << bit
    if not words:
        raise WaterlineError("a VectorNav binary output needs at least one field")
    return sum(1 << g for g in words), tuple(words[g] for g in sorted(words))


def encode_binary(fields: dict[str, Any]) -> bytes:
    """Encode a binary packet from ``group.field`` values (the inverse of :func:`decode_binary`)."""
    groups, words = output_words(fields)
    layout = _layout(groups, words)
    assert layout is not None  # every named field is known
    flat: list[Any] = []
    for name, shape in zip(layout.names, layout.shapes, strict=True):
        v = np.asarray(fields[name])
        if v.size != math.prod(shape):
            raise WaterlineError(f"VectorNav field {name}: {v.size} values, want {math.prod(shape)}")
        flat.extend(v.reshape(-1).tolist())
    body = struct.pack(f"<B{len(words)}H", groups, *words) + layout.codec.pack(*flat)
    return bytes([SYNC]) + body + crc16(body).to_bytes(2, "big")


# ---------------------------------------------------------------------------------------------- ASCII

_ASCII_LAYOUTS: dict[str, tuple[str, ...]] = {
    "VNYPR": ("ypr",),
    "VNQTN": ("quat",),
    "VNQMR": ("quat", "mag", "accel", "gyro"),
    "VNMAG": ("mag",),
    "VNACC": ("accel",),
    "VNGYR": ("gyro",),
    "VNMAR": ("mag", "accel", "gyro"),
    "VNYMR": ("ypr", "mag", "accel", "gyro"),
}
_PART_SIZE = {"ypr": 3, "quat": 4, "mag": 3, "accel": 3, "gyro": 3}
# Register replies ($VNRRG/$VNWRG,<reg>,...) with the same content as an async sentence.
REGISTER_SENTENCE: dict[int, str] = {
    8: "VNYPR",
    9: "VNQTN",
    15: "VNQMR",
    17: "VNMAG",
    18: "VNACC",
    19: "VNGYR",
    20: "VNMAR",
    27: "VNYMR",
}
# ASCII async output type codes (register 6) and allowed rates in Hz (register 7).
ASCII_OUTPUT_TYPES: dict[str, int] = {
    "OFF": 0, "VNYPR": 1, "VNQTN": 2, "VNQMR": 8, "VNMAG": 10, "VNACC": 11, "VNGYR": 12, "VNMAR": 13,
    "VNYMR": 14, "VNYBA": 16, "VNYIA": 17, "VNIMU": 19, "VNDTV": 30,
}  # fmt: skip
ASCII_OUTPUT_RATES_HZ = (1, 2, 4, 5, 10, 20, 25, 40, 50, 100, 200)


@dataclass(frozen=True, slots=True)
class VnAscii:
    """One ASCII sentence. ``fields`` are the raw comma-separated strings; the named parts are set when the
    sentence (or the register of a ``$VNRRG``/``$VNWRG`` reply) has a known layout. Angles in degrees
    (body wrt NED), quaternion ``(x, y, z, w)``, mag Gauss, accel m/s², gyro rad/s."""

    header: str
    register: int | None
    fields: tuple[str, ...]
    ypr_deg: tuple[float, float, float] | None = None
    quaternion: tuple[float, float, float, float] | None = None
    mag: tuple[float, float, float] | None = None
    accel: tuple[float, float, float] | None = None
    gyro: tuple[float, float, float] | None = None

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "vn_ascii", "header": self.header, "register": self.register}
        for k in ("ypr_deg", "quaternion", "mag", "accel", "gyro"):
            v = getattr(self, k)
            if v is not None:
                out[k] = list(v)
        if self.ypr_deg is None and self.quaternion is None and self.mag is None:
            out["fields"] = list(self.fields)
        return out


def decode_ascii(line: bytes) -> VnAscii:
    """Decode one ``$VN...*CS`` sentence (checksum verified); raises :class:`DecodeError` if malformed."""
    text = line.rstrip(b"\r\n")
    if not text.startswith(b"$VN") or not _check_ascii(text):
        raise DecodeError(f"VN ASCII: bad sentence or checksum {bytes(line[:40])!r}")
    try:
        parts = text[1 : text.rfind(b"*")].decode("ascii").split(",")
    except UnicodeDecodeError:
        raise DecodeError("VN ASCII: non-ASCII bytes") from None
    header, fields = parts[0], tuple(parts[1:])
    register = None
    layout_key = header
    if header in ("VNRRG", "VNWRG"):
        if not fields or not fields[0].isdigit():
            raise DecodeError(f"VN ASCII: {header} without a register number")
        register, fields = int(fields[0]), fields[1:]
        layout_key = REGISTER_SENTENCE.get(register, "")
    layout = _ASCII_LAYOUTS.get(layout_key)
    if layout is None:
        return VnAscii(header, register, fields)
    want = sum(_PART_SIZE[p] for p in layout)
    if len(fields) != want:
        raise DecodeError(f"VN ASCII: {layout_key} has {len(fields)} fields, want {want}")
    try:
        vals = [float(f) for f in fields]
    except ValueError:
        raise DecodeError(f"VN ASCII: non-numeric field in {layout_key}") from None
    named: dict[str, tuple[float, ...]] = {}
    i = 0
    for p in layout:
        named[p] = tuple(vals[i : i + _PART_SIZE[p]])
        i += _PART_SIZE[p]
    return VnAscii(
        header,
        register,
        fields,
        ypr_deg=_vec3(named.get("ypr")),
        quaternion=_quat(named.get("quat")),
        mag=_vec3(named.get("mag")),
        accel=_vec3(named.get("accel")),
        gyro=_vec3(named.get("gyro")),
    )


def _vec3(part: tuple[float, ...] | None) -> tuple[float, float, float] | None:
    """A three-value part of an ASCII sentence (None when the sentence has none)."""
    if part is None:
        return None
    x, y, z = part
    return x, y, z


def _quat(part: tuple[float, ...] | None) -> tuple[float, float, float, float] | None:
    """The quaternion part of an ASCII sentence (None when the sentence has none)."""
    if part is None:
        return None
    x, y, z, w = part
    return x, y, z, w


def decode_unit(unit: bytes) -> VnBinary | VnAscii:
    """Decode one unit as emitted by :class:`VectorNavFramer`."""
    return decode_binary(unit) if unit[:1] == bytes([SYNC]) else decode_ascii(unit)


class VectorNavParser(UnitParser[VnBinary | VnAscii]):
    """Streaming decoder: bytes in, :class:`VnBinary`/:class:`VnAscii` records out (framer + decoder)."""

    def __init__(self) -> None:
        super().__init__(VectorNavFramer())

    def decode(self, unit: bytes) -> VnBinary | VnAscii | None:
        try:
            return decode_unit(unit)
        except DecodeError:
            return None


# ---------------------------------------------------------------------------------------------- attitude

_T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_B_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def ned_frd_to_enu_flu(yaw: float, pitch: float, roll: float) -> tuple[float, float, float]:
    """VectorNav (body FRD wrt NED) yaw, pitch, roll [rad] to waterline (body FLU wrt ENU) yaw, pitch, roll."""
    return float(wrap_angle(math.pi / 2 - yaw)), -pitch, roll


def rotation_ned_frd_to_enu_flu(r_ned_frd: np.ndarray) -> np.ndarray:
    """A body-FRD-to-NED rotation matrix as the body-FLU-to-ENU rotation."""
    out: np.ndarray = _T_ENU_NED @ np.asarray(r_ned_frd, dtype=np.float64) @ _B_FRD_FLU
    return out


def rates_frd_to_flu(w: Sequence[float] | np.ndarray) -> np.ndarray:
    """Body angular rate (p, q, r) in FRD to FLU."""
    w = np.asarray(w, dtype=np.float64)
    return np.array([w[0], -w[1], -w[2]])


@dataclass(frozen=True, slots=True)
class Attitude:
    """Attitude in the waterline convention: body FLU wrt world ENU, Rz(yaw) Ry(pitch) Rx(roll), radians.
    ``angular_rate`` is the body FLU rate (rad/s); ``time_startup_s`` the sensor clock if it was sent."""

    yaw: float
    pitch: float
    roll: float
    angular_rate: np.ndarray | None = None
    time_startup_s: float | None = None


def _from_ypr_deg(ypr: Sequence[float]) -> tuple[float, float, float]:
    y, p, r = (math.radians(float(v)) for v in ypr)
    return ned_frd_to_enu_flu(y, p, r)


def _from_quaternion(q_xyzw: Sequence[float]) -> tuple[float, float, float]:
    r = rotation_ned_frd_to_enu_flu(Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix())
    roll, pitch, yaw = rpy_from_rotation(r)
    return yaw, pitch, roll


def attitude_from(record: VnBinary | VnAscii) -> Attitude | None:
    """The waterline-convention attitude a record carries (YPR preferred, else quaternion); None if none."""
    if isinstance(record, VnAscii):
        rate = None if record.gyro is None else rates_frd_to_flu(record.gyro)
        if record.ypr_deg is not None:
            return Attitude(*_from_ypr_deg(record.ypr_deg), angular_rate=rate)
        if record.quaternion is not None:
            return Attitude(*_from_quaternion(record.quaternion), angular_rate=rate)
        return None
    f = record.fields
    ypr = f.get("attitude.ypr", f.get("common.ypr"))
    quat = f.get("attitude.quaternion", f.get("common.quaternion"))
    if ypr is not None:
        angles = _from_ypr_deg(ypr)
    elif quat is not None:
        angles = _from_quaternion(quat)
    else:
        return None
    w = f.get("common.angular_rate", f.get("imu.angular_rate"))
    t = f.get("common.time_startup")
    return Attitude(
        *angles,
        angular_rate=None if w is None else rates_frd_to_flu(w),
        time_startup_s=None if t is None else t * 1e-9,
    )


def body_attitude(att: Attitude, mount: Extrinsic) -> Attitude:
    """The vehicle body's attitude from the IMU's, given the IMU's mounting in the body frame."""
    if (mount.roll, mount.pitch, mount.yaw) == (0.0, 0.0, 0.0):
        return att
    r = mount.rotation()
    roll, pitch, yaw = rpy_from_rotation(rotation_rpy(att.roll, att.pitch, att.yaw) @ r.T)
    rate = None if att.angular_rate is None else r @ att.angular_rate
    return Attitude(yaw, pitch, roll, angular_rate=rate, time_startup_s=att.time_startup_s)


# ---------------------------------------------------------------------------------------------- commands


def build_sentence(body: str, *, checksum: str = "xor") -> bytes:
    """``$<body>*CS\\r\\n`` with ``checksum`` ``"xor"`` (2 hex), ``"crc"`` (4 hex) or ``"bypass"`` (``XX``)."""
    raw = body.encode("ascii")
    if checksum == "xor":
        cs = f"{nmea_checksum(raw):02X}"
    elif checksum == "crc":
        cs = f"{crc16(raw):04X}"
    elif checksum == "bypass":
        cs = "XX"
    else:
        raise WaterlineError(f"checksum must be xor, crc or bypass, not {checksum!r}")
    return b"$" + raw + b"*" + cs.encode() + b"\r\n"


def build_read_register(register: int, *, checksum: str = "xor") -> bytes:
    """``$VNRRG,<reg>*CS``."""
    return build_sentence(f"VNRRG,{int(register):02d}", checksum=checksum)


def build_write_register(register: int, *values: int | float | str, checksum: str = "xor") -> bytes:
    """``$VNWRG,<reg>,<v1>,...*CS``; strings are sent verbatim (e.g. hex words)."""
    return build_sentence(",".join(["VNWRG", f"{int(register):02d}", *map(str, values)]), checksum=checksum)


def build_binary_output(
    fields: Iterable[str],
    *,
    rate_divisor: int,
    async_mode: int = 2,
    register: int = 75,
    checksum: str = "xor",
) -> bytes:
    """Configure a binary output register (75–77): ``$VNWRG,75,<mode>,<divisor>,<groups>,<words>...``.

    Rate = 800 Hz / ``rate_divisor``; ``async_mode`` 0 off, 1 serial port 1, 2 port 2, 3 both.
    """
    if register not in (75, 76, 77):
        raise WaterlineError(f"binary output register must be 75, 76 or 77, not {register}")
    if async_mode not in (0, 1, 2, 3) or not 1 <= rate_divisor <= 65535:
        raise WaterlineError(f"bad binary output async_mode={async_mode} rate_divisor={rate_divisor}")
    groups, words = output_words(fields)
    return build_write_register(
        register, async_mode, rate_divisor, f"{groups:02X}", *(f"{w:04X}" for w in words), checksum=checksum
    )


def build_ascii_output_type(sentence: str, *, checksum: str = "xor") -> bytes:
    """Register 6 (async data output type), e.g. ``"VNYMR"`` or ``"OFF"``."""
    if sentence not in ASCII_OUTPUT_TYPES:
        raise WaterlineError(f"unknown ASCII output {sentence!r}; known: {', '.join(ASCII_OUTPUT_TYPES)}")
    return build_write_register(6, ASCII_OUTPUT_TYPES[sentence], checksum=checksum)


def build_ascii_output_rate(hz: int, *, checksum: str = "xor") -> bytes:
    """Register 7 (async data output frequency, Hz)."""
    if hz not in ASCII_OUTPUT_RATES_HZ:
        raise WaterlineError(f"ASCII output rate {hz} Hz not one of {ASCII_OUTPUT_RATES_HZ}")
    return build_write_register(7, hz, checksum=checksum)


# ---------------------------------------------------------------------------------------------- serial


class VectorNavConfig(BaseModel):
    """Serial link and binary output of a VN-100."""

    model_config = ConfigDict(extra="forbid")

    port: str = Field("/dev/ttyUSB0", description="Serial device of the VN-100.")
    baudrate: int = Field(115200, description="Serial baud rate.")
    binary_fields: list[str] = Field(
        default_factory=lambda: ["common.time_startup", "common.ypr", "common.angular_rate", "common.accel"],
        description="Binary output fields (group.field names) configured on register 75 at start; empty = none.",
    )
    rate_divisor: int = Field(16, description="Binary output rate divisor (800 Hz / divisor).")
    async_mode: int = Field(2, description="Binary output serial port: 1, 2 or 3 (both).")
    ascii_off: bool = Field(True, description="Turn ASCII async output off (register 6 = 0) at start.")
    reply_timeout_s: float = Field(1.0, description="Wait this long for each command's reply.")
    idle_timeout_s: float = Field(2.0, description="Stop reading after this long without any byte.")


class VectorNavSerial:
    """A live VN-100 over pyserial: :meth:`configure`, then iterate ``(bytes, receive_time_ns)`` chunks.

    Every read is bounded by ``read_timeout_s``; iteration ends after ``idle_timeout_s`` without data.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = 115200,
        *,
        read_timeout_s: float = 0.05,
        idle_timeout_s: float | None = 2.0,
    ) -> None:
        import serial

        try:
            self._ser = serial.Serial(port, baudrate, timeout=read_timeout_s, write_timeout=1.0)
        except (serial.SerialException, ValueError) as e:
            raise WaterlineError(f"cannot open VN-100 serial port {port}: {e}") from None
        self.port = port
        self.idle_timeout_s = idle_timeout_s
        self._pending: list[tuple[bytes, int]] = []

    @classmethod
    def from_config(cls, cfg: VectorNavConfig) -> VectorNavSerial:
        """Open and configure from a :class:`VectorNavConfig`."""
        dev = cls(cfg.port, cfg.baudrate, idle_timeout_s=cfg.idle_timeout_s)
        cmds = [build_ascii_output_type("OFF")] if cfg.ascii_off else []
        if cfg.binary_fields:
            cmds.append(build_binary_output(cfg.binary_fields, rate_divisor=cfg.rate_divisor, async_mode=cfg.async_mode))
        dev.configure(cmds, reply_timeout_s=cfg.reply_timeout_s)
        return dev

    def configure(self, commands: Iterable[bytes], *, reply_timeout_s: float = 1.0) -> list[bytes]:
        """Send each command and wait for its echo; raises :class:`WaterlineError` on ``$VNERR`` or no reply.

        Bytes read meanwhile (async output) are kept and yielded first by the iterator.
        """
        replies = []
        for cmd in commands:
            self._ser.write(cmd)
            self._ser.flush()
            want = cmd[: cmd.index(b",", 7) if cmd.count(b",") > 1 else cmd.index(b"*")]  # "$VNWRG,75"
            framer = VectorNavFramer()
            deadline = time.monotonic() + reply_timeout_s
            reply = None
            while reply is None and time.monotonic() < deadline:
                chunk = self._ser.read(self._ser.in_waiting or 1)
                if not chunk:
                    continue
                self._pending.append((chunk, time.time_ns()))
                for unit in framer.feed(chunk):
                    if unit.startswith(b"$VNERR"):
                        raise WaterlineError(f"VN-100 rejected {cmd.strip()!r}: {unit.strip()!r}")
                    if unit.startswith(want):
                        reply = unit
            if reply is None:
                raise WaterlineError(f"VN-100 on {self.port}: no reply to {cmd.strip()!r} in {reply_timeout_s} s")
            replies.append(reply)
        return replies

    def __iter__(self) -> Iterator[tuple[bytes, int]]:
        while self._pending:
            yield self._pending.pop(0)
        last = time.monotonic()
        while True:
            try:
                chunk = self._ser.read(self._ser.in_waiting or 1)
            except (OSError, TypeError) as e:  # port closed or device gone
                if not self._ser.is_open:
                    return
                raise WaterlineError(f"VN-100 on {self.port}: read failed: {e}") from None
            now = time.monotonic()
            if chunk:
                last = now
                yield chunk, time.time_ns()
            elif self.idle_timeout_s is not None and now - last > self.idle_timeout_s:
                return

    def write(self, data: bytes) -> None:
        self._ser.write(data)

    def close(self) -> None:
        self._ser.close()
