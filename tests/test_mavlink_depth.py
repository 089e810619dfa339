"""Bar02 via MAVLink: framer, the real ArduSub tlog, depth, the generated vector."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from drivers.mavlink_depth import (
    DepthConfig,
    DepthParser,
    DepthReading,
    MavlinkFramer,
    TlogReader,
    decode_frame,
    depth_from_frame,
    depth_from_scaled_pressure,
    encode_scaled_pressure2,
    message_json,
    tlog_depth_readings,
)
from protocol.errors import DecodeError, WaterlineError

TLOG = Path(__file__).parent / "data" / "real" / "ardusub_small.tlog"
VECTOR = bytes.fromhex("fd0e000007010189000040e2010000288b440000c8423a0771a1")
VECTOR_EXT = bytes.fromhex("fd10000007010189000040e2010000288b440000c8423a073a07c2a4")


@pytest.fixture(scope="module")
def tlog_records() -> list:
    return list(TlogReader(TLOG))


@pytest.fixture(scope="module")
def wire(tlog_records: list) -> bytes:
    """The first 3000 frames of the log as one raw byte stream (no timestamps)."""
    return b"".join(r.frame for r in tlog_records[:3000])


def test_encoder_matches_generated_vectors() -> None:
    assert encode_scaled_pressure2(123456, 1113.25, 100.0, 1850, seq=7) == VECTOR
    assert encode_scaled_pressure2(123456, 1113.25, 100.0, 1850, seq=7, temperature_press_diff_cdeg=1850) == VECTOR_EXT
    reading = depth_from_frame(VECTOR)
    assert reading == DepthReading(123456, 1113.25, 18.5, pytest.approx(10000 / (1025 * 9.80665)))
    assert reading.as_json()["depth_m"] == pytest.approx(0.99484, abs=1e-5)


def test_depth_formula() -> None:
    sea = DepthConfig()
    assert depth_from_scaled_pressure(1013.25, sea) == 0.0
    assert depth_from_scaled_pressure(2013.25, sea) == pytest.approx(1e5 / (1025 * 9.80665))
    fresh = depth_from_scaled_pressure(1100.0, DepthConfig(fluid_density=997.0, surface_pressure_hpa=1000.0, g=9.81))
    assert fresh == pytest.approx(1e4 / (997 * 9.81))
    cfg = DepthConfig(fluid_density=997.0, surface_pressure_hpa=1013.25)
    assert depth_from_frame(VECTOR, cfg).depth_m == pytest.approx(1e4 / (997 * 9.80665))


def test_scaled_pressure3_is_never_depth() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    sp3 = bytes(mavlink2.MAVLink_scaled_pressure3_message(5, 0.0, 0.0, 1234, 0).pack(mav))
    sp1 = bytes(mavlink2.MAVLink_scaled_pressure_message(5, 1013.0, 0.0, 2000, 0).pack(mav))
    assert decode_frame(sp3).get_type() == "SCALED_PRESSURE3"
    assert depth_from_frame(sp3) is None and depth_from_frame(sp1) is None
    assert depth_from_frame(sp1, DepthConfig(message="SCALED_PRESSURE")).pressure_hpa == 1013.0
    with pytest.raises(ValidationError):
        DepthConfig(message="SCALED_PRESSURE3")
    with pytest.raises(ValidationError):
        DepthConfig(fluid_density=0)


def test_real_tlog_635_depth_readings(tlog_records: list) -> None:
    reader = TlogReader(TLOG)
    readings = list(tlog_depth_readings(TLOG))
    records = list(reader)
    assert len(readings) == 635
    assert reader.stats.rejected == 4  # the 4 BAD_DATA (frames of message versions the dialect disagrees on)
    assert reader.stats.accepted == 35_916 - 4 == len(records)
    for t_us, r in readings:
        assert 0.0 <= r.temperature_c <= 40.0 and -0.5 < r.depth_m < 20.0
        assert 1.683e15 < t_us < 1.684e15
    times = [r.time_boot_ms for _, r in readings]
    assert times == sorted(times)
    assert (readings[-1][0] - readings[0][0]) / 1e6 == pytest.approx(263, abs=2)


def test_tlog_reader_matches_pymavlink(tlog_records: list) -> None:
    conn = mavutil.mavlink_connection(str(TLOG))
    ref, bad = [], 0
    while (msg := conn.recv_msg()) is not None:
        if msg.get_type() == "BAD_DATA":
            bad += 1
        else:
            ref.append((round(msg._timestamp * 1e6), bytes(msg.get_msgbuf())))  # noqa: SLF001
    conn.close()
    assert bad == 4
    assert ref == [(r.timestamp_us, r.frame) for r in tlog_records]


def test_tlog_reader_resyncs(tmp_path: Path, tlog_records: list) -> None:
    good = b"".join(r.timestamp_us.to_bytes(8, "big") + r.frame for r in tlog_records[:50])
    more = b"".join(r.timestamp_us.to_bytes(8, "big") + r.frame for r in tlog_records[50:100])
    path = tmp_path / "damaged.tlog"
    path.write_bytes(good + b"\x00\xfd\x07garbage bytes \xfe\x03xx" + more + b"\x01\x02")
    reader = TlogReader(path)
    assert [r.frame for r in reader] == [r.frame for r in tlog_records[:100]]
    assert reader.stats.rejected >= 1
    (tmp_path / "empty.tlog").write_bytes(b"")
    assert list(TlogReader(tmp_path / "empty.tlog")) == []
    with pytest.raises(WaterlineError):
        TlogReader(tmp_path / "missing.tlog")


def test_framer_on_raw_stream(wire: bytes, tlog_records: list) -> None:
    framer = MavlinkFramer()
    frames = framer.feed(b"\x00garbage\xfe" + wire + b"\xfd\x01")
    assert frames == [r.frame for r in tlog_records[:3000]]
    assert framer.stats.accepted == 3000
    parser = DepthParser()
    readings = parser.feed(wire)
    assert len(readings) == parser.stats.accepted > 0
    assert parser.other_messages == 3000 - len(readings)
    assert message_json(frames[0])["mavpackettype"] == decode_frame(frames[0]).get_type()


def test_framer_v1_signed_and_bad_frames() -> None:
    v1 = bytes(mavlink1.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink1.MAVLink(None, 255, 0)))
    assert v1[0] == 0xFE and len(v1) == 8 + 9
    signer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id = 0
    signer.signing.timestamp = 1
    signer.signing.sign_outgoing = True
    signed = bytes(mavlink2.MAVLink_scaled_pressure2_message(1, 1020.0, 0.0, 1500, 0).pack(signer))
    assert signed[2] == 0x01 and len(signed) == 12 + signed[1] + 13
    corrupt = bytearray(VECTOR)
    corrupt[12] ^= 0x40
    unknown = bytearray(VECTOR)
    unknown[7:10] = b"\xff\xff\x00"  # message id 65535: unknown, cannot be validated
    framer = MavlinkFramer()
    frames = framer.feed(v1 + bytes(corrupt) + signed + bytes(unknown) + VECTOR)
    assert frames == [v1, signed, VECTOR]
    assert framer.stats.rejected == 2
    assert depth_from_frame(signed).pressure_hpa == 1020.0
    for bad in (bytes(corrupt), VECTOR[:-1], b"", b"\xfd"):
        with pytest.raises(DecodeError):
            decode_frame(bad)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 200_000), max_size=30))
def test_any_chunking_yields_identical_frames(wire: bytes, cuts: list[int]) -> None:
    data = wire[:40_000]
    bounds = [0, *sorted(c % len(data) for c in cuts), len(data)]
    whole = MavlinkFramer().feed(data)
    framer = MavlinkFramer()
    assert [f for a, b in zip(bounds, bounds[1:]) for f in framer.feed(data[a:b])] == whole


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=3000))
def test_random_bytes_never_raise(data: bytes) -> None:
    parser = DepthParser()
    parser.feed(data)
    parser.feed(b"\xfd" + data)
    assert parser.stats.accepted >= 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 9_999), st.integers(0, 255)), min_size=1, max_size=20))
def test_mutated_stream_never_raises(wire: bytes, muts: list[tuple[int, int]]) -> None:
    data = bytearray(wire[:10_000])
    for i, b in muts:
        data[i] = b
    framer = MavlinkFramer()
    frames = framer.feed(bytes(data))
    for f in frames:
        decode_frame(f)  # everything emitted validates


def test_retired_listen_key_is_ignored_with_a_warning() -> None:
    with pytest.warns(DeprecationWarning, match="live.robots"):
        cfg = DepthConfig.model_validate({"listen": "udpin:0.0.0.0:14550", "fluid_density": 997.0})
    assert cfg == DepthConfig(fluid_density=997.0)
