"""Oculus framing and decoding on the real liboculus ping, plus encoder round trips and property tests."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.oculus import (
    HEADER,
    MSG_DUMMY,
    MSG_SIMPLE_PING,
    MSG_USER_CONFIG,
    OCULUS_ID,
    PING_V2_FIXED,
    STATUS,
    OculusFire,
    OculusFramer,
    OculusOther,
    OculusParser,
    OculusPing,
    OculusStatus,
    OculusUserConfig,
    build_simple_fire,
    decode_message,
    decode_status,
    encode_simple_ping,
)

REAL = Path(__file__).parent / "data" / "real"
PING = (REAL / "oculus_one_ping_8bit.raw").read_bytes()


def small_ping(
    ping_id: int = 1, dtype=np.uint8, version: int = 2, gain: bool = False, n_r: int = 7, n_b: int = 5
) -> tuple[bytes, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(ping_id)
    image = rng.integers(0, np.iinfo(dtype).max, (n_r, n_b), endpoint=True).astype(dtype)
    bearings = np.deg2rad(np.linspace(-65.0, 65.0, n_b))
    gains = rng.uniform(0.5, 2.0, n_r).astype(np.float32) if gain else None
    msg = encode_simple_ping(image, bearings, 0.01, ping_id=ping_id, version=version, range_m=n_r * 0.01, gain_rows=gains)
    return msg, image, gains


def test_real_ping_header_and_metadata():
    units = OculusFramer().feed(PING)
    assert units == [PING]
    ping = decode_message(PING)
    assert isinstance(ping, OculusPing)
    h = ping.header
    assert (h.msg_id, h.payload_size, h.src_device_id, h.msg_version) == (0x23, 182000, 0x1ED4, 0)
    assert ping.version == 1 and ping.ping_id == 415323
    assert ping.image.shape == (703, 256) and ping.image.dtype == np.uint8 and ping.sample_bytes == 1
    assert ping.range_m == 2.0 and ping.gain_percent == 50.0 and ping.master_mode == 2
    assert ping.fire.flags == 0x19 and ping.gain_raw is None and ping.gain_float32 is None
    assert ping.frequency == pytest.approx(2.0989e6, rel=1e-4)
    assert ping.range_resolution == pytest.approx(2.842e-3, rel=1e-3)
    assert (ping.image_offset, ping.image_size, ping.message_size) == (2048, 179968, 182016)
    assert np.rad2deg(ping.bearings_rad[[0, -1]]) == pytest.approx([-30.0, 30.0])
    assert np.all(np.diff(ping.bearings_rad) > 0)
    # The image is the bytes at imageOffset, row-major by range.
    assert ping.image[1, 2] == PING[2048 + 256 + 2]
    assert ping.ranges_m[-1] == pytest.approx(702 * ping.range_resolution)
    meta = ping.as_json()
    json.dumps(meta, allow_nan=False)
    assert meta["n_beams"] == 256 and meta["n_ranges"] == 703 and meta["heading"] is None


def test_framer_resyncs_over_garbage_and_false_sync():
    junk = b"\x00SO\x01\x02" + b"xSOy" * 3
    stream = junk + PING + b"S" + junk + PING + b"SO"
    f = OculusFramer()
    assert f.feed(stream) == [PING, PING]
    assert f.stats.accepted == 2 and f.stats.rejected >= 2
    assert f.pending == 2  # the trailing "SO" may start a header


def test_absurd_payload_rejected_without_waiting():
    bogus = HEADER.pack(OCULUS_ID, 0x1ED4, 0, MSG_SIMPLE_PING, 2, 0xFFFFFFF0, 0)
    f = OculusFramer(max_payload=1 << 20)
    assert f.feed(bogus + PING[:1000]) == []
    assert f.stats.rejected == 1 and f.pending == 1000
    assert f.feed(PING[1000:]) == [PING]
    # The same applies to a payload just above the configured cap.
    f2 = OculusFramer(max_payload=len(PING) - 17)
    assert f2.feed(PING) == [] and f2.stats.rejected >= 1


def test_unknown_msgid_and_version_rejected():
    for msg_id, ver in ((0x42, 2), (MSG_SIMPLE_PING, 7)):
        bad = HEADER.pack(OCULUS_ID, 1, 0, msg_id, ver, 4, 0) + b"abcd"
        f = OculusFramer()
        assert f.feed(bad) == [] and f.stats.rejected == 1


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.uint32])
@pytest.mark.parametrize("gain", [False, True])
def test_encoder_round_trip(version, dtype, gain):
    msg, image, gains = small_ping(3, dtype, version, gain)
    ping = decode_message(msg)
    assert isinstance(ping, OculusPing)
    assert ping.version == version and ping.image.dtype == dtype
    np.testing.assert_array_equal(ping.image, image)
    np.testing.assert_allclose(np.rad2deg(ping.bearings_rad), np.linspace(-65, 65, 5), atol=0.005)
    assert ping.range_resolution == 0.01 and ping.ping_id == 3
    assert ping.header.payload_size == len(msg) - 16 and ping.message_size == len(msg)
    if gain:
        np.testing.assert_array_equal(ping.gain_float32, gains)
        assert ping.gain_raw.dtype == np.uint32
    else:
        assert ping.gain_raw is None
    assert ping.fire.flags & 0x02 == (0x02 if dtype == np.uint16 else 0)
    if version == 2:
        assert ping.fire.ext_flags == (0x200 if dtype == np.uint32 else 0)
        assert ping.heading == 0.0


def test_v2_metadata_and_512_beams():
    image = np.arange(4 * 512, dtype=np.uint16).reshape(4, 512)
    b = np.deg2rad(np.linspace(-65, 65, 512))
    msg = encode_simple_ping(
        image,
        b,
        0.02,
        ping_id=9,
        range_m=40.0,
        gain_percent=70.0,
        frequency=1.2e6,
        master_mode=2,
        speed_of_sound=1501.5,
        ping_start_time=12.25,
        heading=10.5,
        pitch=-1.0,
        roll=2.0,
        src_device_id=0x1234,
    )
    ping = decode_message(msg)
    assert ping.header.msg_version == 2 and ping.header.src_device_id == 0x1234
    assert (ping.heading, ping.pitch, ping.roll) == (10.5, -1.0, 2.0)
    assert ping.ping_start_time == 12.25 and ping.speed_of_sound_used == 1501.5
    assert ping.frequency == 1.2e6 and ping.range_m == 40.0 and ping.gain_percent == 70.0
    assert ping.fire.flags & 0x40 and ping.n_beams == 512


def test_24bit_samples():
    msg, image, _ = small_ping(4, np.uint32, 2)
    image24 = (image & 0xFFFFFF).astype(np.uint32)
    packed = image24.astype("<u4").view(np.uint8).reshape(image.shape[0], image.shape[1], 4)[:, :, :3]
    img_off = PING_V2_FIXED + 2 * image.shape[1]
    body = bytearray(msg[:img_off]) + packed.tobytes()
    struct.pack_into("<I", body, 10, len(body) - 16)  # payloadSize
    body[161] = 2  # dataSize 24-bit
    struct.pack_into("<II", body, 194, packed.size, len(body))  # imageSize, messageSize
    ping = decode_message(bytes(body))
    assert ping.sample_bytes == 3
    np.testing.assert_array_equal(ping.image, image24)


def test_inconsistent_ping_rejected_and_counted():
    msg = bytearray(small_ping(5)[0])
    struct.pack_into("<H", msg, 172, 6)  # nBeams no longer matches imageSize
    assert decode_message(bytes(msg)) is None
    p = OculusParser()
    assert p.feed(bytes(msg) + small_ping(6)[0]) and p.stats.accepted == 1 and p.stats.rejected == 1
    short = bytearray(PING)
    struct.pack_into("<I", short, 114, 10**9)  # imageSize beyond the message
    assert decode_message(bytes(short)) is None


def test_simple_fire_builder_and_decode():
    v2 = build_simple_fire(25.0, 60.0, 1, 2, data_16bit=True, send_gain=True, beams_512=True, salinity=35.0, ext_flags=0x200)
    v1 = build_simple_fire(5.0, 40.0, 2, 0, version=1)
    assert len(v2) == 89 and len(v1) == 53
    assert struct.unpack_from("<HHHHHI", v2) == (0x4F53, 0, 0, 0x15, 2, 73)
    assert struct.unpack_from("<HHHHHI", v1)[3:] == (0x15, 1, 37)
    f = decode_message(v2)
    assert isinstance(f, OculusFire)
    assert (f.master_mode, f.ping_rate, f.gamma, f.range, f.gain_percent, f.salinity) == (1, 2, 127, 25.0, 60.0, 35.0)
    assert f.flags == 0x01 | 0x02 | 0x04 | 0x08 | 0x40 and f.ext_flags == 0x200 and f.range_in_metres
    f1 = decode_message(v1)
    assert f1.ext_flags is None and f1.range == 5.0 and f1.master_mode == 2


def test_status_user_config_and_other():
    fields = (
        0x1ED4,
        1,
        1032,
        0,
        1,
        2,
        3,
        4,
        5,
        6,
        int.from_bytes(bytes([192, 168, 1, 10]), "little"),
        int.from_bytes(bytes([255, 255, 255, 0]), "little"),
        0,
        0x00,
        0x1B,
        0x2C,
        0x3D,
        0x4E,
        0x5F,
        *[20.0 + k for k in range(8)],
        1.5,
    )
    status = HEADER.pack(OCULUS_ID, 0x1ED4, 0, 0x01, 0, STATUS.size, 0) + STATUS.pack(*fields)
    assert len(status) == 142
    s = decode_status(status)
    assert isinstance(s, OculusStatus)
    assert s.part_number == 1032 and s.ip_addr == "192.168.1.10" and s.ip_mask == "255.255.255.0"
    assert s.mac == "00:1b:2c:3d:4e:5f" and s.temperatures[7] == 27.0 and s.pressure == 1.5
    json.dumps(s.as_json(), allow_nan=False)
    assert decode_status(status[:141]) is None
    uc = HEADER.pack(OCULUS_ID, 1, 0, MSG_USER_CONFIG, 0, 12, 0) + struct.pack("<III", 0x0A01A8C0, 0x00FFFFFF, 1)
    u = decode_message(uc)
    assert isinstance(u, OculusUserConfig) and u.ip_addr == "192.168.1.10" and u.dhcp_enable == 1
    dummy = HEADER.pack(OCULUS_ID, 1, 0, MSG_DUMMY, 0, 0, 0)
    assert OculusFramer().feed(dummy) == [dummy] and isinstance(decode_message(dummy), OculusOther)


def _stream() -> bytes:
    return b"junkSO" + small_ping(1)[0] + b"\xffSO\x00" + small_ping(2, np.uint16, 1, True)[0] + small_ping(3)[0]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.integers(min_value=0, max_value=2000), max_size=12))
def test_any_chunking_gives_identical_messages(cuts):
    stream = _stream()
    ref = OculusFramer().feed(stream)
    assert len(ref) == 3
    f = OculusFramer()
    got: list[bytes] = []
    points = sorted({min(c, len(stream)) for c in cuts})
    for a, b in zip([0, *points], [*points, len(stream)]):
        got += f.feed(stream[a:b])
    assert got == ref
    assert f.stats.accepted == 3


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_never_raise(data):
    p = OculusParser(max_payload=4096)
    p.feed(data)
    p.feed(b"SO" + data)
    decode_message(data)
    decode_status(data)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8))
def test_mutated_pings_never_raise(mutations):
    base = bytearray(small_ping(7, np.uint16, 2, True)[0])
    for pos, val in mutations:
        base[pos % len(base)] = val
    p = OculusParser(max_payload=1 << 16)
    for m in p.feed(bytes(base)):
        if isinstance(m, OculusPing):
            assert m.image.shape == (m.n_ranges, m.n_beams)
    decode_message(bytes(base))


def test_decode_command_writes_pings(tmp_path):
    from drivers.decode_sonar_dvl import decode_oculus, read_chunks

    raw = tmp_path / "two.raw"
    raw.write_bytes(PING + b"junk" + PING)
    lines = list(decode_oculus(read_chunks(raw, 50000), tmp_path / "out"))
    assert [x["ping_id"] for x in lines[:-1]] == [415323, 415323]
    assert lines[-1]["summary"]["decoded"] == 2 and lines[-1]["summary"]["pings"] == 2
    img = np.load(tmp_path / "out" / "ping_0001.npy")
    assert img.shape == (703, 256) and img.dtype == np.uint8
    json.dumps(lines, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2099), st.integers(0, 255)), min_size=1, max_size=6))
def test_mutated_real_ping_headers_never_raise(mutations):
    base = bytearray(PING[:2100])
    for pos, val in mutations:
        base[pos] = val
    data = bytes(base) + PING[2100:]
    p = OculusParser()
    msgs = p.feed(data)
    assert p.stats.accepted == len(msgs) <= 1
    for m in msgs:
        if isinstance(m, OculusPing):
            assert m.image_offset + m.image_size <= len(data)


def test_false_ping_header_in_garbage_does_not_stall():
    # A plausible header (known id, version, payload under the cap) whose fixed part is garbage must not make
    # the framer wait for a megabyte and swallow the real ping behind it.
    false = HEADER.pack(OCULUS_ID, 1, 0, MSG_SIMPLE_PING, 2, 1_000_000, 0) + bytes(250)
    f = OculusFramer()
    assert f.feed(false + PING) == [PING] and f.stats.rejected == 1
    # Split before the fixed part is complete: the same result.
    f = OculusFramer()
    assert f.feed(false[:100]) == [] and f.feed(false[100:] + PING) == [PING]
