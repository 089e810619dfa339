"""Velodyne decoding against the real captures and nebula's reference decode; encoder round trips; properties."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from drivers.config import VelodyneConfig
from drivers.pcap import read_udp
from drivers.velodyne import (
    DUAL,
    HDL32E,
    LAST,
    PACKET_DTYPE,
    PACKET_SIZE,
    STRONGEST,
    VLP16,
    VLP32C,
    RevolutionAssembler,
    beam_directions,
    decode_packets,
    decode_position_packet,
    default_calibration,
    encode_packet,
    encode_packets,
    encode_position_packet,
    firing_offsets_s,
    load_calibration,
)
from protocol.errors import ConfigError

REAL = Path(__file__).parent / "data" / "real"
NEBULA_CROP = VelodyneConfig(min_range_m=0.4, max_range_m=50.0, scan_phase_deg=180.0, azimuth_window_deg=(270.0, 90.0))


def read_pcd(path: Path) -> np.ndarray:
    """x y z of a binary PCD with float32 x y z fields."""
    data = path.read_bytes()
    end = data.index(b"DATA binary\n") + len(b"DATA binary\n")
    header = data[:end].decode()
    assert "FIELDS x y z" in header and "SIZE 4 4 4" in header
    n = int(next(line.split()[1] for line in header.splitlines() if line.startswith("POINTS")))
    return np.frombuffer(data[end:], dtype=np.float32, count=3 * n).reshape(n, 3)


@functools.cache
def _vlp32() -> tuple[list[bytes], list[int]]:
    rec = [(t, p) for t, port, p in read_udp(REAL / "vlp32c_nebula_5scans.pcap") if port == 2368]
    return [p for _, p in rec], [t for t, _ in rec]


@functools.cache
def _nebula_calib():
    return load_calibration(REAL / "vlp32c_calibration_nebula.yaml")


@pytest.fixture
def vlp32() -> tuple[list[bytes], list[int]]:
    return _vlp32()


@pytest.fixture
def nebula_calib():
    return _nebula_calib()


def test_five_revolutions_match_the_nebula_reference(vlp32, nebula_calib) -> None:
    packets, times = vlp32
    asm = RevolutionAssembler(NEBULA_CROP, nebula_calib)
    scans = asm.feed_many(packets, times)
    assert len(scans) == 5 and asm.stats.accepted == 379 and asm.stats.rejected == 0
    ref = read_pcd(REAL / "vlp32c_nebula_reference.pcd")
    assert len(ref) == 26216
    ours = scans[0].xyz
    assert abs(len(ours) - len(ref)) < 0.01 * len(ref)
    to_ref = cKDTree(ref).query(ours)[0]
    from_ref = cKDTree(ours).query(ref)[0]
    assert np.median(to_ref) <= 0.01 and np.median(from_ref) <= 0.01
    for s in scans:
        r = np.linalg.norm(s.xyz, axis=1)
        assert r.min() >= 0.4 - 1e-3 and r.max() <= 50.0 + 1e-3
        assert set(np.unique(s.points[:, 4])) == set(range(32))
        assert 0.0 <= s.times.min() and s.times.max() < 0.11  # one revolution at 10 Hz
        assert s.product == VLP32C and s.return_mode == STRONGEST
    assert all(b.stamp_ns > a.stamp_ns for a, b in zip(scans, scans[1:]))


def test_compiled_decode_equals_the_numpy_formula_bit_for_bit(vlp32) -> None:
    """The decoder's compiled loop against the driver formula written out in numpy (no-offset calibration)."""
    calib = default_calibration(VLP32C)
    buf = b"".join(vlp32[0][:100])
    dec = decode_packets(buf, calib)
    raw = np.frombuffer(buf, dtype=PACKET_DTYPE)
    az = raw["blocks"]["azimuth"]
    steps = (az[:, 2:].astype(np.int64) - az[:, :-2]) % 36000
    block_us = 55.296 * np.arange(12)  # VLP-32C manual: a 55.296 us sequence per block, lasers fired in pairs
    firing_us = 2.304 * (np.arange(32) // 2)
    rate = np.median(steps, axis=1) * 0.01 / (block_us[2] - block_us[0])
    a = np.deg2rad(az * 0.01)
    b = np.deg2rad(rate[:, None] * firing_us[None, :]) - calib.rot_correction[None, :]
    ca, sa = np.cos(a).astype(np.float32)[:, :, None], np.sin(a).astype(np.float32)[:, :, None]
    cb, sb = np.cos(b).astype(np.float32)[:, None, :], np.sin(b).astype(np.float32)[:, None, :]
    cos_th, sin_th = ca * cb - sa * sb, sa * cb + ca * sb
    dist = raw["blocks"]["channels"]["distance"].astype(np.float32) * np.float32(calib.distance_resolution)
    dxy = dist * np.cos(calib.vert_correction).astype(np.float32)
    expect = np.stack(
        [
            dxy * cos_th,
            -(dxy * sin_th),
            dist * np.sin(calib.vert_correction).astype(np.float32),
            raw["blocks"]["channels"]["reflectivity"].astype(np.float32),
            np.broadcast_to(calib.ring.astype(np.float32), dist.shape),
            np.broadcast_to(((block_us[:, None] + firing_us[None, :]) * 1e-6).astype(np.float32), dist.shape),
        ],
        axis=-1,
    )
    assert dec.points.shape == expect.shape == (100, 12, 32, 6)
    assert np.array_equal(dec.points.view(np.uint32), expect.view(np.uint32))
    assert np.array_equal(dec.distance.view(np.uint32), dist.view(np.uint32))


def test_ros_convention_forward_is_x(vlp32, nebula_calib) -> None:
    """Blocks at Velodyne azimuth ~0 (forward) land on +x; at ~270 deg (left) on +y."""
    dec = decode_packets(b"".join(vlp32[0]), nebula_calib)
    az = dec.azimuth_cdeg
    hit = dec.distance > 1.0
    fwd = hit & ((az < 500) | (az > 35500))[:, :, None]
    left = hit & ((az > 26500) & (az < 27500))[:, :, None]
    assert np.median(dec.points[fwd][:, 0]) > 0 and np.median(np.abs(dec.points[fwd][:, 1] / dec.points[fwd][:, 0])) < 0.2
    assert np.median(dec.points[left][:, 1]) > 0


def test_vlp16_capture_is_detected_by_product_byte() -> None:
    packets = [p for _, port, p in read_udp(REAL / "vlp16_example.pcap") if port == 2368]
    assert len(packets) == 84 and {p[1205] for p in packets} == {VLP16}
    asm = RevolutionAssembler()  # no calibration: the bundled one of the product byte
    scans = asm.feed_many(packets, list(range(len(packets)))) + asm.flush()
    assert asm.calibration is not None and asm.calibration.num_lasers == 16
    assert asm.stats.accepted == 84
    rings = np.unique(np.concatenate([s.points[:, 4] for s in scans]))
    assert set(rings) == set(range(16))


def test_family_comes_from_the_product_byte_not_the_calibration_name(vlp32, nebula_calib) -> None:
    pk = bytearray(vlp32[0][10])
    as_vlp32 = decode_packets(bytes(pk), nebula_calib)
    pk[1205] = HDL32E
    as_hdl = decode_packets(bytes(pk), nebula_calib)
    np.testing.assert_allclose(as_vlp32.points[0, :, :, 5], firing_offsets_s(VLP32C), atol=1e-9)
    np.testing.assert_allclose(as_hdl.points[0, :, :, 5], firing_offsets_s(HDL32E), atol=1e-9)
    pk[1205] = VLP16  # a 16-laser product cannot use a 32-laser calibration
    assert not decode_packets(bytes(pk), nebula_calib).accepted.any()
    pk[1205] = 0x99
    assert not decode_packets(bytes(pk), nebula_calib).accepted.any()


def test_firing_offsets() -> None:
    single, dual = firing_offsets_s(VLP32C, STRONGEST), firing_offsets_s(VLP32C, DUAL)
    assert single[3, 5] == pytest.approx((55.296 * 3 + 2.304 * 2) * 1e-6)
    assert dual[3, 5] == pytest.approx((55.296 * 1 + 2.304 * 2) * 1e-6)
    assert firing_offsets_s(VLP16)[1, 17] == pytest.approx((110.592 + 55.296 + 2.304) * 1e-6)
    assert firing_offsets_s(HDL32E)[2, 7] == pytest.approx((46.08 * 2 + 1.152 * 7) * 1e-6)
    with pytest.raises(ConfigError):
        firing_offsets_s(0x99)


def test_encoder_is_byte_exact_on_real_packets(vlp32) -> None:
    for pk in vlp32[0][:20]:
        f = np.frombuffer(pk, PACKET_DTYPE)[0]
        again = encode_packet(
            f["blocks"]["azimuth"],
            f["blocks"]["channels"]["distance"],
            f["blocks"]["channels"]["reflectivity"],
            int(f["timestamp"]),
            int(f["return_mode"]),
            int(f["product"]),
        )
        assert again == pk


@pytest.mark.parametrize("product,mode", [(VLP32C, STRONGEST), (VLP32C, DUAL), (VLP16, LAST), (HDL32E, STRONGEST)])
def test_encode_decode_round_trip_through_beam_directions(product: int, mode: int) -> None:
    rng = np.random.default_rng(product + mode)
    calib = default_calibration(product)
    rate = 3600.0  # deg/s, 600 rpm
    offsets = firing_offsets_s(product, mode)
    n = 40
    t_pkt = np.arange(n) * offsets[-1, 0] * (12 / 11 if mode != DUAL else 12 / 10) + 0.123
    az = np.rint(rate * (t_pkt[:, None] + offsets[None, :, 0]) * 100) % 36000
    ranges = rng.uniform(1.0, 80.0, (n, 12, 32))
    raw = np.rint(ranges / calib.distance_resolution).astype(np.uint16)
    refl = rng.integers(0, 256, (n, 12, 32), dtype=np.uint8)
    buf = encode_packets(az.astype(int), raw, refl, np.rint(t_pkt * 1e6).astype(int), mode, product)
    assert len(buf) == n * PACKET_SIZE
    dec = decode_packets(buf, calib)
    assert dec.accepted.all()
    expect = (
        raw[..., None]
        * calib.distance_resolution
        * beam_directions(calib, az.reshape(-1) / 100, rate, product).reshape(n, 12, 32, 3)
    )
    np.testing.assert_allclose(dec.points[..., :3], expect, atol=3e-3)
    np.testing.assert_array_equal(dec.points[..., 3], refl)
    np.testing.assert_allclose(np.linalg.norm(beam_directions(calib, az[0] / 100, rate, product), axis=-1), 1.0)


def _dual_packets(n: int = 30) -> tuple[list[bytes], np.ndarray]:
    rng = np.random.default_rng(3)
    az = (np.repeat(np.arange(n * 6).reshape(n, 6) * 20, 2, axis=1)) % 36000
    raw = rng.integers(100, 20000, (n, 12, 32)).astype(np.uint16)
    raw[:, 1::2, :16] = raw[:, 0::2, :16]  # half the channels: strongest == last
    buf = encode_packets(az, raw, np.full((n, 12, 32), 9), np.arange(n) * 1327, DUAL, VLP32C)
    return [buf[i * PACKET_SIZE : (i + 1) * PACKET_SIZE] for i in range(n)], raw


@pytest.mark.parametrize("returns,expect", [("strongest", 30 * 6 * 32), ("last", 30 * 6 * 32), ("all", 30 * 6 * 48)])
def test_dual_return_selection(returns: str, expect: int) -> None:
    packets, _ = _dual_packets()
    asm = RevolutionAssembler(VelodyneConfig(returns=returns, min_range_m=0.0), default_calibration())
    scans = asm.feed_many(packets, list(range(len(packets)))) + asm.flush()
    assert sum(len(s.points) for s in scans) == expect


def test_bad_packets_are_counted_and_skipped(vlp32) -> None:
    packets, times = vlp32
    bad_flag = bytearray(packets[5])
    bad_flag[300] = 0x00
    bad_az = bytearray(packets[6])
    bad_az[202:204] = (40000).to_bytes(2, "little")
    stream = [packets[4], b"\x00" * 100, bytes(bad_flag), bytes(bad_az), packets[7] + b"x", packets[8]]
    asm = RevolutionAssembler(calibration=default_calibration())
    asm.feed_many(stream, list(range(len(stream))))
    assert asm.stats.accepted == 2 and asm.stats.rejected == 4


def test_position_packet_round_trip() -> None:
    nmea = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A"
    pkt = encode_position_packet(1_234_567, 2, nmea)
    pos = decode_position_packet(pkt)
    assert pos is not None and pos.timestamp_us == 1_234_567 and pos.pps_status == 2 and pos.nmea == nmea
    assert pos.nmea_checksum_ok and pos.as_json()["pps"] == "locked"
    assert decode_position_packet(pkt[:-1]) is None


def test_calibrations_load() -> None:
    ros = load_calibration(REAL / "vlp32c_calibration_ros_velodyne.yaml")
    neb = load_calibration(REAL / "vlp32c_calibration_nebula.yaml")
    bundled = default_calibration()
    assert ros.num_lasers == neb.num_lasers == 32 and ros.distance_resolution == 0.004
    np.testing.assert_allclose(bundled.vert_correction, ros.vert_correction)
    np.testing.assert_allclose(ros.vert_correction, neb.vert_correction, atol=1e-6)
    assert np.rad2deg(ros.vert_correction[0]) == pytest.approx(-25.0, abs=1e-4) and ros.ring[0] == 0
    assert neb.two_point_correction and not ros.two_point_correction and not neb.has_offsets


def test_bad_calibration_raises_config_error(tmp_path: Path) -> None:
    for text in ("lasers: []", "foo: 1", "lasers:\n  - {laser_id: 0, rot_correction: 0}\n", ":\n- ["):
        p = tmp_path / "c.yaml"
        p.write_text(text)
        with pytest.raises(ConfigError):
            load_calibration(p)


def test_offsets_follow_the_ros_formula() -> None:
    base = default_calibration()
    n = base.num_lasers
    cal = dataclasses.replace(
        base, vert_offset_correction=np.full(n, 0.02), horiz_offset_correction=np.full(n, -0.03), dist_correction=np.full(n, 0.05)
    )
    az = np.full(12, 4500)
    raw = np.full((12, 32), 2500, np.uint16)
    dec = decode_packets(encode_packet(az, raw, np.zeros((12, 32)), 0), cal)
    d = 2500 * 0.004 + 0.05
    w, th = cal.vert_correction[0], np.deg2rad(45.0) - cal.rot_correction[0]  # block 0, channel 0: no firing delay
    xy = d * np.cos(w) - 0.02 * np.sin(w)
    x_vel, y_vel = xy * np.sin(th) + 0.03 * np.cos(th), xy * np.cos(th) - 0.03 * np.sin(th)
    np.testing.assert_allclose(dec.points[0, 0, 0, :3], [y_vel, -x_vel, d * np.sin(w) + 0.02 * np.cos(w)], atol=1e-5)
    with pytest.raises(ConfigError):
        beam_directions(cal, np.zeros(1), 3600.0)


def _scans_equal(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.stamp_ns, x.sensor_time_us, x.blocks) == (y.stamp_ns, y.sensor_time_us, y.blocks)
        np.testing.assert_array_equal(x.points, y.points)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(1, 60), min_size=1, max_size=30))
def test_any_chunking_yields_identical_scans(sizes: list[int]) -> None:
    nebula_calib = _nebula_calib()
    packets, times = _vlp32()[0][:200], _vlp32()[1][:200]
    whole = RevolutionAssembler(NEBULA_CROP, nebula_calib)
    expect = whole.feed_many(packets, times) + whole.flush()
    asm = RevolutionAssembler(NEBULA_CROP, nebula_calib)
    got, i, k = [], 0, 0
    while i < len(packets):
        n = sizes[k % len(sizes)]
        got += asm.feed(packets[i], times[i]) if n == 1 else asm.feed_many(packets[i : i + n], times[i : i + n])
        i, k = i + n, k + 1
    _scans_equal(expect, got + asm.flush())


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=1300), max_size=8), st.data())
def test_random_and_mutated_bytes_never_raise(junk: list[bytes], data: st.DataObject) -> None:
    packets = list(_vlp32()[0][:4])
    for _ in range(data.draw(st.integers(0, 6))):
        i = data.draw(st.integers(0, len(packets) - 1))
        pos = data.draw(st.integers(0, PACKET_SIZE - 1))
        b = bytearray(packets[i])
        b[pos] = data.draw(st.integers(0, 255))
        packets[i] = bytes(b)
    stream = packets + junk + [bytes(data.draw(st.binary(min_size=PACKET_SIZE, max_size=PACKET_SIZE)))]
    asm = RevolutionAssembler(calibration=default_calibration())
    scans = asm.feed_many(stream, list(range(len(stream)))) + asm.flush()
    assert asm.stats.accepted + asm.stats.rejected == len(stream)
    for s in scans:
        assert s.points.dtype == np.float32 and s.points.shape[1] == 6
