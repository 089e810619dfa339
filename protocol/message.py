"""The keyframe message an AUV sends the USV: pose, covariance, compressed sonar contacts, sonar geometry.

A ``KeyframeMessage`` holds exactly what the wire carries: its constructor rounds every field to its wire
precision, so ``decode_message(encode_message(m)) == m`` and ``message_from_json(message_to_json(m)) == m``
hold exactly.

Message schema
==============

Fields (JSON key, type, wire encoding):

- ``robot_id``: int 0..255, u8.
- ``keyframe_index``: int 0..2**32-1 (the AUV's keyframe counter), u32.
- ``stamp``: float, UNIX seconds of the keyframe, float64 (float32 would only resolve 128 s at 2025 epochs).
- ``pose``: ``{"x", "y", "z", "roll", "pitch", "yaw"}`` in metres and radians, the AUV's estimate in its own
  odometry frame (world x east, y north, z up; R = Rz(yaw) Ry(pitch) Rx(roll), body to world), 6 x float32
  (float32 keeps 1 mm at 10 km and 1e-7 rad).
- ``covariance``: 3 x 3 nested list, the symmetric covariance of (x, y, yaw) in m^2, m rad, rad^2; the wire
  carries its upper triangle (xx, xy, xyaw, yy, yyaw, yawyaw) as 6 x float32.
- ``sonar``: the geometry needed to turn a contact cell (r, b) into metres,
  ``x = r * range_resolution * cos(bearing[b])``, ``y = -r * range_resolution * sin(bearing[b])`` (sonar frame,
  elevation 0):

  - ``bearings_centideg``: list of ints, the Oculus bearing table exactly as on the Oculus wire (int16
    hundredths of a degree, positive to starboard). JSON input may give ``bearings_deg`` or ``bearings_rad``
    instead; they are rounded to 0.01 deg. On the modem wire the table is int16 centidegrees, delta-of-delta,
    zigzag varints, then raw deflate or raw LZMA2 if smaller (1 codec byte in front) -- a real 256-beam
    table takes about 60 bytes instead of 512.
  - ``range_resolution``: metres per range line, float32. ``n_ranges``: u16.
  - ``extrinsic``: the sonar's pose in the body frame, ``{"x", "y", "z", "roll", "pitch", "yaw"}`` (or the
    contract's text form ``"x y z roll pitch yaw"``), 6 x float32.
- ``contacts``: the compressed contact blob of ``protocol.contacts`` (opaque here). JSON holds it either as
  ``{"base64": "..."}`` (the blob itself, always lossless) or as ``{"shape": [n_ranges, n_beams], "cells":
  [[r, b], ...]}``, which ``message_from_json`` compresses with ``protocol.contacts.encode_contacts`` and
  ``message_to_json(msg, cells=True)`` produces with ``protocol.contacts.decode_contacts``.
- ``seq`` (JSON only, optional, ignored here): the frame-layer sequence number ``waterline frame encode`` uses
  (default: the keyframe index).

Binary layout (little-endian; 92 fixed bytes + bearing table + contacts):
``u8 version=1 | u8 robot_id | u32 keyframe_index | f64 stamp | 6 f32 pose | 6 f32 covariance |
f32 range_resolution | u16 n_ranges | 6 f32 extrinsic | u8 bearing codec, varint length, bearing bytes |
varint length, contact blob``. Integrity is the frame layer's job (per-frame CRC-16 and a whole-message
CRC-32 in ``protocol.frames``).

An example is ``tools/examples/keyframe_message.json``.
"""

from __future__ import annotations

import base64
import binascii
import lzma
import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.contacts import decode_contacts, encode_contacts
from protocol.errors import FrameError
from protocol.geometry import Extrinsic
from protocol.varint import get_varint, put_varint, unzigzag, zigzag

MESSAGE_VERSION = 1
MAX_BEAMS = 2048
MAX_CONTACTS_BYTES = 1 << 20
_CENTIDEG_PER_RAD = 18000.0 / math.pi
_FIXED = struct.Struct("<BBId" + "f" * 13 + "H" + "f" * 6)
_BEARINGS_RAW, _BEARINGS_DEFLATE, _BEARINGS_LZMA = 0, 1, 2
_LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME, "dict_size": 1 << 16}]  # tables are < 8 KB
POSE_KEYS = ("x", "y", "z", "roll", "pitch", "yaw")
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # covariance entries on the wire
Pose6 = tuple[float, float, float, float, float, float]  # x, y, z (m), roll, pitch, yaw (rad)
Covariance3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]  # row-major 3x3


def _f32(v: float) -> float:
    """The float32 value nearest to v, as a Python float (what the wire carries)."""
    f = float(np.float32(v))
    if not math.isfinite(f):
        raise FrameError(f"value {v!r} is not a finite float32")
    return f


def _int_in(v: Any, lo: int, hi: int, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= int(v) <= hi:
        raise FrameError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


def _f32_extrinsic(e: Extrinsic) -> Extrinsic:
    return Extrinsic(*(_f32(getattr(e, k)) for k in POSE_KEYS))


@dataclass(frozen=True, slots=True)
class SonarGeometry:
    """Bearings (radians, positive to starboard, rounded to the Oculus 0.01 deg), range step, rows, mounting."""

    bearings_rad: tuple[float, ...]
    range_resolution: float
    n_ranges: int
    extrinsic: Extrinsic = field(default_factory=Extrinsic)

    def __post_init__(self) -> None:
        cd = centidegrees(self.bearings_rad)
        if not 1 <= cd.size <= MAX_BEAMS:
            raise FrameError(f"sonar geometry needs 1..{MAX_BEAMS} bearings, got {cd.size}")
        object.__setattr__(self, "bearings_rad", tuple(float(c) / _CENTIDEG_PER_RAD for c in cd.tolist()))
        res = _f32(self.range_resolution)
        if res <= 0.0:
            raise FrameError(f"range_resolution must be > 0, got {self.range_resolution!r}")
        object.__setattr__(self, "range_resolution", res)
        object.__setattr__(self, "n_ranges", _int_in(self.n_ranges, 0, 0xFFFF, "n_ranges"))
        object.__setattr__(self, "extrinsic", _f32_extrinsic(self.extrinsic))

    @classmethod
    def from_centidegrees(
        cls, centideg: ArrayLike, range_resolution: float, n_ranges: int, extrinsic: Extrinsic = Extrinsic()
    ) -> SonarGeometry:
        """Build from the Oculus int16 bearing table (hundredths of a degree)."""
        rad = np.asarray(centideg, dtype=np.float64) / _CENTIDEG_PER_RAD
        return cls(tuple(rad.tolist()), range_resolution, n_ranges, extrinsic)

    @property
    def n_beams(self) -> int:
        return len(self.bearings_rad)

    @property
    def bearings_centideg(self) -> NDArray[np.int16]:
        return centidegrees(self.bearings_rad)

    def polar(self, cells: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(N, 2) integer cells [range index, beam index] to their ranges (m) and bearings (rad, to starboard)."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        rho = c[:, 0].astype(np.float64) * np.float64(self.range_resolution)
        bearings: NDArray[np.float64] = np.asarray(self.bearings_rad, dtype=np.float64)[c[:, 1]]
        return rho, bearings

    def cells_to_points(self, cells: ArrayLike) -> NDArray[np.float64]:
        """(N, 2) integer cells [range index, beam index] to (N, 2) points (x, y) in metres in the sonar frame."""
        rho, b = self.polar(cells)
        return np.column_stack([rho * np.cos(b), -rho * np.sin(b)])

    def body_points(self, cells: ArrayLike, elevation_rad: ArrayLike = 0.0) -> NDArray[np.float64]:
        """(N, 2) cells to (N, 3) points in the robot's body frame: at `elevation_rad` in the sonar frame (one
        value or one per cell; up positive, 0 the fan's centre), through the sonar's extrinsic."""
        rho, b = self.polar(cells)
        e = np.broadcast_to(np.asarray(elevation_rad, dtype=np.float64), rho.shape)
        ray = np.column_stack([np.cos(e) * np.cos(b), -np.cos(e) * np.sin(b), np.sin(e)])
        return self.extrinsic.apply(rho[:, None] * ray)

    def horizontal_elevations(
        self, cells: ArrayLike, level_from_body: NDArray[np.float64], half_aperture_rad: float
    ) -> NDArray[np.float64]:
        """Per cell, the elevation (sonar frame) of the ray of its beam nearest the horizontal of a level frame
        (`level_from_body`: the body's roll and pitch), within +-`half_aperture_rad` of the fan's centre: the
        horizontal ray when the vertical fan spans it, else the fan's edge nearest it."""
        _, b = self.polar(cells)
        a = (np.asarray(level_from_body, dtype=np.float64) @ self.extrinsic.rotation())[2]  # level z of the sonar axes
        # level z of the ray (cos e cos b, -cos e sin b, sin e) is cos e (a0 cos b - a1 sin b) + a2 sin e: zero at
        # tan e = -(a0 cos b - a1 sin b) / a2, the one elevation within +-90 deg where it crosses the horizontal
        sign = 1.0 if a[2] >= 0.0 else -1.0
        e = np.arctan2(-sign * (a[0] * np.cos(b) - a[1] * np.sin(b)), abs(a[2]))
        out: NDArray[np.float64] = np.clip(e, -half_aperture_rad, half_aperture_rad)
        return out


def centidegrees(bearings_rad: ArrayLike) -> NDArray[np.int16]:
    """Radians to the Oculus int16 hundredths of a degree (rounded); raises ``FrameError`` out of int16 range."""
    b = np.asarray(bearings_rad, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(b)):
        raise FrameError("bearings must be finite")
    cd = np.rint(b * _CENTIDEG_PER_RAD)
    if cd.size and (cd.min() < -32768 or cd.max() > 32767):
        raise FrameError("bearings must lie within +-327.68 deg (int16 centidegrees)")
    return cd.astype(np.int16)


@dataclass(frozen=True, slots=True)
class KeyframeMessage:
    """One AUV keyframe as sent over the modem; every field is rounded to its wire precision on construction."""

    robot_id: int
    keyframe_index: int
    stamp: float
    pose: Pose6
    covariance: Covariance3
    contacts: bytes
    sonar: SonarGeometry

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int_in(self.robot_id, 0, 255, "robot_id"))
        object.__setattr__(self, "keyframe_index", _int_in(self.keyframe_index, 0, 0xFFFFFFFF, "keyframe_index"))
        stamp = float(self.stamp)
        if not math.isfinite(stamp):
            raise FrameError(f"stamp must be finite, got {self.stamp!r}")
        object.__setattr__(self, "stamp", stamp)
        pose = np.asarray(self.pose, dtype=np.float64).reshape(-1)
        if pose.size != 6:
            raise FrameError(f"pose must be (x, y, z, roll, pitch, yaw), got {pose.size} values")
        object.__setattr__(self, "pose", tuple(_f32(v) for v in pose.tolist()))
        object.__setattr__(self, "covariance", canonical_covariance(self.covariance))
        if not isinstance(self.contacts, (bytes, bytearray, memoryview)):
            raise FrameError(f"contacts must be bytes, got {type(self.contacts).__name__}")
        object.__setattr__(self, "contacts", bytes(self.contacts))
        if len(self.contacts) > MAX_CONTACTS_BYTES:
            raise FrameError(f"contacts blob of {len(self.contacts)} bytes exceeds {MAX_CONTACTS_BYTES}")
        if not isinstance(self.sonar, SonarGeometry):
            raise FrameError("sonar must be a SonarGeometry")

    @property
    def pose_se2(self) -> tuple[float, float, float]:
        """(x, y, yaw): the planar pose the graph uses."""
        return self.pose[0], self.pose[1], self.pose[5]

    def covariance_matrix(self) -> NDArray[np.float64]:
        return np.array(self.covariance, dtype=np.float64)


def _symmetric(upper: Sequence[float]) -> Covariance3:
    """The symmetric 3x3 matrix whose upper triangle, in wire order, is ``upper``."""
    m = [[0.0] * 3 for _ in range(3)]
    for (i, j), v in zip(_UPPER, upper, strict=True):
        m[i][j] = m[j][i] = v
    r0, r1, r2 = m
    return (r0[0], r0[1], r0[2]), (r1[0], r1[1], r1[2]), (r2[0], r2[1], r2[2])


def canonical_covariance(cov: ArrayLike) -> Covariance3:
    """A 3x3 covariance as the message stores it: checked finite, symmetric and with a non-negative diagonal,
    rounded to its wire precision. ``FrameError`` otherwise."""
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise FrameError(f"covariance must be a finite 3x3 matrix, got shape {c.shape}")
    scale = max(1.0, float(np.abs(c).max()))
    if float(np.abs(c - c.T).max()) > 1e-6 * scale:
        raise FrameError("covariance must be symmetric")
    if np.any(np.diag(c) < 0.0):
        raise FrameError("covariance diagonal must be >= 0")
    return _symmetric([_f32(c[i, j]) for i, j in _UPPER])


# ---- the bearing table ------------------------------------------------------------------------------


def encode_bearings(centideg: ArrayLike) -> bytes:
    """Int16 centidegrees -> codec byte + (n, first, first delta, deltas of deltas) as zigzag varints, compressed if smaller."""
    c = np.asarray(centideg, dtype=np.int64).reshape(-1)
    seq = np.concatenate([[c.size], c[:1], np.diff(c[:2]), np.diff(c, 2)])
    raw = bytearray()
    for v in seq.tolist():
        put_varint(raw, zigzag(v))
    deflater = zlib.compressobj(9, zlib.DEFLATED, -15)
    candidates = [
        (_BEARINGS_RAW, bytes(raw)),
        (_BEARINGS_DEFLATE, deflater.compress(bytes(raw)) + deflater.flush()),
        (_BEARINGS_LZMA, lzma.compress(bytes(raw), format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS)),
    ]
    codec, body = min(candidates, key=lambda cb: len(cb[1]))
    return bytes([codec]) + body


def decode_bearings(blob: bytes) -> NDArray[np.int16]:
    """Inverse of ``encode_bearings``; raises ``FrameError`` on anything malformed (output size is bounded)."""
    if not blob:
        raise FrameError("empty bearing table")
    codec, body = blob[0], bytes(blob[1:])
    limit = 3 * (MAX_BEAMS + 3)  # every value of an int16 table fits 3 varint bytes
    try:
        if codec == _BEARINGS_RAW:
            raw = body
        elif codec == _BEARINGS_DEFLATE:
            inflater = zlib.decompressobj(-15)
            raw = inflater.decompress(body, limit)
        elif codec == _BEARINGS_LZMA:
            raw = lzma.LZMADecompressor(format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS).decompress(body, limit)
        else:
            raise FrameError(f"unknown bearing codec {codec}")
    except (zlib.error, lzma.LZMAError) as e:
        raise FrameError(f"bearing table does not decompress: {e}") from None
    vals: list[int] = []
    pos = 0
    while pos < len(raw) and len(vals) < MAX_BEAMS + 3:
        v, pos = get_varint(raw, pos, "bearing table", 3)
        vals.append(unzigzag(v))
    if not vals or not 1 <= vals[0] <= MAX_BEAMS or len(vals) != 1 + vals[0] or pos != len(raw):
        raise FrameError("bearing table length does not match its count")
    n = vals[0]
    if n == 1:
        c = np.array(vals[1:2], dtype=np.int64)
    else:
        d = np.cumsum(np.array(vals[2:], dtype=np.int64))
        c = np.concatenate([[vals[1]], vals[1] + np.cumsum(d)])
    if c.min() < -32768 or c.max() > 32767:
        raise FrameError("bearing table leaves the int16 range")
    return c.astype(np.int16)


# ---- binary --------------------------------------------------------------------------------------------


def encode_message(msg: KeyframeMessage) -> bytes:
    """The compact binary form of a keyframe message (see the module docstring for the layout)."""
    cov = msg.covariance
    s = msg.sonar
    e = s.extrinsic
    out = bytearray(
        _FIXED.pack(
            MESSAGE_VERSION,
            msg.robot_id,
            msg.keyframe_index,
            msg.stamp,
            *msg.pose,
            *(cov[i][j] for i, j in _UPPER),
            s.range_resolution,
            s.n_ranges,
            *(getattr(e, k) for k in POSE_KEYS),
        )
    )
    table = encode_bearings(s.bearings_centideg)
    put_varint(out, len(table))
    out += table
    put_varint(out, len(msg.contacts))
    out += msg.contacts
    return bytes(out)


def decode_message(data: bytes) -> KeyframeMessage:
    """Parse ``encode_message`` output; raises ``FrameError`` (never anything else) on malformed bytes."""
    data = bytes(data)
    if len(data) < _FIXED.size:
        raise FrameError(f"message of {len(data)} bytes is shorter than the {_FIXED.size}-byte fixed part")
    f = _FIXED.unpack_from(data, 0)
    if f[0] != MESSAGE_VERSION:
        raise FrameError(f"unsupported message version {f[0]}")
    pos = _FIXED.size
    n_table, pos = get_varint(data, pos, "bearing table length")
    if pos + n_table > len(data):
        raise FrameError("bearing table runs past the end of the message")
    centideg = decode_bearings(data[pos : pos + n_table])
    pos += n_table
    n_contacts, pos = get_varint(data, pos, "contact blob length")
    if pos + n_contacts != len(data):
        raise FrameError(f"contact blob length {n_contacts} does not match the {len(data) - pos} bytes left")
    cov = _symmetric(f[10:16])
    try:
        sonar = SonarGeometry.from_centidegrees(centideg, f[16], f[17], Extrinsic(*f[18:24]))
        return KeyframeMessage(f[1], f[2], f[3], f[4:10], cov, data[pos:], sonar)
    except (ValueError, OverflowError) as e:
        raise FrameError(f"message fields out of range: {e}") from None


# ---- JSON ----------------------------------------------------------------------------------------------

_JSON_KEYS = {"robot_id", "keyframe_index", "stamp", "pose", "covariance", "contacts", "sonar", "seq"}


def message_to_json(msg: KeyframeMessage, cells: bool = False) -> dict[str, Any]:
    """JSON-ready dict of a message; contacts as ``{"base64"}`` or, with ``cells``, as ``{"shape", "cells"}``."""
    s = msg.sonar
    if cells:
        got_cells, shape = decode_contacts(msg.contacts)
        contacts: dict[str, Any] = {
            "shape": [int(v) for v in shape],
            "cells": np.asarray(got_cells, dtype=np.int64).reshape(-1, 2).tolist(),
        }
    else:
        contacts = {"base64": base64.b64encode(msg.contacts).decode("ascii")}
    return {
        "robot_id": msg.robot_id,
        "keyframe_index": msg.keyframe_index,
        "stamp": msg.stamp,
        "pose": dict(zip(POSE_KEYS, msg.pose, strict=True)),
        "covariance": [list(r) for r in msg.covariance],
        "sonar": {
            "bearings_centideg": s.bearings_centideg.tolist(),
            "range_resolution": s.range_resolution,
            "n_ranges": s.n_ranges,
            "extrinsic": {k: getattr(s.extrinsic, k) for k in POSE_KEYS},
        },
        "contacts": contacts,
    }


def _pose_from_json(v: Any, name: str) -> Pose6:
    if isinstance(v, dict):
        if set(v) != set(POSE_KEYS):
            raise FrameError(f"{name} needs exactly the keys {', '.join(POSE_KEYS)}")
        values = [float(v[k]) for k in POSE_KEYS]
    elif isinstance(v, str):
        e = Extrinsic.parse(v)
        values = [getattr(e, k) for k in POSE_KEYS]
    elif isinstance(v, Sequence) and len(v) == 6:
        values = [float(x) for x in v]
    else:
        raise FrameError(f"{name} must be a mapping of {', '.join(POSE_KEYS)} or 6 numbers")
    x, y, z, roll, pitch, yaw = values
    return x, y, z, roll, pitch, yaw


def _sonar_from_json(d: Any) -> SonarGeometry:
    if not isinstance(d, dict):
        raise FrameError("sonar must be a mapping")
    given = [k for k in ("bearings_centideg", "bearings_deg", "bearings_rad") if k in d]
    if len(given) != 1:
        raise FrameError("sonar needs exactly one of bearings_centideg, bearings_deg, bearings_rad")
    extra = set(d) - {given[0], "range_resolution", "n_ranges", "extrinsic"}
    if extra:
        raise FrameError(f"unknown sonar keys: {', '.join(sorted(extra))}")
    b = np.asarray(d[given[0]], dtype=np.float64)
    rad = {"bearings_centideg": b / _CENTIDEG_PER_RAD, "bearings_deg": np.deg2rad(b), "bearings_rad": b}[given[0]]
    ext = Extrinsic(*_pose_from_json(d.get("extrinsic", [0.0] * 6), "sonar.extrinsic"))
    return SonarGeometry(tuple(rad.tolist()), d["range_resolution"], d["n_ranges"], ext)


def _contacts_from_json(d: Any) -> bytes:
    if isinstance(d, dict) and set(d) == {"base64"}:
        try:
            return base64.b64decode(d["base64"], validate=True)
        except (binascii.Error, TypeError, ValueError) as e:
            raise FrameError(f"contacts.base64 is not base64: {e}") from None
    if isinstance(d, dict) and set(d) == {"shape", "cells"}:
        shape = tuple(int(v) for v in d["shape"])
        if len(shape) != 2:
            raise FrameError("contacts.shape must be [n_ranges, n_beams]")
        cells = np.asarray(d["cells"], dtype=np.int64).reshape(-1, 2)
        return bytes(encode_contacts(cells, shape))
    raise FrameError('contacts must be {"base64": ...} or {"shape": [R, B], "cells": [[r, b], ...]}')


def message_from_json(d: dict[str, Any]) -> KeyframeMessage:
    """Parse the JSON form (see the module docstring); raises ``FrameError`` with the offending key."""
    if not isinstance(d, dict):
        raise FrameError("a keyframe message must be a JSON object")
    missing = _JSON_KEYS - {"seq"} - set(d)
    extra = set(d) - _JSON_KEYS
    if missing or extra:
        raise FrameError(f"keyframe message: missing {sorted(missing)}, unknown {sorted(extra)}")
    try:
        return KeyframeMessage(
            robot_id=d["robot_id"],
            keyframe_index=d["keyframe_index"],
            stamp=d["stamp"],
            pose=_pose_from_json(d["pose"], "pose"),
            covariance=d["covariance"],
            contacts=_contacts_from_json(d["contacts"]),
            sonar=_sonar_from_json(d["sonar"]),
        )
    except (TypeError, ValueError, KeyError) as e:
        raise FrameError(f"keyframe message: {e}") from None
