"""Classic pcap reading (real captures, byte orders, ns magic, junk frames, truncation) and writing."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.pcap import PcapReader, PcapWriter, read_udp
from protocol.errors import DecodeError

REAL = Path(__file__).parent / "data" / "real"


def test_real_captures() -> None:
    r = PcapReader(REAL / "vlp32c_nebula_5scans.pcap")
    got = list(r)
    assert len(got) == 379 and {d.dst_port for d in got} == {2368} and {len(d.payload) for d in got} == {1206}
    assert r.stats.rejected == 0 and not r.truncated
    assert all(b.timestamp_ns >= a.timestamp_ns for a, b in zip(got, got[1:]))
    assert len(list(read_udp(REAL / "vlp16_example.pcap", ports={2368}))) == 84


@pytest.mark.parametrize("ns", [False, True])
def test_write_read_round_trip(tmp_path: Path, ns: bool) -> None:
    p = tmp_path / "x.pcap"
    with PcapWriter(p, nanosecond=ns) as w:
        w.write(b"hello", 2368, 1_700_000_000_123_456_789)
        w.write(b"\x01" * 512, 8308, 1_700_000_001_000_000_000)
    got = list(read_udp(p))
    t0 = 1_700_000_000_123_456_789 if ns else 1_700_000_000_123_456_000
    assert got == [(t0, 2368, b"hello"), (1_700_000_001_000_000_000, 8308, b"\x01" * 512)]


def test_big_endian_and_junk_frames_and_truncation(tmp_path: Path) -> None:
    le = tmp_path / "le.pcap"
    with PcapWriter(le) as w:
        w.write(b"a" * 10, 2368, 5_000_000_000)
    frame = le.read_bytes()[40:]
    arp = b"\xff" * 12 + b"\x08\x06" + b"\x00" * 28
    vlan = frame[:12] + b"\x81\x00\x00\x05" + frame[12:]
    be = tmp_path / "be.pcap"
    recs = b"".join(struct.pack(">IIII", 5, 7, len(f), len(f)) + f for f in (frame, arp, vlan, frame))
    be.write_bytes(struct.pack(">IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1) + recs[:-3])  # last record cut short
    r = PcapReader(be)
    got = list(r)
    assert [(d.timestamp_ns, d.dst_port, d.payload) for d in got] == [(5_000_007_000, 2368, b"a" * 10)] * 2
    assert r.stats.rejected == 2 and r.truncated  # the ARP frame and the cut record


def test_not_a_pcap(tmp_path: Path) -> None:
    p = tmp_path / "n.pcap"
    p.write_bytes(b"\x0a\x0d\x0d\x0a" + b"\0" * 40)
    with pytest.raises(DecodeError):
        PcapReader(p)


@settings(max_examples=50, deadline=None)
@given(st.binary(max_size=3000))
def test_random_records_never_raise(tmp_path_factory: pytest.TempPathFactory, body: bytes) -> None:
    p = tmp_path_factory.mktemp("r") / "r.pcap"
    p.write_bytes(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1) + body)
    r = PcapReader(p)
    for d in r:
        assert isinstance(d.payload, bytes)
