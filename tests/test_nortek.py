"""Nortek DVL framing and decoding on the real DF21 captures, the pynmea2 vectors, and property tests."""

from __future__ import annotations

import json
import struct
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.nmea import nmea_checksum
from drivers.nortek import (
    BottomTrack,
    NortekFramer,
    NortekParser,
    PnorBeam,
    PnorSummary,
    PnorVelocity,
    decode_df21,
    decode_sentence,
    decode_unit,
    encode_df21,
    nortek_checksum,
)
from protocol.errors import DecodeError

REAL = Path(__file__).parent / "data" / "real"
PASS = (REAL / "nortek_dvl_df21_pass.bin").read_bytes()
BAD_SOS = (REAL / "nortek_dvl_df21_badsoundspeed.bin").read_bytes()
FAIL = (REAL / "nortek_dvl_df21_fail.bin").read_bytes()

VECTORS = {
    "$PNORBT0,1,040721,131335.3341,23.961,-48.122,-32.76800,10.00000,0.00,0x00000000*48": PnorBeam,
    "$PNORBT4,1.234,-1.234,1.234,23.4,12.34567,12.3*3D": PnorSummary,
    "$PNORBT7,1452244916.7508,1.234,-1.234,0.1234,0.1234,0.1234,12.34,23.45,23.45,23.45,23.45*39": PnorVelocity,
    "$PNORBT9,1452244916.7508,1.234,-1.234,0.1234,0.1234,0.1234,12.34,23.45,23.45,23.45,23.45,23.4,1567.8,1.2,"
    "12.3,0x000FFFFF*1E": PnorVelocity,
    "$PNORWT4,1.2345,-1.2345,1.234,23.4,12.34,12.3*1C": PnorSummary,
    "$PNORWT7,1452244916.7508,1.234,-1.234,0.1234,0.1234,0.1234,12.34,23.45,23.45,23.45,23.45*2C": PnorVelocity,
    "$PNORWT9,1452244916.7508,1.234,-1.234,0.1234,0.1234,0.1234,12.34,23.45,23.45,23.45,23.45,23.4,1567.8,1.2,"
    "12.3,0x000FFFFF*0B": PnorVelocity,
}
BANNER = b"\r\nNortek DVL1000 Data Interface\r\n"


def test_checksums_of_the_real_record():
    assert len(PASS) == 222
    assert nortek_checksum(PASS[:8]) == struct.unpack_from("<H", PASS, 8)[0] == 0xDE2C
    assert nortek_checksum(PASS[10:]) == struct.unpack_from("<H", PASS, 6)[0] == 0x0D0C
    assert nortek_checksum(BAD_SOS[10:]) == 0xFD0C
    assert nortek_checksum(b"\x01") == (0xB58C + 0x100) & 0xFFFF  # odd length: last byte shifted left


def test_real_pass_record():
    f = NortekFramer()
    assert f.feed(PASS) == [PASS] and f.stats.accepted == 1 and f.stats.rejected == 0
    bt = decode_df21(PASS)
    assert isinstance(bt, BottomTrack) and bt.kind == "bottom_track"
    assert bt.serial == 100996 and bt.version == 1 and bt.n_beams == 4
    assert bt.time == datetime(2019, 8, 8, 14, 49, 21, tzinfo=UTC)
    assert bt.status == 0x20000000 and bt.error == 0
    assert not (bt.x_valid or bt.y_valid or bt.z1_valid or bt.z2_valid)
    assert not any(bt.beam_vel_valid + bt.beam_dist_valid + bt.beam_fom_valid + bt.xyz_fom_valid)
    assert not bt.valid
    assert bt.sound_speed == 1500.0 and bt.temperature == pytest.approx(21.964, abs=1e-3)
    assert bt.pressure == pytest.approx(0.0575, abs=1e-6)
    np.testing.assert_allclose(bt.vel_xyzz, -32.768, atol=1e-5)
    assert bt.vel_xyz.shape == (3,)
    np.testing.assert_allclose(bt.vel_beam, -32.768, atol=1e-5)
    np.testing.assert_array_equal(bt.fom_xyzz, 10.0)
    np.testing.assert_array_equal(bt.dist_beam, 0.0)
    json.dumps(bt.as_json(), allow_nan=False)


def test_badsoundspeed_rejected():
    p = NortekParser()
    assert p.feed(BAD_SOS) == [] and p.stats.accepted == 0 and p.stats.rejected >= 1
    with pytest.raises(DecodeError):
        decode_df21(BAD_SOS)


def test_fail_stream_accepts_nothing():
    # What the capture really is: the pass record's first 220 bytes (valid header, dataSize 212), then 133 other
    # bytes, so the record's last two data bytes are wrong and its data checksum fails.
    assert len(FAIL) == 353 and FAIL[:220] == PASS[:220] and FAIL[220:222] != PASS[220:222]
    assert nortek_checksum(FAIL[:8]) == 0xDE2C and nortek_checksum(FAIL[10:222]) != 0x0D0C
    p = NortekParser()
    assert p.feed(FAIL) == [] and p.stats.accepted == 0 and p.stats.rejected >= 1
    assert p.framer.pending < 353


def test_pass_after_fail_is_found():
    p = NortekParser()
    out = p.feed(FAIL + PASS + BAD_SOS + PASS)
    assert [r.serial for r in out] == [100996, 100996]


@pytest.mark.parametrize("line,kind", VECTORS.items())
def test_ascii_vectors(line, kind):
    rec = decode_sentence(line)
    assert isinstance(rec, kind) and rec.kind == line[1:8]
    json.dumps(rec.as_json(), allow_nan=False)
    body, cs = line[1:].split("*")
    assert nmea_checksum(body.encode()) == int(cs, 16)
    wrong = line[:-2] + f"{(int(cs, 16) + 1) % 256:02X}"
    assert decode_sentence(wrong) is None
    # Framed from a stream with its line ending, exactly as on the wire.
    unit = line.encode() + b"\r\n"
    assert NortekFramer().feed(b"x$" + unit + b"$PNORBT7,1*00\r\n") == [unit]


def test_ascii_fields():
    bt9 = decode_sentence(next(k for k in VECTORS if k.startswith("$PNORBT9")))
    assert bt9.vel_xyz == (0.1234, 0.1234, 0.1234) and bt9.dist_beam == (23.45,) * 4 and bt9.valid
    assert (bt9.battery_voltage, bt9.sound_speed, bt9.pressure, bt9.temperature) == (23.4, 1567.8, 1.2, 12.3)
    assert bt9.status == 0x000FFFFF and bt9.stamp == 1452244916.7508
    bt0 = decode_sentence(next(iter(VECTORS)))
    assert bt0.beam == 1 and bt0.beam_velocity == -32.768 and not bt0.valid
    assert bt0.time == datetime(2021, 7, 4, 13, 13, 35, 334100, tzinfo=UTC)  # pynmea2's reading


def test_tagged_sentence():
    body = (
        "PNORBT8,TIME=1452244916.7508,DT1=1.234,DT2=-1.234,VX=0.5,VY=-0.25,VZ=0.125,FOM=0.01,D1=3.0,D2=3.1,"
        "D3=3.2,D4=3.3,BATT=23.4,SS=1500.0,PRESS=1.2,TEMP=12.3,STAT=0x0000F000"
    )
    line = f"${body}*{nmea_checksum(body.encode()):02X}\r\n"
    rec = decode_sentence(line)
    assert rec.vel_xyz == (0.5, -0.25, 0.125) and rec.dist_beam == (3.0, 3.1, 3.2, 3.3) and rec.status == 0xF000


def test_mixed_stream_with_banner():
    lines = [k.encode() + b"\r\n" for k in VECTORS]
    stream = BANNER + lines[0] + b"\x00\xa5\x0a" + PASS + b"OK\r\n" + lines[2] + BANNER + PASS + b"Nor"
    f = NortekFramer()
    assert f.feed(stream) == [lines[0], PASS, lines[2], PASS]
    assert f.pending == 3  # "Nor" may start another banner
    recs = [decode_unit(u) for u in [lines[0], PASS]]
    assert isinstance(recs[0], PnorBeam) and isinstance(recs[1], BottomTrack)


def test_encode_df21_valid_round_trip():
    t = 1_700_000_000.2503
    rec = encode_df21(
        serial=4242,
        stamp_unix=t,
        vel_xyz=np.array([0.5, -0.2, 0.05]),
        valid=True,
        dist_beam=np.array([10.0, 10.5, 11.0, 0.0]),
        vel_beam=np.array([0.1, 0.2, 0.3, 0.4]),
    )
    assert len(rec) == 222
    assert nortek_checksum(rec[:8]) == struct.unpack_from("<H", rec, 8)[0]
    assert nortek_checksum(rec[10:]) == struct.unpack_from("<H", rec, 6)[0]
    assert NortekFramer().feed(rec) == [rec]
    bt = decode_df21(rec)
    assert bt.valid and bt.serial == 4242 and bt.stamp == pytest.approx(t, abs=1e-4)
    np.testing.assert_allclose(bt.vel_xyz, [0.5, -0.2, 0.05], atol=1e-6)
    assert bt.beam_dist_valid == (True, True, True, False) and all(bt.beam_vel_valid)
    np.testing.assert_allclose(bt.vel_beam, [0.1, 0.2, 0.3, 0.4], atol=1e-6)


def test_encode_df21_invalid_matches_the_real_record():
    stamp = datetime(2019, 8, 8, 14, 49, 21, 1000, tzinfo=UTC).timestamp()
    rec = encode_df21(
        serial=100996,
        stamp_unix=stamp,
        vel_xyz=np.zeros(3),
        valid=False,
        dist_beam=np.zeros(4),
        sound_speed=1500.0,
        temperature=21.96429443359375,
        pressure=0.057500001043081284,
    )
    bt, real = decode_df21(rec), decode_df21(PASS)
    assert not bt.valid and bt.status == real.status == 0x20000000 and bt.time == real.time
    np.testing.assert_array_equal(bt.vel_xyzz, real.vel_xyzz)
    np.testing.assert_array_equal(bt.fom_beam, real.fom_beam)
    # Byte for byte, the real record differs only in the checksums and in the time differences (the encoder
    # writes 0 s there), which shows the encoder's layout is the real one.
    differ = {i for i in range(222) if rec[i] != PASS[i]}
    allowed = set(range(6, 10)) | set(range(94, 126)) | set(range(174, 206))
    assert differ and differ <= allowed


def test_header12_record_and_absurd_sizes():
    body = PASS[10:]
    head = struct.pack("<BBBBIH", 0xA5, 12, 0x1B, 0x10, len(body), nortek_checksum(body))
    rec12 = head + struct.pack("<H", nortek_checksum(head)) + body
    assert NortekFramer().feed(rec12) == [rec12]
    assert decode_df21(rec12).serial == 100996
    huge = struct.pack("<BBBBIH", 0xA5, 12, 0x1B, 0x10, 0xFFFFFFF0, 0)
    huge += struct.pack("<H", nortek_checksum(huge))
    f = NortekFramer(max_data_size=4096)
    assert f.feed(huge + PASS) == [PASS] and f.stats.rejected == 1 and f.pending == 0
    big16 = struct.pack("<BBBBHH", 0xA5, 10, 0x1B, 0x10, 0xFFFF, 0)
    big16 += struct.pack("<H", nortek_checksum(big16))
    f = NortekFramer(max_data_size=4096)
    assert f.feed(big16 + PASS) == [PASS] and f.stats.rejected == 1


def test_decode_df21_rejects_bad_dates_and_ids():
    rec = bytearray(PASS)
    rec[17] = 12  # month 12 is the 13th month
    body = bytes(rec[10:])
    struct.pack_into("<H", rec, 6, nortek_checksum(body))
    struct.pack_into("<H", rec, 8, nortek_checksum(bytes(rec[:8])))
    with pytest.raises(DecodeError):
        decode_df21(bytes(rec))
    p = NortekParser()
    assert p.feed(bytes(rec)) == [] and p.stats.rejected == 1


def _stream() -> bytes:
    lines = b"".join(k.encode() + b"\r\n" for k in VECTORS)
    return BANNER + PASS + b"\xa5\x0a\x1b" + lines + FAIL + PASS + b"$GARBAGE*00\r\n" + BANNER + PASS


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2500), max_size=20))
def test_any_chunking_gives_identical_units(cuts):
    stream = _stream()
    ref = NortekFramer().feed(stream)
    assert len(ref) == 3 + len(VECTORS)
    f = NortekFramer()
    got: list[bytes] = []
    points = sorted({min(c, len(stream)) for c in cuts})
    for a, b in zip([0, *points], [*points, len(stream)]):
        got += f.feed(stream[a:b])
    assert got == ref


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=800))
def test_random_bytes_never_raise(data):
    p = NortekParser(max_data_size=1024)
    p.feed(data)
    p.feed(b"\xa5\x0a" + data)
    p.feed(b"$PNORBT9," + data)
    decode_unit(data or b"\x00")
    decode_sentence(data)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6))
def test_mutated_records_never_raise(mutations):
    base = bytearray(PASS + next(iter(VECTORS)).encode() + b"\r\n")
    for pos, val in mutations:
        base[pos % len(base)] = val
    p = NortekParser()
    for r in p.feed(bytes(base)):
        json.dumps(r.as_json())


def test_decode_command_on_the_real_captures():
    from drivers.decode_sonar_dvl import decode_dvl, read_chunks

    lines = list(decode_dvl(read_chunks(REAL / "nortek_dvl_df21_pass.bin", 7)))
    assert len(lines) == 2 and lines[0]["serial"] == 100996 and lines[0]["valid"] is False
    assert lines[-1]["summary"]["decoded"] == 1 and lines[-1]["summary"]["rejected"] == 0
    for name in ("nortek_dvl_df21_badsoundspeed.bin", "nortek_dvl_df21_fail.bin"):
        summary = list(decode_dvl(read_chunks(REAL / name)))[-1]["summary"]
        assert summary["decoded"] == 0 and summary["rejected"] >= 1
