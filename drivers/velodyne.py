"""Velodyne VLP-16 / HDL-32E / VLP-32C data and position packets: decode, assemble revolutions, encode.

Data packets are 1206 bytes (docs/WIRE_FORMATS.md §1): 12 blocks of (flag 0xEEFF, azimuth in 0.01°, 32 x (u16
distance, u8 reflectivity)), then a u32 timestamp (µs past the hour), the return mode and the product byte.
The family is told by the product byte only. Decoding is vectorised over any number of packets.

Points follow the ROS velodyne driver (and tier4/nebula) exactly: with the Velodyne azimuth ``a`` (clockwise
from forward), the laser's ``rot_correction`` ``rc`` and ``vert_correction`` ``w``, the ray heading is
``th = a - rc`` and a range ``d`` lands at ``x = d cos w cos th``, ``y = -d cos w sin th``, ``z = d sin w``
(sensor frame, x forward, y left, z up). Vertical/horizontal offsets and the two-point distance correction
are applied as ros-drivers ``rawdata.cc`` does when the calibration has them.

The azimuth of each firing is interpolated from the packet's own block azimuths and the firing timing, so a
packet decodes the same whatever arrives before or after it.
"""

from __future__ import annotations

import importlib.resources
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from drivers.config import VelodyneConfig
from drivers.nmea import nmea_checksum
from drivers.stream import ParserStats
from drivers.velodyne_kernel import plain_points, select_points
from protocol.errors import ConfigError, DecodeError

log = logging.getLogger(__name__)

DATA_PORT = 2368
POSITION_PORT = 8308
PACKET_SIZE = 1206
POSITION_PACKET_SIZE = 512
BLOCK_FLAG = 0xEEFF
STRONGEST, LAST, DUAL = 0x37, 0x38, 0x39
HDL32E, VLP16, VLP16_HIRES, VLP32C = 0x21, 0x22, 0x24, 0x28
RETURN_MODES = (STRONGEST, LAST, DUAL)

_CHANNEL = np.dtype([("distance", "<u2"), ("reflectivity", "u1")])
_BLOCK = np.dtype([("flag", "<u2"), ("azimuth", "<u2"), ("channels", _CHANNEL, (32,))])
PACKET_DTYPE = np.dtype([("blocks", _BLOCK, (12,)), ("timestamp", "<u4"), ("return_mode", "u1"), ("product", "u1")])
assert PACKET_DTYPE.itemsize == PACKET_SIZE

# Point columns of decoded packets and of Scan.points.
X, Y, Z, INTENSITY, RING, TIME = range(6)


@dataclass(frozen=True, slots=True)
class _Family:
    name: str
    lasers: int
    sequence_us: float  # one block's firing time (one sequence; two 16-laser sequences for the VLP-16)
    firing_us: tuple[float, ...]  # per channel j: firing time after the block's first firing
    calibration: str  # bundled generic calibration


def _firings(fn: Any) -> tuple[float, ...]:
    return tuple(float(fn(j)) for j in range(32))


# Timing: VLP-32C manual (pairs, 2.304 µs, 55.296 µs sequence; docs/WIRE_FORMATS.md §1); VLP-16 manual 63-9243
# (16 x 2.304 µs + 18.432 µs recharge = 55.296 µs, two sequences per block); HDL-32E manual (32 single
# firings x 1.152 µs + 9.216 µs recharge = 46.08 µs).
_FAMILIES: dict[int, _Family] = {
    VLP32C: _Family("VLP-32C", 32, 55.296, _firings(lambda j: 2.304 * (j // 2)), "VLP-32C.yaml"),
    VLP16: _Family("VLP-16", 16, 110.592, _firings(lambda j: 55.296 * (j // 16) + 2.304 * (j % 16)), "VLP-16.yaml"),
    VLP16_HIRES: _Family("VLP-16 Hi-Res", 16, 110.592, _firings(lambda j: 55.296 * (j // 16) + 2.304 * (j % 16)), "VLP-16.yaml"),
    HDL32E: _Family("HDL-32E", 32, 46.080, _firings(lambda j: 1.152 * j), "HDL-32E.yaml"),
}
_PRODUCTS = tuple(_FAMILIES)
_FAMILY_INDEX = np.full(256, -1, dtype=np.int64)
_FAMILY_INDEX[list(_PRODUCTS)] = np.arange(len(_PRODUCTS))
_FIRING_US = np.array([_FAMILIES[p].firing_us for p in _PRODUCTS])  # (F, 32)
_BLOCK_US = np.array(
    [[[_FAMILIES[p].sequence_us * (k // 2 if dual else k) for k in range(12)] for dual in (False, True)] for p in _PRODUCTS]
)  # (F, 2, 12): first firing of block k after the packet timestamp, single / dual return
_LASERS = np.array([_FAMILIES[p].lasers for p in _PRODUCTS])


def product_name(product: int) -> str:
    """The family name of a product byte ('unknown 0x..' when unsupported)."""
    return _FAMILIES[product].name if product in _FAMILIES else f"unknown 0x{product:02x}"


def firing_offsets_s(product: int, return_mode: int = STRONGEST) -> NDArray[np.float64]:
    """(12, 32) firing time of each block/channel after the packet timestamp, seconds."""
    fam = _family(product)
    block = _BLOCK_US[_PRODUCTS.index(product), int(return_mode == DUAL)]
    offsets_s: NDArray[np.float64] = (block[:, None] + np.asarray(fam.firing_us)[None, :]) * 1e-6
    return offsets_s


def _family(product: int) -> _Family:
    if product not in _FAMILIES:
        raise ConfigError(
            f"Velodyne product 0x{product:02x} is not supported (supported: {', '.join(f'0x{p:02x}' for p in _PRODUCTS)})"
        )
    return _FAMILIES[product]


# --------------------------------------------------------------------------------------------- calibration


@dataclass(frozen=True, eq=False)
class VelodyneCalibration:
    """Per-laser corrections from a ROS-velodyne calibration yaml (angles in rad, lengths in m).

    Arrays have one entry per laser id. ``ring`` ranks the lasers by elevation (0 = lowest), as ROS does.
    """

    vert_correction: NDArray[np.float64]
    rot_correction: NDArray[np.float64]
    distance_resolution: float
    vert_offset_correction: NDArray[np.float64]
    horiz_offset_correction: NDArray[np.float64]
    dist_correction: NDArray[np.float64]
    dist_correction_x: NDArray[np.float64]
    dist_correction_y: NDArray[np.float64]
    two_point_correction: bool
    focal_distance: NDArray[np.float64]
    focal_slope: NDArray[np.float64]
    min_intensity: NDArray[np.float64]
    max_intensity: NDArray[np.float64]
    ring: NDArray[np.int64] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "ring", np.argsort(np.argsort(self.vert_correction, kind="stable"), kind="stable"))
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @property
    def num_lasers(self) -> int:
        return len(self.vert_correction)

    @property
    def has_offsets(self) -> bool:
        """True when any offset or distance correction is non-zero (the decoder's general path)."""
        return any(
            bool(np.any(a != 0))
            for a in (
                self.vert_offset_correction,
                self.horiz_offset_correction,
                self.dist_correction,
                self.dist_correction_x,
                self.dist_correction_y,
            )
        )

    @classmethod
    def from_dict(cls, doc: Any, source: str = "calibration") -> VelodyneCalibration:
        """Build from a parsed ROS-velodyne calibration document."""
        if not isinstance(doc, dict) or not isinstance(doc.get("lasers"), list) or not doc["lasers"]:
            raise ConfigError(f"{source}: not a ROS velodyne calibration (no 'lasers' list)")
        lasers = doc["lasers"]
        n = len(lasers)
        if n not in (16, 32) or doc.get("num_lasers", n) != n:
            raise ConfigError(f"{source}: {n} lasers (num_lasers {doc.get('num_lasers')}); want 16 or 32")
        try:
            ids = [int(la["laser_id"]) for la in lasers]
            if sorted(ids) != list(range(n)):
                raise ConfigError(f"{source}: laser_id values must be 0..{n - 1}, each once")
            order = np.argsort(ids)

            def col(key: str, default: float | None = 0.0) -> NDArray[np.float64]:
                if default is None and any(key not in la for la in lasers):
                    raise ConfigError(f"{source}: every laser needs '{key}'")
                return np.array([float(la.get(key, default)) for la in lasers])[order]

            resolution = float(doc.get("distance_resolution", 0.002))
            if not 0.0 < resolution < 1.0:
                raise ConfigError(f"{source}: distance_resolution {resolution} m is implausible")
            return cls(
                vert_correction=col("vert_correction", None),
                rot_correction=col("rot_correction", None),
                distance_resolution=resolution,
                vert_offset_correction=col("vert_offset_correction"),
                horiz_offset_correction=col("horiz_offset_correction"),
                dist_correction=col("dist_correction"),
                dist_correction_x=col("dist_correction_x"),
                dist_correction_y=col("dist_correction_y"),
                two_point_correction=all("dist_correction_x" in la for la in lasers),
                focal_distance=col("focal_distance"),
                focal_slope=col("focal_slope"),
                min_intensity=col("min_intensity", 0.0),
                max_intensity=col("max_intensity", 255.0),
            )
        except (TypeError, ValueError, KeyError) as e:
            raise ConfigError(f"{source}: bad laser entry ({e})") from None


def load_calibration(path: str | Path) -> VelodyneCalibration:
    """Read a ROS-velodyne calibration yaml (``lasers: [{laser_id, rot_correction, vert_correction, ...}]``)."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"calibration {path}: {e}") from None
    return VelodyneCalibration.from_dict(doc, str(path))


def default_calibration(product: int = VLP32C) -> VelodyneCalibration:
    """The bundled generic calibration of a product (VLP-32C by default)."""
    res = importlib.resources.files("drivers.calibrations") / _family(product).calibration
    return VelodyneCalibration.from_dict(yaml.safe_load(res.read_text()), f"bundled {res.name}")


# --------------------------------------------------------------------------------------------- decoding


@dataclass(frozen=True, eq=False)
class DecodedPackets:
    """The accepted packets of a batch, decoded. P = accepted packets.

    ``points[p, k, j]`` is ``x y z intensity ring time`` of block k, channel j (time: seconds after the
    packet timestamp); slots without a return (distance 0) hold garbage and must be masked with
    ``distance > 0``.
    """

    points: NDArray[np.float32]  # (P, 12, 32, 6)
    distance: NDArray[np.float32]  # (P, 12, 32) metres, 0 = no return
    azimuth_cdeg: NDArray[np.uint16]  # (P, 12) block azimuths
    return_type: NDArray[np.uint8]  # (P, 12) STRONGEST or LAST per block
    timestamp_us: NDArray[np.int64]  # (P,) µs past the hour
    return_mode: NDArray[np.uint8]  # (P,)
    product: NDArray[np.uint8]  # (P,)
    accepted: NDArray[np.bool_]  # (input packets,) which ones were decoded


def packet_ok(raw: NDArray[np.void], lasers: int | None = None) -> NDArray[np.bool_]:
    """Per packet of a PACKET_DTYPE array: flags, azimuths, return mode and product are all valid."""
    blocks = raw["blocks"]
    ok: NDArray[np.bool_] = np.all(blocks["flag"] == BLOCK_FLAG, axis=1) & np.all(blocks["azimuth"] < 36000, axis=1)
    ok &= np.isin(raw["return_mode"], RETURN_MODES)
    fam = _FAMILY_INDEX[raw["product"]]
    ok &= fam >= 0
    if lasers is not None:
        ok &= _LASERS[fam] == lasers
    return ok


def decode_packets(data: bytes | bytearray | memoryview | NDArray[np.uint8], calib: VelodyneCalibration) -> DecodedPackets:
    """Decode concatenated 1206-byte data packets; invalid ones (flags, azimuth, mode, product/laser count) are
    left out and marked in ``accepted``. Raises DecodeError only if the buffer is not a whole number of packets."""
    buf = memoryview(data).cast("B") if not isinstance(data, np.ndarray) else data.reshape(-1)
    if len(buf) % PACKET_SIZE:
        raise DecodeError(f"{len(buf)} bytes is not a whole number of {PACKET_SIZE}-byte Velodyne packets")
    raw = np.frombuffer(buf, dtype=PACKET_DTYPE)
    accepted = packet_ok(raw, calib.num_lasers)
    pk = raw if accepted.all() else raw[accepted]
    n = len(pk)
    blocks = pk["blocks"]
    mode = pk["return_mode"]
    dual = mode == DUAL
    fam = _FAMILY_INDEX[pk["product"]]
    block_us = _BLOCK_US[fam, dual.astype(np.int64)]  # (P, 12)
    firing_us = _FIRING_US[fam]  # (P, 32)
    laser = np.arange(32) % calib.num_lasers

    # Azimuth of each firing: the block azimuth plus the rotation rate times the firing's delay. The rate is
    # the packet's median block-to-block step (robust to a packet whose blocks jump, e.g. at a FOV limit).
    az_cdeg = blocks["azimuth"]
    steps = (az_cdeg[:, 2:].astype(np.int64) - az_cdeg[:, :-2]) % 36000  # two blocks apart: dual pairs too
    rate = np.median(steps, axis=1) * 0.01 / (block_us[:, 2] - block_us[:, 0])  # deg per µs
    a = np.deg2rad(az_cdeg * 0.01)
    b = np.deg2rad(rate[:, None] * firing_us) - calib.rot_correction[laser][None, :]
    ca, sa = np.cos(a).astype(np.float32), np.sin(a).astype(np.float32)  # (P, 12)
    cb, sb = np.cos(b).astype(np.float32), np.sin(b).astype(np.float32)  # (P, 32)

    ch = blocks["channels"]
    raw_d = ch["distance"]
    cos_w = np.cos(calib.vert_correction[laser]).astype(np.float32)
    sin_w = np.sin(calib.vert_correction[laser]).astype(np.float32)
    out = np.empty((n, 12, 32, 6), dtype=np.float32)
    dist = np.empty((n, 12, 32), dtype=np.float32)
    plain_points(
        raw_d,
        ch["reflectivity"],
        np.float32(calib.distance_resolution),
        ca,
        sa,
        cb,
        sb,
        cos_w,
        sin_w,
        calib.ring[laser].astype(np.float32),
        np.ascontiguousarray(block_us, dtype=np.float64),
        np.ascontiguousarray(firing_us, dtype=np.float64),
        out,
        dist,
    )
    if calib.has_offsets:
        cos_th = ca[:, :, None] * cb[:, None, :] - sa[:, :, None] * sb[:, None, :]
        sin_th = sa[:, :, None] * cb[:, None, :] + ca[:, :, None] * sb[:, None, :]
        dist = _decode_general(dist, cos_th, sin_th, cos_w, sin_w, calib, laser, out)
    if np.any(calib.focal_slope != 0):
        focal_offset = 256.0 * (1.0 - calib.focal_distance[laser] / 13100.0) ** 2
        sqr = (1.0 - raw_d.astype(np.float32) / 65535.0) ** 2
        out[..., INTENSITY] += (calib.focal_slope[laser] * np.abs(focal_offset - 256.0 * sqr)).astype(np.float32)
    if np.any(calib.min_intensity > 0) or np.any(calib.max_intensity < 255):
        np.clip(
            out[..., INTENSITY],
            calib.min_intensity[laser].astype(np.float32),
            calib.max_intensity[laser].astype(np.float32),
            out=out[..., INTENSITY],
        )

    odd = (np.arange(12) % 2).astype(bool)
    return_type = np.where(dual[:, None], np.where(odd, STRONGEST, LAST)[None, :], mode[:, None]).astype(np.uint8)
    return DecodedPackets(
        points=out,
        distance=dist,
        azimuth_cdeg=az_cdeg.copy(),
        return_type=return_type,
        timestamp_us=pk["timestamp"].astype(np.int64),
        return_mode=mode.copy(),
        product=pk["product"].copy(),
        accepted=accepted,
    )


def _decode_general(
    dist: NDArray[np.float32],
    cos_th: NDArray[np.float32],
    sin_th: NDArray[np.float32],
    cos_w: NDArray[np.float32],
    sin_w: NDArray[np.float32],
    calib: VelodyneCalibration,
    laser: NDArray[np.int64],
    out: NDArray[np.float32],
) -> NDArray[np.float32]:
    """ros-drivers rawdata.cc with offsets and the two-point distance correction; returns corrected distance."""
    f32 = np.float32
    dc = calib.dist_correction[laser].astype(f32)
    vo = calib.vert_offset_correction[laser].astype(f32)
    ho = calib.horiz_offset_correction[laser].astype(f32)
    d = np.where(dist > 1e-6, dist + dc, dist)
    if calib.two_point_correction:
        xy = d * cos_w - vo * sin_w
        xx = np.abs(xy * sin_th - ho * cos_th)
        yy = np.abs(xy * cos_th + ho * sin_th)
        dcx = calib.dist_correction_x[laser].astype(f32)
        dcy = calib.dist_correction_y[laser].astype(f32)
        d_x = d + (dc - dcx) * (xx - f32(2.4)) / f32(25.04 - 2.4) + dcx - dc
        d_y = d + (dc - dcy) * (yy - f32(1.93)) / f32(25.04 - 1.93) + dcy - dc
    else:
        d_x = d_y = d
    xy_x = d_x * cos_w - vo * sin_w
    xy_y = d_y * cos_w - vo * sin_w
    # Velodyne frame (x right, y forward) -> ROS (x forward, y left): x_ros = y_vel, y_ros = -x_vel.
    out[..., X] = xy_y * cos_th + ho * sin_th
    out[..., Y] = -(xy_x * sin_th - ho * cos_th)
    out[..., Z] = d_y * sin_w + vo * cos_w
    return np.where(dist > 0, d, 0).astype(f32)


# --------------------------------------------------------------------------------------------- revolutions


@dataclass(frozen=True, eq=False)
class Scan:
    """One revolution: ``points`` (N, 6) float32 columns x y z intensity ring time (sensor frame, metres;
    time in seconds after ``stamp_ns``, the first firing of the scan's first block).

    ``stamp_ns`` is the host receive time of the packet holding that block; ``sensor_time_us`` the sensor's
    own µs-past-the-hour clock for that firing (GPS-synchronised when PPS is locked).
    """

    points: NDArray[np.float32]
    stamp_ns: int
    sensor_time_us: int
    blocks: int
    product: int
    return_mode: int

    @property
    def xyz(self) -> NDArray[np.float32]:
        return self.points[:, :3]

    @property
    def times(self) -> NDArray[np.float32]:
        return self.points[:, TIME]

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "velodyne_scan",
            "stamp_ns": self.stamp_ns,
            "sensor_time_us": self.sensor_time_us,
            "points": int(len(self.points)),
            "blocks": self.blocks,
            "product": product_name(self.product),
            "return_mode": f"0x{self.return_mode:02x}",
            "duration_s": float(self.times.max()) if len(self.points) else 0.0,
        }


_HOUR_US = 3_600_000_000
_MAX_CLOCK_STEP_US = 1_000_000  # a larger sensor-clock step between packets is a clock jump: use receive time
_WRAP_MIN_CDEG = 1000  # a revolution boundary drops the phased azimuth by more than 10 degrees


class RevolutionAssembler:
    """Streaming: data packets (bytes, receive time ns) in, completed revolutions out.

    A revolution ends where the block azimuth, measured from ``scan_phase_deg``, wraps. Packets of the wrong
    length or with bad flags/azimuths/mode/product are counted in ``stats.rejected`` and skipped.
    """

    def __init__(self, config: VelodyneConfig | None = None, calibration: VelodyneCalibration | None = None) -> None:
        self.config = config or VelodyneConfig()
        if calibration is None and self.config.calibration is not None:
            calibration = load_calibration(self.config.calibration)
        self.calibration = calibration
        self.stats = ParserStats()
        self._phase_cdeg = int(round(self.config.scan_phase_deg * 100)) % 36000
        self._last_phased: int | None = None
        self._clock_us: int | None = None  # unwrapped sensor time of the last accepted packet
        self._last_ts_us = 0
        self._last_recv_ns = 0
        self._pending: list[NDArray[np.float32]] = []
        self._start: tuple[float, int, int, int, int] | None = None  # (start µs, stamp ns, sensor µs, product, mode)
        self._blocks = 0
        self.missing_packets = 0  # packets inferred lost from steps of the sensor clock (see ``_count_gaps``)
        self._period_us: int | None = None

    def feed(self, packet: bytes, receive_time_ns: int) -> list[Scan]:
        """Consume one packet; return the revolutions it completed."""
        return self.feed_many([packet], [receive_time_ns])

    def feed_many(self, packets: Sequence[bytes], receive_times_ns: Sequence[int]) -> list[Scan]:
        """Consume packets in arrival order (decoded together, vectorised); return completed revolutions."""
        keep = [i for i, p in enumerate(packets) if len(p) == PACKET_SIZE]
        for i in set(range(len(packets))) - set(keep):
            self.stats.rejected += 1
            self.stats.skipped_bytes += len(packets[i])
        if not keep:
            return []
        buf = b"".join(packets[i] for i in keep)
        recv = np.asarray([receive_times_ns[i] for i in keep], dtype=np.int64)
        calib = self.calibration
        if calib is None:
            raw = np.frombuffer(buf, dtype=PACKET_DTYPE)
            good = packet_ok(raw)
            if not good.any():
                self._reject(len(keep))
                return []
            calib = self.calibration = default_calibration(int(raw["product"][np.argmax(good)]))
        dec = decode_packets(buf, calib)
        n_ok = int(dec.accepted.sum())
        self.stats.accepted += n_ok
        self._reject(len(keep) - n_ok)
        if n_ok == 0:
            return []
        return self._assemble(dec, recv[dec.accepted])

    def flush(self) -> list[Scan]:
        """Return the revolution in progress (if any) and start afresh."""
        scans = [self._emit()] if self._start is not None else []
        self._last_phased = None
        return scans

    def _reject(self, n: int) -> None:
        self.stats.rejected += n
        self.stats.skipped_bytes += n * PACKET_SIZE

    def _clock(self, ts_us: NDArray[np.int64], recv_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """Unwrapped sensor time per packet (µs): hour wraps removed, clock jumps bridged by receive time."""
        prev_ts = np.concatenate([[self._last_ts_us], ts_us[:-1]])
        prev_recv = np.concatenate([[self._last_recv_ns], recv_ns[:-1]])
        step = (ts_us - prev_ts) % _HOUR_US
        jump = step > _MAX_CLOCK_STEP_US
        step = np.where(jump, np.maximum((recv_ns - prev_recv) // 1000, 0), step)
        if self._clock_us is None:
            step[0] = 0
            base = int(ts_us[0])
        else:
            base = self._clock_us
        first = 1 if self._clock_us is None else 0
        self._count_gaps(step[first:], jump[first:])
        clock: NDArray[np.int64] = base + np.cumsum(step)
        self._clock_us, self._last_ts_us, self._last_recv_ns = int(clock[-1]), int(ts_us[-1]), int(recv_ns[-1])
        return clock

    def _count_gaps(self, step: NDArray[np.int64], jump: NDArray[np.bool_]) -> None:
        """Packets leave at a fixed period; the smallest positive clock step seen is taken as it, and a step of
        k periods means k - 1 packets were lost (dropped by the network, the host or a full socket buffer)."""
        pos = step[step > 0]
        if pos.size:
            self._period_us = int(pos.min()) if self._period_us is None else min(self._period_us, int(pos.min()))
        if not self._period_us or jump.any():
            return
        lost = np.rint(step / self._period_us).astype(np.int64) - 1
        n = int(lost[step > 1.5 * self._period_us].sum())
        if n:
            self.missing_packets += n
            log.log(
                logging.WARNING if n >= 10 else logging.DEBUG,
                "Velodyne: %d packet(s) missing (%d so far)",
                n,
                self.missing_packets,
            )

    def _assemble(self, dec: DecodedPackets, recv_ns: NDArray[np.int64]) -> list[Scan]:
        cfg = self.config
        n = len(dec.timestamp_us)
        clock = self._clock(dec.timestamp_us, recv_ns)
        block_start_us = clock[:, None] + dec.points[:, :, 0, TIME].astype(np.float64) * 1e6  # (P, 12) first firing

        phased = ((dec.azimuth_cdeg.astype(np.int64) - self._phase_cdeg) % 36000).reshape(-1)
        prev = np.concatenate([[phased[0] if self._last_phased is None else self._last_phased], phased[:-1]])
        cut = prev - phased > _WRAP_MIN_CDEG
        if self._start is None:
            cut[0] = True
        self._last_phased = int(phased[-1])
        scan_of_block = np.cumsum(cut) - 1  # -1: the revolution in progress from earlier batches
        starts = np.flatnonzero(cut)

        # Point selection.
        d = dec.distance
        mask = (d > 0) & (d >= cfg.min_range_m) & (d <= cfg.max_range_m)
        rt = dec.return_type
        is_dual = (dec.return_mode == DUAL)[:, None]
        if cfg.returns == "strongest":
            mask &= ~is_dual[:, :, None] | (rt == STRONGEST)[:, :, None]
        elif cfg.returns == "last":
            mask &= ~is_dual[:, :, None] | (rt == LAST)[:, :, None]
        else:  # both: drop a strongest return identical to its last return
            same = np.zeros_like(mask)
            same[:, 1::2] = d[:, 1::2] == d[:, 0::2]
            mask &= ~(is_dual[:, :, None] & same)
        if cfg.azimuth_window_deg is not None:
            lo, hi = (int(round(v * 100)) % 36000 for v in cfg.azimuth_window_deg)
            az = dec.azimuth_cdeg
            inside = (az >= lo) & (az <= hi) if lo <= hi else (az >= lo) | (az <= hi)
            mask &= inside[:, :, None]

        # Scan-relative times: per block, its packet's clock minus its scan's start.
        start_us = block_start_us.reshape(-1)[starts]
        pending_start = self._start[0] if self._start is not None else 0.0
        scan_start = start_us[np.maximum(scan_of_block, 0)] if len(starts) else np.zeros(n * 12)
        scan_start = np.where(scan_of_block >= 0, scan_start, pending_start)
        offset_s = ((clock[:, None] - scan_start.reshape(n, 12)) * 1e-6).astype(np.float32)
        per_block = np.count_nonzero(mask.reshape(n * 12, -1), axis=1)
        first_point = np.concatenate([[0], np.cumsum(per_block)])  # of each block among the selected points
        selected = np.empty((int(first_point[-1]), 6), np.float32)
        select_points(dec.points, mask, offset_s, selected)  # times kept >= 0: float rounding at a scan's first firing
        block_bounds = np.concatenate([starts, [n * 12]])
        bounds = first_point[block_bounds]
        scans: list[Scan] = []
        self._blocks += int(block_bounds[0])
        self._pending.append(selected[: bounds[0]])
        for s, b in enumerate(starts):
            if self._start is not None:
                scans.append(self._emit())
            p, k = divmod(int(b), 12)
            self._start = (
                float(start_us[s]),
                int(recv_ns[p]),
                int(round(dec.timestamp_us[p] + block_start_us[p, k] - clock[p])) % _HOUR_US,
                int(dec.product[p]),
                int(dec.return_mode[p]),
            )
            self._pending = [selected[bounds[s] : bounds[s + 1]]]
            self._blocks = int(block_bounds[s + 1] - b)
        return scans

    def _emit(self) -> Scan:
        assert self._start is not None
        _, stamp, sensor_us, product, mode = self._start
        pts = np.concatenate(self._pending) if self._pending else np.empty((0, 6), np.float32)
        scan = Scan(points=pts, stamp_ns=stamp, sensor_time_us=sensor_us, blocks=self._blocks, product=product, return_mode=mode)
        self._pending, self._start, self._blocks = [], None, 0
        return scan


# --------------------------------------------------------------------------------------------- position packets


PPS_STATUS = {0: "absent", 1: "synchronizing", 2: "locked", 3: "error"}


@dataclass(frozen=True, slots=True)
class PositionPacket:
    """A 512-byte position/telemetry packet (UDP 8308): sensor time, PPS state and the GPS NMEA sentence."""

    timestamp_us: int
    pps_status: int
    nmea: str

    @property
    def nmea_checksum_ok(self) -> bool:
        """The NMEA sentence's XOR checksum verifies (False when there is none)."""
        body, star, tail = self.nmea.removeprefix("$").partition("*")
        if not star or len(tail) < 2:
            return False
        try:
            return nmea_checksum(body.encode("ascii", "replace")) == int(tail[:2], 16)
        except ValueError:
            return False

    def as_json(self) -> dict[str, Any]:
        return {
            "type": "velodyne_position",
            "timestamp_us": self.timestamp_us,
            "pps": PPS_STATUS.get(self.pps_status, f"unknown {self.pps_status}"),
            "nmea": self.nmea,
            "nmea_checksum_ok": self.nmea_checksum_ok,
        }


def decode_position_packet(data: bytes) -> PositionPacket | None:
    """Decode a position packet; None when it is not 512 bytes."""
    if len(data) != POSITION_PACKET_SIZE:
        return None
    nmea = bytes(data[206:334]).split(b"\0", 1)[0].decode("ascii", "replace").strip()
    return PositionPacket(int.from_bytes(data[198:202], "little"), data[202], nmea)


def encode_position_packet(timestamp_us: int, pps_status: int = 2, nmea: str = "") -> bytes:
    """A 512-byte position packet carrying the given time, PPS state and NMEA sentence (for the simulator)."""
    out = bytearray(POSITION_PACKET_SIZE)
    out[198:202] = (int(timestamp_us) % _HOUR_US).to_bytes(4, "little")
    out[202] = pps_status
    text = nmea.encode("ascii")[:127]
    out[206 : 206 + len(text)] = text
    return bytes(out)


# --------------------------------------------------------------------------------------------- encoding


def encode_packets(
    azimuths_centideg: NDArray[np.integer],
    distances_raw: NDArray[np.integer],
    reflectivity: NDArray[np.integer],
    timestamps_us: NDArray[np.integer],
    return_mode: int = STRONGEST,
    product: int = VLP32C,
) -> bytes:
    """Vectorised encoder: (P, 12) azimuths, (P, 12, 32) raw distances and reflectivities, (P,) timestamps ->
    P concatenated 1206-byte data packets."""
    _family(product)
    az = np.asarray(azimuths_centideg, dtype=np.int64)
    if az.ndim != 2 or az.shape[1] != 12:
        raise ConfigError(f"azimuths must be (P, 12), got {az.shape}")
    n = len(az)
    pk = np.zeros(n, dtype=PACKET_DTYPE)
    pk["blocks"]["flag"] = BLOCK_FLAG
    pk["blocks"]["azimuth"] = az % 36000
    pk["blocks"]["channels"]["distance"] = np.asarray(distances_raw).reshape(n, 12, 32)
    pk["blocks"]["channels"]["reflectivity"] = np.asarray(reflectivity).reshape(n, 12, 32)
    pk["timestamp"] = np.asarray(timestamps_us, dtype=np.int64).reshape(n) % _HOUR_US
    pk["return_mode"] = return_mode
    pk["product"] = product
    return pk.tobytes()


def encode_packet(
    azimuths_centideg: NDArray[np.integer],
    distances_raw: NDArray[np.integer],
    reflectivity: NDArray[np.integer],
    timestamp_us: int,
    return_mode: int = STRONGEST,
    product: int = VLP32C,
) -> bytes:
    """One 1206-byte data packet from (12,) azimuths (0.01 deg), (12, 32) raw distances and reflectivities."""
    return encode_packets(
        np.asarray(azimuths_centideg)[None],
        np.asarray(distances_raw)[None],
        np.asarray(reflectivity)[None],
        np.array([timestamp_us]),
        return_mode,
        product,
    )


def beam_directions(
    calib: VelodyneCalibration, azimuth_deg: NDArray[np.floating], azimuth_rate_deg_per_s: float, product: int = VLP32C
) -> NDArray[np.float64]:
    """(B, 32, 3) unit ray directions (sensor frame) of the 32 channels of blocks with the given azimuths.

    Consistent with ``decode_packets``: a range r along channel j of a block encoded with azimuth
    ``azimuth_deg`` (pass the 0.01-deg values you encode) decodes to r * d, up to distance quantisation,
    when the packet's azimuths advance at ``azimuth_rate_deg_per_s``.
    """
    fam = _family(product)
    if calib.num_lasers != fam.lasers:
        raise ConfigError(f"calibration has {calib.num_lasers} lasers; {fam.name} has {fam.lasers}")
    if calib.has_offsets:
        raise ConfigError("beam_directions needs a calibration without offsets or distance corrections")
    laser = np.arange(32) % calib.num_lasers
    th = (
        np.deg2rad(np.asarray(azimuth_deg, dtype=np.float64))[:, None]
        + np.deg2rad(azimuth_rate_deg_per_s * 1e-6 * np.asarray(fam.firing_us))[None, :]
        - calib.rot_correction[laser][None, :]
    )
    w = calib.vert_correction[laser][None, :]
    return np.stack([np.cos(w) * np.cos(th), -np.cos(w) * np.sin(th), np.broadcast_to(np.sin(w), th.shape)], axis=-1)
