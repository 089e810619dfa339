"""VectorNav VN-100 driver: the real capture, the manual's vectors, the frame convention, the serial link."""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.vectornav import (
    FIELD_NAMES,
    VectorNavFramer,
    VectorNavParser,
    VectorNavSerial,
    VnAscii,
    VnBinary,
    attitude_from,
    build_ascii_output_rate,
    build_ascii_output_type,
    build_binary_output,
    build_read_register,
    build_sentence,
    build_write_register,
    crc16,
    decode_ascii,
    decode_binary,
    encode_binary,
    ned_frd_to_enu_flu,
    rotation_ned_frd_to_enu_flu,
)
from protocol.errors import DecodeError, WaterlineError
from protocol.geometry import rotation_rpy

REAL = Path(__file__).parent / "data" / "real" / "vn100_binary_F00294.bin"
MANUAL_EXAMPLE = bytes.fromhex("FA01080093502E42833EF13F48B504BB9288")
ASCII_VECTORS = [
    b"$VNRRG,27,+006.380,+000.023,-001.953,+1.0640,-0.2531,+3.0614,+00.005,+00.344,-09.758,-0.001222,-0.000450,-0.001218*4F",
    b"$VNRRG,15,-0.017057,-0.000767,+0.056534,+0.998255,+1.0670,-0.2568,+3.0696,-00.019,+00.320,-09.802,"
    b"-0.002801,-0.001186,-0.001582*65",
    b"$VNYMR,+100.949,-007.330,+000.715,-00.0049,-00.2449,+00.5397,-01.258,-00.100,-09.701,-00.000018,+00.001122,-00.000551*69",
    b"$VNYPR,+010.071,+000.278,-002.026*60",
    b"$VNRRG,07,40*5C",
]


@pytest.fixture(scope="module")
def real_bytes() -> bytes:
    return REAL.read_bytes()


@pytest.fixture(scope="module")
def real_units(real_bytes: bytes) -> list[bytes]:
    return VectorNavFramer().feed(real_bytes)


def manual_crc(data: bytes) -> int:
    crc = 0
    for b in data:
        crc = ((crc >> 8) | (crc << 8)) & 0xFFFF
        crc ^= b
        crc ^= (crc & 0xFF) >> 4
        crc ^= (crc << 12) & 0xFFFF
        crc ^= ((crc & 0xFF) << 5) & 0xFFFF
    return crc


@given(st.binary(max_size=200))
def test_crc16_is_the_manuals_algorithm(data: bytes) -> None:
    assert crc16(data) == manual_crc(data)


# ------------------------------------------------------------------ real capture


def test_real_capture_99_of_99(real_bytes: bytes, real_units: list[bytes]) -> None:
    framer = VectorNavFramer()
    units = framer.feed(real_bytes)
    assert len(units) == 99
    assert framer.stats.accepted == 99 and framer.stats.rejected == 0
    assert all(u[:6] == bytes.fromhex("FA143E003A00") and len(u) == 124 for u in units)
    assert all(crc16(u[1:]) == 0 for u in units)
    # every byte is either in a packet or counted as skipped logger text
    assert framer.stats.skipped_bytes == len(real_bytes) - 99 * 124


def test_real_first_packet_values(real_units: list[bytes]) -> None:
    rec = decode_binary(real_units[0])
    f = rec.fields
    assert rec.groups == 0x14 and rec.group_fields == (0x003E, 0x003A)
    assert set(f) == {
        "imu.uncomp_mag", "imu.uncomp_accel", "imu.uncomp_gyro", "imu.temp", "imu.pres",
        "attitude.ypr", "attitude.dcm", "attitude.mag_ned", "attitude.accel_ned",
    }  # fmt: skip
    assert f["imu.temp"] == pytest.approx(19.456, abs=5e-4)
    assert f["imu.pres"] == pytest.approx(102.088, abs=5e-4)
    np.testing.assert_allclose(f["attitude.ypr"], [135.93, -7.08, 14.23], atol=5e-3)
    assert f["attitude.accel_ned"][2] == pytest.approx(-9.756, abs=5e-4)
    # the DCM (row-major) is the body-FRD-to-NED rotation Rz(yaw) Ry(pitch) Rx(roll) of the same packet
    y, p, r = np.radians(f["attitude.ypr"])
    np.testing.assert_allclose(f["attitude.dcm"], rotation_rpy(r, p, y), atol=1e-6)
    # gravity in NED points down (+z): the body-frame specific force rotated to NED is about -g
    assert np.linalg.norm(f["attitude.accel_ned"]) == pytest.approx(9.756, abs=0.01)


def test_real_packets_reencode_exactly(real_units: list[bytes]) -> None:
    for u in real_units:
        assert encode_binary(decode_binary(u).fields) == u


def test_parser_yields_records_and_json(real_bytes: bytes) -> None:
    parser = VectorNavParser()
    recs = parser.feed(real_bytes)
    assert len(recs) == 99 and all(isinstance(r, VnBinary) for r in recs)
    assert parser.stats.accepted == 99 and parser.stats.rejected == 0
    js = recs[0].as_json()
    assert js["type"] == "vn_binary" and len(js["fields"]["attitude.dcm"]) == 3


def test_manual_example_1() -> None:
    assert crc16(MANUAL_EXAMPLE[1:]) == 0
    rec = decode_binary(MANUAL_EXAMPLE)
    assert list(rec.fields) == ["common.ypr"]
    np.testing.assert_allclose(rec.fields["common.ypr"], [43.578686, 1.8847202, -2.0249654e-3], rtol=1e-6)
    assert encode_binary(rec.fields) == MANUAL_EXAMPLE


def test_decode_binary_rejects() -> None:
    bad = bytearray(MANUAL_EXAMPLE)
    bad[5] ^= 1
    for b in (bytes(bad), MANUAL_EXAMPLE[:-1], b"\xfa\x02\x01\x00" + bytes(14), b"$VN", b""):
        with pytest.raises(DecodeError):
            decode_binary(b)
    # the Common group's field word must not announce unknown bits (bit 15)
    with pytest.raises(DecodeError):
        decode_binary(b"\xfa\x01\x00\x80" + bytes(4))


# ------------------------------------------------------------------ framer behaviour


def test_framer_resyncs_and_counts() -> None:
    corrupt = bytearray(MANUAL_EXAMPLE)
    corrupt[9] ^= 0xFF
    stream = (
        b"M,4169\r\n\xfa\xfa\x02" + MANUAL_EXAMPLE + b"$GPRMC,1*00\r\n" + bytes(corrupt)
        + ASCII_VECTORS[3] + b"\r\n" + b"$VNYPR,+010.071,+000.278,-002.026*61\r\n" + MANUAL_EXAMPLE
    )  # fmt: skip
    framer = VectorNavFramer()
    units = framer.feed(stream)
    assert units == [MANUAL_EXAMPLE, ASCII_VECTORS[3] + b"\r\n", MANUAL_EXAMPLE]
    assert framer.stats.accepted == 3
    assert framer.stats.rejected == 2  # the corrupt packet and the bad-checksum sentence
    assert framer.stats.skipped_bytes == len(stream) - sum(map(len, units))


def test_framer_waits_for_partial_units() -> None:
    framer = VectorNavFramer()
    assert framer.feed(MANUAL_EXAMPLE[:7]) == []
    assert framer.feed(MANUAL_EXAMPLE[7:] + b"$VNYPR,+010.071,+000.2") == [MANUAL_EXAMPLE]
    assert framer.feed(b"78,-002.026*60\r") == []
    assert framer.feed(b"\n") == [ASCII_VECTORS[3] + b"\r\n"]
    assert framer.stats.skipped_bytes == 0


def test_framer_bounds_an_unterminated_sentence() -> None:
    framer = VectorNavFramer()
    framer.feed(b"$VNYMR," + b"1" * 1000)
    assert framer.stats.rejected == 1
    assert len(framer._buf) < 300  # noqa: SLF001 - the bound is the point of the test


# ------------------------------------------------------------------ ASCII


def test_ascii_vectors() -> None:
    recs = [decode_ascii(v + b"\r\n") for v in ASCII_VECTORS]
    assert recs[0].register == 27 and recs[0].ypr_deg == (6.38, 0.023, -1.953)
    assert recs[0].mag == (1.064, -0.2531, 3.0614) and recs[0].gyro == (-0.001222, -0.00045, -0.001218)
    assert recs[1].register == 15 and recs[1].quaternion == (-0.017057, -0.000767, 0.056534, 0.998255)
    assert recs[1].accel == (-0.019, 0.32, -9.802)
    assert recs[2].header == "VNYMR" and recs[2].ypr_deg == (100.949, -7.33, 0.715)
    assert recs[2].accel == (-1.258, -0.1, -9.701)
    assert recs[3].ypr_deg == (10.071, 0.278, -2.026) and recs[3].gyro is None
    assert recs[4].register == 7 and recs[4].fields == ("40",) and recs[4].ypr_deg is None
    framer = VectorNavFramer()
    assert len(framer.feed(b"".join(v + b"\r\n" for v in ASCII_VECTORS))) == 5


def test_ascii_checksum_forms() -> None:
    body = "VNYPR,+010.071,+000.278,-002.026"
    assert build_sentence(body) == ASCII_VECTORS[3] + b"\r\n"
    for form in ("crc", "bypass"):
        rec = decode_ascii(build_sentence(body, checksum=form))
        assert rec.ypr_deg == (10.071, 0.278, -2.026)
    assert build_sentence(body, checksum="crc").endswith(f"*{crc16(body.encode()):04X}\r\n".encode())
    # the circulating "$VNQMR...*65" is the register-15 line with its header changed: its checksum fails
    fake = b"$VNQMR," + ASCII_VECTORS[1][len(b"$VNRRG,15,") :]
    with pytest.raises(DecodeError):
        decode_ascii(fake)
    assert decode_ascii(build_sentence(fake[1 : fake.index(b"*")].decode())).quaternion[3] == 0.998255
    with pytest.raises(DecodeError):
        decode_ascii(build_sentence("VNYMR,1,2,3"))


# ------------------------------------------------------------------ attitude convention


@given(
    st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi),
)  # fmt: skip
def test_ned_to_enu_angles_match_the_rotation_matrices(yaw: float, pitch: float, roll: float) -> None:
    r_enu = rotation_ned_frd_to_enu_flu(rotation_rpy(roll, pitch, yaw))
    y2, p2, r2 = ned_frd_to_enu_flu(yaw, pitch, roll)
    np.testing.assert_allclose(rotation_rpy(r2, p2, y2), r_enu, atol=1e-9)
    assert -math.pi <= y2 <= math.pi


def test_ned_to_enu_physical_directions() -> None:
    deg = math.radians
    # facing north (NED yaw 0) is ENU yaw 90 deg; facing east (NED yaw 90) is ENU yaw 0
    assert ned_frd_to_enu_flu(0.0, 0.0, 0.0)[0] == pytest.approx(math.pi / 2)
    assert ned_frd_to_enu_flu(deg(90), 0.0, 0.0)[0] == pytest.approx(0.0, abs=1e-12)
    # nose up (NED pitch +10): the body x axis points up (+z in ENU)
    y, p, r = ned_frd_to_enu_flu(0.0, deg(10), 0.0)
    assert rotation_rpy(r, p, y)[:, 0][2] == pytest.approx(math.sin(deg(10)))
    # right wing down (NED roll +10): the body left axis (+y FLU) points up
    y, p, r = ned_frd_to_enu_flu(0.0, 0.0, deg(10))
    assert rotation_rpy(r, p, y)[:, 1][2] == pytest.approx(math.sin(deg(10)))


def test_attitude_from_binary_ascii_and_quaternion_agree() -> None:
    ypr = np.array([135.93, -7.08, 14.23])
    y, p, r = np.radians(ypr)
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(rotation_rpy(r, p, y)).as_quat()  # x, y, z, w
    rate = np.array([0.1, 0.2, 0.3])
    packet = encode_binary({"common.time_startup": 1_500_000_000, "common.quaternion": q, "common.angular_rate": rate})
    a_q = attitude_from(decode_binary(packet))
    a_y = attitude_from(decode_binary(encode_binary({"attitude.ypr": ypr})))
    a_s = attitude_from(decode_ascii(build_sentence("VNYPR,+135.930,-007.080,+014.230")))
    expect = ned_frd_to_enu_flu(y, p, r)
    for a in (a_q, a_y, a_s):
        assert a is not None
        np.testing.assert_allclose([a.yaw, a.pitch, a.roll], expect, atol=1e-6)
    assert a_q.time_startup_s == pytest.approx(1.5)
    np.testing.assert_allclose(a_q.angular_rate, [0.1, -0.2, -0.3], rtol=1e-6)
    # the register-15 and register-27 manual lines describe about the same attitude
    a15 = attitude_from(decode_ascii(ASCII_VECTORS[1] + b"\r\n"))
    a27 = attitude_from(decode_ascii(ASCII_VECTORS[0] + b"\r\n"))
    assert abs(a15.yaw - a27.yaw) < math.radians(0.2) and abs(a15.roll - a27.roll) < math.radians(0.05)
    assert attitude_from(decode_binary(encode_binary({"imu.temp": 20.0}))) is None
    assert attitude_from(decode_ascii(ASCII_VECTORS[4] + b"\r\n")) is None


# ------------------------------------------------------------------ encoder round trip

_F32 = st.floats(-1e6, 1e6, width=32)
_INT_MAX = {"Q": 2**64 - 1, "H": 2**16 - 1, "I": 2**32 - 1, "B": 255}


def _value(name: str) -> st.SearchStrategy:
    from drivers.vectornav import _BY_NAME

    _, _, (_, code, shape) = _BY_NAME[name]
    n = math.prod(shape)
    elem = st.integers(0, _INT_MAX[code]) if code in _INT_MAX else (
        st.floats(-1e9, 1e9) if code == "d" else _F32)  # fmt: skip
    if not shape:
        return elem
    return st.lists(elem, min_size=n, max_size=n).map(lambda v: np.asarray(v).reshape(shape))


@st.composite
def field_dicts(draw: st.DrawFn) -> dict:
    names = draw(st.sets(st.sampled_from(FIELD_NAMES), min_size=1, max_size=8))
    return {n: draw(_value(n)) for n in names}


@settings(max_examples=150)
@given(field_dicts())
def test_encode_decode_round_trip(fields: dict) -> None:
    packet = encode_binary(fields)
    rec = decode_binary(packet)
    assert set(rec.fields) == set(fields)
    for k, v in fields.items():
        np.testing.assert_array_equal(np.asarray(rec.fields[k]), np.asarray(v))
    assert encode_binary(rec.fields) == packet
    assert VectorNavFramer().feed(b"junk" + packet) == [packet]


def test_encode_rejects_bad_input() -> None:
    with pytest.raises(WaterlineError):
        encode_binary({"common.nope": 1})
    with pytest.raises(WaterlineError):
        encode_binary({"common.ypr": [1.0, 2.0]})
    with pytest.raises(WaterlineError):
        encode_binary({})


# ------------------------------------------------------------------ streaming properties


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 15_043), max_size=40))
def test_any_chunking_yields_identical_units(real_bytes: bytes, real_units: list[bytes], cuts: list[int]) -> None:
    bounds = [0, *sorted(cuts), len(real_bytes)]
    framer = VectorNavFramer()
    got = [u for a, b in zip(bounds, bounds[1:]) for u in framer.feed(real_bytes[a:b])]
    assert got == real_units
    assert framer.stats.skipped_bytes == len(real_bytes) - 99 * 124


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000))
def test_random_bytes_never_raise(data: bytes) -> None:
    parser = VectorNavParser()
    for rec in parser.feed(data):
        assert isinstance(rec, VnBinary | VnAscii)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 15_042), st.integers(0, 255)), min_size=1, max_size=30))
def test_mutated_capture_never_raises(real_bytes: bytes, muts: list[tuple[int, int]]) -> None:
    data = bytearray(real_bytes)
    for i, b in muts:
        data[i] = b
    parser = VectorNavParser()
    recs = parser.feed(bytes(data))
    assert len(recs) <= 99 + len(muts)
    s = parser.stats
    assert s.accepted == len(recs)


# ------------------------------------------------------------------ commands


def test_commands() -> None:
    fields = ["common.time_startup", "common.ypr", "common.angular_rate"]
    assert build_binary_output(fields, rate_divisor=16, checksum="bypass") == b"$VNWRG,75,2,16,01,0029*XX\r\n"
    cmd = build_binary_output(fields, rate_divisor=16)
    assert cmd.startswith(b"$VNWRG,75,2,16,01,0029*") and decode_ascii(cmd).register == 75
    real = build_binary_output(
        ["imu.uncomp_mag", "imu.uncomp_accel", "imu.uncomp_gyro", "imu.temp", "imu.pres",
         "attitude.ypr", "attitude.dcm", "attitude.mag_ned", "attitude.accel_ned"],
        rate_divisor=80, async_mode=1, checksum="bypass",
    )  # fmt: skip
    assert real == b"$VNWRG,75,1,80,14,003E,003A*XX\r\n"  # the header of the real capture
    assert build_ascii_output_type("VNYMR") == build_sentence("VNWRG,06,14")
    assert build_ascii_output_rate(40, checksum="bypass") == b"$VNWRG,07,40*XX\r\n"
    assert build_read_register(7) == build_sentence("VNRRG,07") and decode_ascii(build_read_register(7)).register == 7
    assert build_write_register(5, 115200) == build_sentence("VNWRG,05,115200")
    for bad in (
        lambda: build_ascii_output_rate(33),
        lambda: build_ascii_output_type("VNXYZ"),
        lambda: build_binary_output(fields, rate_divisor=0),
        lambda: build_binary_output(fields, rate_divisor=1, register=74),
        lambda: build_sentence("VNRRG,1", checksum="md5"),
    ):
        with pytest.raises(WaterlineError):
            bad()


# ------------------------------------------------------------------ serial over a pseudo-terminal


def _fake_vn100(master: int, stop: threading.Event, packets: list[bytes], error: bool = False) -> None:
    """Echo each $VNWRG command (or answer $VNERR), then stream the packets."""
    buf = b""
    while not stop.is_set():
        try:
            buf += os.read(master, 256)
        except OSError:
            return
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            os.write(master, b"\xfa\x01\x08\x00garbage")  # async noise while configuring
            os.write(master, build_sentence("VNERR,03") if error else line + b"\n")
            if line.startswith(b"$VNWRG,75"):
                for p in packets:
                    os.write(master, p)
                return


def _open_pair(packets: list[bytes], error: bool = False):
    master, slave = os.openpty()
    stop = threading.Event()
    t = threading.Thread(target=_fake_vn100, args=(master, stop, packets, error), daemon=True)
    t.start()
    return master, slave, stop, t


def test_serial_configure_then_stream(real_units: list[bytes]) -> None:
    master, slave, stop, t = _open_pair(real_units[:10])
    try:
        dev = VectorNavSerial(os.ttyname(slave), read_timeout_s=0.02, idle_timeout_s=0.3)
        cmds = [build_ascii_output_type("OFF"), build_binary_output(["attitude.ypr"], rate_divisor=8)]
        t0 = time.time_ns()
        replies = dev.configure(cmds, reply_timeout_s=2.0)
        assert replies == cmds
        framer = VectorNavFramer()
        units = []
        for chunk, t_ns in dev:
            assert t_ns >= t0
            units += framer.feed(chunk)
        binary = [u for u in units if u[0] == 0xFA]
        assert binary == real_units[:10]  # then the idle timeout ended the iteration
        dev.close()
    finally:
        stop.set()
        os.close(master)
        os.close(slave)


def test_serial_errors() -> None:
    master, slave, stop, t = _open_pair([], error=True)
    try:
        dev = VectorNavSerial(os.ttyname(slave), read_timeout_s=0.02)
        with pytest.raises(WaterlineError, match="rejected"):
            dev.configure([build_ascii_output_type("OFF")], reply_timeout_s=2.0)
        dev.close()
    finally:
        stop.set()
        os.close(master)
        os.close(slave)
    master, slave = os.openpty()  # nobody answers
    try:
        dev = VectorNavSerial(os.ttyname(slave), read_timeout_s=0.02)
        with pytest.raises(WaterlineError, match="no reply"):
            dev.configure([build_ascii_output_type("OFF")], reply_timeout_s=0.2)
        dev.close()
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(WaterlineError):
        VectorNavSerial("/dev/does-not-exist")


def test_decode_file_json(tmp_path: Path) -> None:
    import json

    from tools.decode import decode_file

    path = tmp_path / "mixed.bin"
    path.write_bytes(REAL.read_bytes() + ASCII_VECTORS[2] + b"\r\n")
    out = list(decode_file("imu", path))
    assert len(out) == 101 and out[-1]["summary"]["decoded"] == 100 and out[-1]["summary"]["rejected"] == 0
    assert out[-2]["header"] == "VNYMR"
    json.dumps(out)
