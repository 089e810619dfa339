"""Blueprint Oculus network protocol: TCP framing, SimplePingResult v1/v2, status, user config, SimpleFire.

Layouts are in docs/WIRE_FORMATS.md §2 (little-endian, packed). Bearings stay as on the wire (positive = starboard).
Every decoder here returns ``None`` on bad bytes instead of raising; :class:`OculusParser` counts them.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.stream import BAD, NEED, OK, ScanFramer, UnitParser

OCULUS_ID = 0x4F53
SYNC = b"SO"  # 0x4F53 little-endian
HEADER = struct.Struct("<HHHHHIH")  # oculusId src dst msgId msgVersion payloadSize spare2
HEADER_SIZE = HEADER.size  # 16

MSG_SIMPLE_FIRE = 0x15
MSG_PING_RESULT = 0x22
MSG_SIMPLE_PING = 0x23
MSG_USER_CONFIG = 0x55
MSG_LOGS = 0x80
MSG_DUMMY = 0xFF
KNOWN_MSG_IDS = frozenset({MSG_SIMPLE_FIRE, MSG_PING_RESULT, MSG_SIMPLE_PING, MSG_USER_CONFIG, MSG_LOGS, MSG_DUMMY})
KNOWN_VERSIONS = frozenset({0, 1, 2})
DEFAULT_MAX_PAYLOAD = 16 * 1024 * 1024

FLAG_RANGE_METRES = 0x01
FLAG_16BIT = 0x02
FLAG_SEND_GAIN = 0x04
FLAG_SIMPLE_RETURN = 0x08
FLAG_GAIN_ASSIST = 0x10
FLAG_512_BEAMS = 0x40
EXT_FLAG_32BIT = 0x00000200

FIRE_V1 = struct.Struct("<BBBBBdddd")  # at 16: masterMode pingRate networkSpeed gamma flags range gain sos salinity
FIRE_V2_EXT = struct.Struct("<I8I")  # at 53: extFlags reserved[8]
FIRE_V1_SIZE = HEADER_SIZE + FIRE_V1.size  # 53
FIRE_V2_SIZE = FIRE_V1_SIZE + FIRE_V2_EXT.size  # 89
PING_V1 = struct.Struct("<IIddddIBdHHIII")  # at 53
PING_V2 = struct.Struct("<IIddddddddBdHH4IIII")  # at 89
PING_V1_FIXED = FIRE_V1_SIZE + PING_V1.size  # 122
PING_V2_FIXED = FIRE_V2_SIZE + PING_V2.size  # 202
STATUS = struct.Struct("<IHHI6IIII6B8dd")  # at 16
STATUS_SIZE = HEADER_SIZE + STATUS.size  # 142
USER_CONFIG = struct.Struct("<III")
USER_CONFIG_SIZE = HEADER_SIZE + USER_CONFIG.size  # 28
SAMPLE_BYTES = {0: 1, 1: 2, 2: 3, 3: 4}  # DataSizeType -> bytes per sample
SAMPLE_DTYPES: dict[int, np.dtype[np.unsignedinteger[Any]]] = {1: np.dtype("<u1"), 2: np.dtype("<u2"), 4: np.dtype("<u4")}


def _finite(x: float) -> float | None:
    """A float for JSON: non-finite values (garbage fields) become None."""
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True, slots=True)
class OculusHeader:
    """The 16-byte header every Oculus message starts with."""

    src_device_id: int
    dst_device_id: int
    msg_id: int
    msg_version: int
    payload_size: int
    spare: int

    def as_json(self) -> dict[str, Any]:
        return {
            "src_device_id": self.src_device_id,
            "dst_device_id": self.dst_device_id,
            "msg_id": self.msg_id,
            "msg_version": self.msg_version,
            "payload_size": self.payload_size,
        }


def parse_header(data: bytes | bytearray | memoryview, offset: int = 0) -> OculusHeader | None:
    """The header at ``offset``, or None when fewer than 16 bytes remain or the oculusId is wrong."""
    if len(data) - offset < HEADER_SIZE:
        return None
    oid, src, dst, msg_id, ver, size, spare = HEADER.unpack_from(data, offset)
    if oid != OCULUS_ID:
        return None
    return OculusHeader(src, dst, msg_id, ver, size, spare)


def header_is_sane(h: OculusHeader, max_payload: int = DEFAULT_MAX_PAYLOAD) -> bool:
    """Known message id and version, and a payload size that fits the cap and the message type."""
    if h.msg_id not in KNOWN_MSG_IDS or h.msg_version not in KNOWN_VERSIONS or h.payload_size > max_payload:
        return False
    if h.msg_id == MSG_SIMPLE_PING:
        fixed = PING_V2_FIXED if h.msg_version == 2 else PING_V1_FIXED
        return h.payload_size >= fixed - HEADER_SIZE
    if h.msg_id == MSG_SIMPLE_FIRE:
        return h.payload_size >= FIRE_V1_SIZE - HEADER_SIZE
    if h.msg_id == MSG_USER_CONFIG:
        return h.payload_size >= USER_CONFIG_SIZE - HEADER_SIZE
    return True


def _ping_prefix_ok(buf: bytearray, i: int, h: OculusHeader) -> bool | None:
    """Whether a ping's fixed part fits its own length fields (None: not all of it has arrived yet).

    Checked before waiting for the payload, so a false header in garbage cannot stall the stream.
    """
    v2 = h.msg_version == 2
    fixed = PING_V2_FIXED if v2 else PING_V1_FIXED
    if len(buf) - i < fixed:
        return None
    if v2:
        dsize, _, _, n_b, *_, img_off, img_size, _ = PING_V2.unpack_from(buf, i + FIRE_V2_SIZE)[10:]
    else:
        dsize, _, _, n_b, img_off, img_size, _ = PING_V1.unpack_from(buf, i + FIRE_V1_SIZE)[7:]
    return dsize in SAMPLE_BYTES and fixed + 2 * n_b <= img_off and img_off + img_size <= HEADER_SIZE + h.payload_size


class OculusFramer(ScanFramer):
    """TCP byte stream -> complete Oculus messages (header + payload), exactly as on the wire.

    Resyncs by scanning for ``53 4F``; a candidate header that fails :func:`header_is_sane` is rejected and
    the scan resumes at the next byte. Never allocates from a length field above ``max_payload``.
    """

    SYNC_PATTERN = re.compile(re.escape(SYNC) + rb"|" + re.escape(SYNC[:1]) + rb"\Z")  # a trailing "S" may start one

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        super().__init__()
        self.max_payload = max_payload

    def _unit_at(self, buf: bytearray, i: int) -> tuple[int, int]:
        if len(buf) - i < HEADER_SIZE:
            return NEED, 0
        h = parse_header(buf, i)
        prefix = _ping_prefix_ok(buf, i, h) if h is not None and h.msg_id == MSG_SIMPLE_PING else True
        if h is None or not header_is_sane(h, self.max_payload) or prefix is False:
            return BAD, 0
        n = HEADER_SIZE + h.payload_size
        return (NEED if len(buf) - i < n or prefix is None else OK), n


@dataclass(frozen=True, slots=True)
class OculusFire:
    """A SimpleFire message (v1 or v2), or the fire part at the start of a ping result."""

    header: OculusHeader
    master_mode: int
    ping_rate: int
    network_speed: int
    gamma: int
    flags: int
    range: float
    gain_percent: float
    speed_of_sound: float
    salinity: float
    ext_flags: int | None  # v2 only

    @property
    def range_in_metres(self) -> bool:
        return bool(self.flags & FLAG_RANGE_METRES)

    @property
    def send_gain(self) -> bool:
        return bool(self.flags & FLAG_SEND_GAIN)

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "oculus_fire",
            **self.header.as_json(),
            "master_mode": self.master_mode,
            "ping_rate": self.ping_rate,
            "network_speed": self.network_speed,
            "gamma": self.gamma,
            "flags": self.flags,
            "range": _finite(self.range),
            "gain_percent": _finite(self.gain_percent),
            "speed_of_sound": _finite(self.speed_of_sound),
            "salinity": _finite(self.salinity),
            "ext_flags": self.ext_flags,
        }


def _parse_fire(data: bytes | memoryview, h: OculusHeader, v2: bool) -> OculusFire:
    mm, rate, net, gamma, flags, rng, gain, sos, sal = FIRE_V1.unpack_from(data, HEADER_SIZE)
    ext = FIRE_V2_EXT.unpack_from(data, FIRE_V1_SIZE)[0] if v2 else None
    return OculusFire(h, mm, rate, net, gamma, flags, rng, gain, sos, sal, ext)


@dataclass(frozen=True, slots=True, eq=False)
class OculusPing:
    """A SimplePingResult: a polar image (nRanges, nBeams), its bearings and the ping's metadata."""

    header: OculusHeader
    fire: OculusFire
    ping_id: int
    status: int
    frequency: float
    temperature: float  # garbage in real v1 pings: do not range-check
    pressure: float  # garbage in real v1 pings
    speed_of_sound_used: float
    ping_start_time: float  # v1: raw u32 (unit undocumented); v2: s since power-up
    sample_bytes: int
    range_resolution: float
    image_offset: int
    image_size: int
    message_size: int
    bearings_rad: np.ndarray  # (nBeams,) float64, positive = starboard
    image: np.ndarray  # (nRanges, nBeams) uint8 | uint16 | uint32
    gain_raw: np.ndarray | None  # (nRanges,) uint32 gain words when flag bit 2 is set
    heading: float | None = None  # v2 only
    pitch: float | None = None
    roll: float | None = None

    @property
    def version(self) -> int:
        return 2 if self.header.msg_version == 2 else 1

    @property
    def n_ranges(self) -> int:
        return int(self.image.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.image.shape[1])

    @property
    def range_m(self) -> float:
        """The commanded range (metres when the fire flags say so, else percent)."""
        return self.fire.range

    @property
    def gain_percent(self) -> float:
        return self.fire.gain_percent

    @property
    def master_mode(self) -> int:
        return self.fire.master_mode

    @property
    def ranges_m(self) -> np.ndarray:
        """Range of each image row: ``r * range_resolution``."""
        return np.arange(self.n_ranges) * self.range_resolution

    @property
    def gain_float32(self) -> np.ndarray | None:
        """The gain words read as float32 (liboculus); ENSTA reads them as uint32 — unverified on hardware."""
        return None if self.gain_raw is None else self.gain_raw.view("<f4")

    def as_json(self) -> dict[str, Any]:
        """Metadata only (not the image)."""
        deg = np.rad2deg(self.bearings_rad)
        return {
            "type": "oculus_ping",
            **self.header.as_json(),
            "version": self.version,
            "ping_id": self.ping_id,
            "status": self.status,
            "master_mode": self.fire.master_mode,
            "ping_rate": self.fire.ping_rate,
            "flags": self.fire.flags,
            "gamma": self.fire.gamma,
            "range_m": _finite(self.fire.range),
            "gain_percent": _finite(self.fire.gain_percent),
            "frequency_hz": _finite(self.frequency),
            "speed_of_sound_used": _finite(self.speed_of_sound_used),
            "temperature": _finite(self.temperature),
            "pressure": _finite(self.pressure),
            "heading": None if self.heading is None else _finite(self.heading),
            "pitch": None if self.pitch is None else _finite(self.pitch),
            "roll": None if self.roll is None else _finite(self.roll),
            "ping_start_time": _finite(self.ping_start_time),
            "sample_bits": 8 * self.sample_bytes,
            "range_resolution_m": _finite(self.range_resolution),
            "n_ranges": self.n_ranges,
            "n_beams": self.n_beams,
            "bearing_min_deg": float(deg.min()) if deg.size else None,
            "bearing_max_deg": float(deg.max()) if deg.size else None,
            "has_gain": self.gain_raw is not None,
        }


@dataclass(frozen=True, slots=True)
class OculusStatus:
    """The UDP status broadcast (142 B). IP octets are printed in wire byte order (unverified on hardware)."""

    header: OculusHeader
    device_id: int
    device_type: int
    part_number: int
    status: int
    firmware: tuple[int, int, int, int, int, int]  # version0, date0, version1, date1, version2, date2
    ip_addr: str
    ip_mask: str
    connected_ip_addr: str
    mac: str
    temperatures: tuple[float, ...]
    pressure: float

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "oculus_status",
            **self.header.as_json(),
            "device_id": self.device_id,
            "device_type": self.device_type,
            "part_number": self.part_number,
            "status": self.status,
            "firmware": list(self.firmware),
            "ip_addr": self.ip_addr,
            "ip_mask": self.ip_mask,
            "connected_ip_addr": self.connected_ip_addr,
            "mac": self.mac,
            "temperatures": [_finite(t) for t in self.temperatures],
            "pressure": _finite(self.pressure),
        }


@dataclass(frozen=True, slots=True)
class OculusUserConfig:
    """messageUserConfig (0x55): the sonar's network settings."""

    header: OculusHeader
    ip_addr: str
    ip_mask: str
    dhcp_enable: int

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "oculus_user_config",
            **self.header.as_json(),
            "ip_addr": self.ip_addr,
            "ip_mask": self.ip_mask,
            "dhcp_enable": self.dhcp_enable,
        }


@dataclass(frozen=True, slots=True)
class OculusOther:
    """Any other well-formed message (dummy heartbeat, logs, full ping result): header and payload only."""

    header: OculusHeader
    payload: bytes

    def as_json(self) -> dict[str, Any]:
        return {"type": "oculus_other", **self.header.as_json()}


OculusMessage = OculusPing | OculusFire | OculusStatus | OculusUserConfig | OculusOther


def _ip(u32: int) -> str:
    return ".".join(str(b) for b in u32.to_bytes(4, "little"))


def decode_status(data: bytes) -> OculusStatus | None:
    """A UDP status datagram (>= 142 B with the Oculus id), or None."""
    h = parse_header(data)
    if h is None or len(data) < STATUS_SIZE:
        return None
    v = STATUS.unpack_from(data, HEADER_SIZE)
    mac = ":".join(f"{b:02x}" for b in v[13:19])
    return OculusStatus(
        h, v[0], v[1], v[2], v[3], tuple(v[4:10]), _ip(v[10]), _ip(v[11]), _ip(v[12]), mac, tuple(v[19:27]), v[27]
    )


def _decode_ping(data: bytes, h: OculusHeader) -> OculusPing | None:
    v2 = h.msg_version == 2
    fixed = PING_V2_FIXED if v2 else PING_V1_FIXED
    if len(data) < fixed:
        return None
    fire = _parse_fire(data, h, v2)
    if v2:
        (
            ping_id,
            status,
            freq,
            temp,
            press,
            heading,
            pitch,
            roll,
            sos,
            t0,
            dsize,
            res,
            n_r,
            n_b,
            _s0,
            _s1,
            _s2,
            _s3,
            img_off,
            img_size,
            msg_size,
        ) = PING_V2.unpack_from(data, FIRE_V2_SIZE)
    else:
        (ping_id, status, freq, temp, press, sos, t0, dsize, res, n_r, n_b, img_off, img_size, msg_size) = PING_V1.unpack_from(
            data, FIRE_V1_SIZE
        )
        heading = pitch = roll = None
    sample = SAMPLE_BYTES.get(dsize)
    if sample is None or n_b == 0 or n_r == 0:
        return None
    gain = bool(fire.flags & FLAG_SEND_GAIN)
    stride = n_b * sample + 4 * gain
    bearing_end = fixed + 2 * n_b
    if img_size != n_r * stride or bearing_end > img_off or img_off + img_size > len(data):
        return None
    bearings = np.deg2rad(np.frombuffer(data, "<i2", n_b, fixed).astype(np.float64) * 0.01)
    rows = np.frombuffer(data, np.uint8, img_size, img_off).reshape(n_r, stride)
    gain_raw = rows[:, :4].copy().view("<u4").reshape(n_r) if gain else None
    samples = rows[:, 4 * gain :]
    if sample == 3:
        padded = np.zeros((n_r, n_b, 4), np.uint8)
        padded[:, :, :3] = samples.reshape(n_r, n_b, 3)
        wire = padded.view("<u4").reshape(n_r, n_b)
    else:
        wire = np.ascontiguousarray(samples).view(SAMPLE_DTYPES[sample]).reshape(n_r, n_b)
    image = wire.astype(wire.dtype.newbyteorder("="))  # a writable native-order copy, detached from the message
    return OculusPing(
        h,
        fire,
        ping_id,
        status,
        freq,
        temp,
        press,
        sos,
        float(t0),
        sample,
        res,
        img_off,
        img_size,
        msg_size,
        bearings,
        image,
        gain_raw,
        heading,
        pitch,
        roll,
    )


def decode_message(data: bytes) -> OculusMessage | None:
    """One complete TCP message (as the framer returns it) -> its decoded form, or None if malformed."""
    h = parse_header(data)
    if h is None or len(data) != HEADER_SIZE + h.payload_size or h.msg_version not in KNOWN_VERSIONS:
        return None
    if h.msg_id == MSG_SIMPLE_PING:
        return _decode_ping(data, h)
    if h.msg_id == MSG_SIMPLE_FIRE:
        v2 = h.msg_version == 2
        return _parse_fire(data, h, v2) if len(data) >= (FIRE_V2_SIZE if v2 else FIRE_V1_SIZE) else None
    if h.msg_id == MSG_USER_CONFIG:
        if len(data) < USER_CONFIG_SIZE:
            return None
        ip, mask, dhcp = USER_CONFIG.unpack_from(data, HEADER_SIZE)
        return OculusUserConfig(h, _ip(ip), _ip(mask), dhcp)
    if h.msg_id in KNOWN_MSG_IDS:
        return OculusOther(h, bytes(data[HEADER_SIZE:]))
    return None


class OculusParser(UnitParser[OculusMessage]):
    """Bytes in, decoded messages out: :class:`OculusFramer` then :func:`decode_message`.

    ``stats.rejected`` counts both headers the framer rejected and framed messages that failed to decode.
    """

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        super().__init__(OculusFramer(max_payload))

    def decode(self, unit: bytes) -> OculusMessage | None:
        return decode_message(unit)


def _header(msg_id: int, version: int, payload_size: int, src: int, dst: int = 0) -> bytes:
    return HEADER.pack(OCULUS_ID, src, dst, msg_id, version, payload_size, 0)


def _fire_body(
    range_m: float,
    gain_percent: float,
    master_mode: int,
    ping_rate: int,
    gamma: int,
    flags: int,
    speed_of_sound: float,
    salinity: float,
) -> bytes:
    return FIRE_V1.pack(master_mode, ping_rate, 0xFF, gamma, flags, range_m, gain_percent, speed_of_sound, salinity)


def fire_flags(
    *,
    data_16bit: bool = False,
    send_gain: bool = False,
    simple_return: bool = True,
    beams_512: bool = False,
    gain_assist: bool = False,
) -> int:
    """The SimpleFire flags byte; bit 0 (range in metres) is always set."""
    return (
        FLAG_RANGE_METRES
        | FLAG_16BIT * data_16bit
        | FLAG_SEND_GAIN * send_gain
        | FLAG_SIMPLE_RETURN * simple_return
        | FLAG_GAIN_ASSIST * gain_assist
        | FLAG_512_BEAMS * beams_512
    )


def build_simple_fire(
    range_m: float,
    gain_percent: float,
    master_mode: int,
    ping_rate: int,
    *,
    gamma: int = 127,
    data_16bit: bool = False,
    send_gain: bool = False,
    simple_return: bool = True,
    beams_512: bool = False,
    gain_assist: bool = False,
    speed_of_sound: float = 0.0,
    salinity: float = 0.0,
    ext_flags: int = 0,
    version: int = 2,
    src_device_id: int = 0,
    dst_device_id: int = 0,
) -> bytes:
    """A SimpleFire command: v2 (89 B, with extFlags) or v1 (53 B). Range is in metres."""
    flags = fire_flags(
        data_16bit=data_16bit, send_gain=send_gain, simple_return=simple_return, beams_512=beams_512, gain_assist=gain_assist
    )
    body = _fire_body(range_m, gain_percent, master_mode, ping_rate, gamma, flags, speed_of_sound, salinity)
    if version == 2:
        body += FIRE_V2_EXT.pack(ext_flags, *([0] * 8))
    return _header(MSG_SIMPLE_FIRE, version, len(body), src_device_id, dst_device_id) + body


def encode_simple_ping(
    image: np.ndarray,
    bearings_rad: np.ndarray,
    range_resolution: float,
    *,
    ping_id: int,
    version: int = 2,
    range_m: float,
    gain_percent: float = 50.0,
    frequency: float = 1.2e6,
    master_mode: int = 2,
    speed_of_sound: float = 1500.0,
    ping_start_time: float = 0.0,
    heading: float = 0.0,
    pitch: float = 0.0,
    roll: float = 0.0,
    src_device_id: int = 0x1ED4,
    gain_rows: np.ndarray | None = None,
    ping_rate: int = 0,
    gamma: int = 127,
) -> bytes:
    """A complete SimplePingResult message (v1 or v2) for the simulator.

    ``image`` is (nRanges, nBeams) uint8/uint16/uint32; ``gain_rows`` (nRanges,) is written as float32 when it
    is a float array, else as raw uint32 words. Bearings are rounded to the wire's 0.01 deg.
    """
    image = np.asarray(image)
    codes = {np.dtype(np.uint8): 0, np.dtype(np.uint16): 1, np.dtype(np.uint32): 3}
    if image.ndim != 2 or image.dtype not in codes:
        raise ValueError(f"image must be a 2-D uint8/uint16/uint32 array, got {image.dtype} {image.shape}")
    n_r, n_b = image.shape
    bearings = np.asarray(bearings_rad, np.float64)
    if bearings.shape != (n_b,):
        raise ValueError(f"bearings_rad must have shape ({n_b},), got {bearings.shape}")
    dsize = codes[image.dtype]
    flags = fire_flags(data_16bit=dsize == 1, send_gain=gain_rows is not None, beams_512=n_b == 512)
    fire = _fire_body(range_m, gain_percent, master_mode, ping_rate, gamma, flags, speed_of_sound, 0.0)
    fixed = PING_V2_FIXED if version == 2 else PING_V1_FIXED
    img_off = fixed + 2 * n_b
    rows = image.astype(image.dtype.newbyteorder("<")).view(np.uint8).reshape(n_r, -1)
    if gain_rows is not None:
        g = np.asarray(gain_rows)
        words = g.astype("<f4") if g.dtype.kind == "f" else g.astype("<u4")
        rows = np.hstack([words.reshape(n_r, 1).view(np.uint8), rows])
    img_size = rows.size
    total = img_off + img_size
    if version == 2:
        fire += FIRE_V2_EXT.pack(EXT_FLAG_32BIT if dsize == 3 else 0, *([0] * 8))
        meta = PING_V2.pack(
            ping_id,
            0,
            frequency,
            0.0,
            0.0,
            heading,
            pitch,
            roll,
            speed_of_sound,
            ping_start_time,
            dsize,
            range_resolution,
            n_r,
            n_b,
            0,
            0,
            0,
            0,
            img_off,
            img_size,
            total,
        )
    else:
        meta = PING_V1.pack(
            ping_id,
            0,
            frequency,
            0.0,
            0.0,
            speed_of_sound,
            int(ping_start_time) & 0xFFFFFFFF,
            dsize,
            range_resolution,
            n_r,
            n_b,
            img_off,
            img_size,
            total,
        )
    table = np.clip(np.round(np.rad2deg(bearings) * 100.0), -32768, 32767).astype("<i2").tobytes()
    return _header(MSG_SIMPLE_PING, version, total - HEADER_SIZE, src_device_id) + fire + meta + table + rows.tobytes()
