"""Classic pcap files: read UDP payloads out of Ethernet/IPv4 captures, and write such captures.

Both byte orders and both the microsecond (0xA1B2C3D4) and nanosecond (0xA1B23C4D) magics are read.
Link types: Ethernet (with 802.1Q tags), raw IPv4 and Linux cooked capture. Frames that are not IPv4/UDP,
IPv4 fragments after the first, and frames cut short by the snap length are counted and skipped; a file
truncated mid-record ends the iteration without raising.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from drivers.stream import ParserStats
from protocol.errors import DecodeError

MAGIC_US = 0xA1B2C3D4
MAGIC_NS = 0xA1B23C4D
LINKTYPE_ETHERNET = 1
LINKTYPE_RAW = 101
LINKTYPE_LINUX_SLL = 113
LINKTYPE_IPV4 = 228
_ETH_IPV4, _ETH_VLAN, _ETH_QINQ = 0x0800, 0x8100, 0x88A8
_MAX_RECORD = 1 << 18  # larger incl_len values are corruption, not frames


@dataclass(frozen=True, slots=True)
class UdpDatagram:
    """One UDP payload from a capture, with the capture timestamp (ns, UNIX epoch) and destination port."""

    timestamp_ns: int
    dst_port: int
    payload: bytes
    src_port: int = 0


class PcapReader:
    """Iterate the UDP datagrams of a classic pcap file: ``for d in PcapReader(path): ...``.

    ``stats.accepted`` counts UDP datagrams yielded, ``stats.rejected`` frames skipped (not IPv4/UDP,
    fragments, short or corrupt records), ``stats.skipped_bytes`` their bytes. ``truncated`` is set when the
    file ends inside a record. Raises DecodeError only when the file is not a pcap at all.
    """

    def __init__(self, path: str | Path, ports: set[int] | None = None) -> None:
        self.path = Path(path)
        self.ports = ports
        self.stats = ParserStats()
        self.truncated = False
        try:
            with self.path.open("rb") as f:
                header = f.read(24)
        except OSError as e:
            raise DecodeError(f"{path}: {e}") from None
        if len(header) < 24:
            raise DecodeError(f"{path}: too short for a pcap header")
        for endian in "<>":
            magic = struct.unpack(endian + "I", header[:4])[0]
            if magic in (MAGIC_US, MAGIC_NS):
                self._endian = endian
                self._tick_ns = 1 if magic == MAGIC_NS else 1000
                break
        else:
            raise DecodeError(f"{path}: not a classic pcap file (magic {header[:4].hex()}; pcapng is not supported)")
        self.linktype = struct.unpack(self._endian + "I", header[20:24])[0] & 0x0FFFFFFF
        if self.linktype not in (LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_LINUX_SLL, LINKTYPE_IPV4):
            raise DecodeError(f"{path}: unsupported pcap link type {self.linktype}")

    def __iter__(self) -> Iterator[UdpDatagram]:
        rec = struct.Struct(self._endian + "IIII")
        with self.path.open("rb") as f:
            f.seek(24)
            while True:
                head = f.read(16)
                if len(head) < 16:
                    self.truncated = len(head) > 0
                    return
                sec, frac, incl, _orig = rec.unpack(head)
                if incl > _MAX_RECORD:
                    self.truncated = True  # a corrupt length: nothing after it can be trusted
                    self.stats.rejected += 1
                    return
                frame = f.read(incl)
                if len(frame) < incl:
                    self.truncated = True
                    self.stats.rejected += 1
                    self.stats.skipped_bytes += len(frame)
                    return
                udp = self._udp(frame)
                if udp is None:
                    self.stats.rejected += 1
                    self.stats.skipped_bytes += len(frame)
                    continue
                src, dst, payload = udp
                if self.ports is not None and dst not in self.ports:
                    continue
                self.stats.accepted += 1
                yield UdpDatagram(sec * 1_000_000_000 + frac * self._tick_ns, dst, payload, src)

    def _udp(self, frame: bytes) -> tuple[int, int, bytes] | None:
        """(src port, dst port, payload) of an IPv4/UDP frame, or None."""
        if self.linktype == LINKTYPE_ETHERNET:
            off, ethertype = 14, int.from_bytes(frame[12:14], "big") if len(frame) >= 14 else 0
            while ethertype in (_ETH_VLAN, _ETH_QINQ) and len(frame) >= off + 4:
                ethertype, off = int.from_bytes(frame[off + 2 : off + 4], "big"), off + 4
        elif self.linktype == LINKTYPE_LINUX_SLL:
            off, ethertype = 16, int.from_bytes(frame[14:16], "big") if len(frame) >= 16 else 0
        else:
            off, ethertype = 0, _ETH_IPV4
        if ethertype != _ETH_IPV4 or len(frame) < off + 20:
            return None
        ip = frame[off:]
        ihl = (ip[0] & 0x0F) * 4
        if ip[0] >> 4 != 4 or ihl < 20 or ip[9] != 17 or len(ip) < ihl + 8:
            return None
        if int.from_bytes(ip[6:8], "big") & 0x3FFF:  # more-fragments flag or a fragment offset
            return None
        total = int.from_bytes(ip[2:4], "big")
        udp = ip[ihl:]
        src, dst, length = struct.unpack(">HHH", udp[:6])
        if length < 8 or length > len(udp) or (total and ihl + length > total):
            return None  # cut short by the snap length, or inconsistent
        return src, dst, bytes(udp[8:length])


def read_udp(path: str | Path, ports: set[int] | None = None) -> Iterator[tuple[int, int, bytes]]:
    """(timestamp_ns, dst_port, payload) of every IPv4/UDP datagram in a classic pcap (optionally only ``ports``)."""
    for d in PcapReader(path, ports):
        yield d.timestamp_ns, d.dst_port, d.payload


class PcapWriter:
    """Write UDP datagrams as Ethernet/IPv4/UDP frames into a classic little-endian pcap file."""

    def __init__(
        self, path: str | Path, nanosecond: bool = False, src_ip: str = "192.168.1.201", dst_ip: str = "255.255.255.255"
    ) -> None:
        self._f: BinaryIO = Path(path).open("wb")
        self._ns = nanosecond
        self._src_ip = bytes(int(p) for p in src_ip.split("."))
        self._dst_ip = bytes(int(p) for p in dst_ip.split("."))
        self._f.write(struct.pack("<IHHiIII", MAGIC_NS if nanosecond else MAGIC_US, 2, 4, 0, 0, 65535, LINKTYPE_ETHERNET))

    def write(self, payload: bytes, dst_port: int, timestamp_ns: int, src_port: int | None = None) -> None:
        """Append one datagram (source port defaults to the destination port, as Velodynes send)."""
        udp_len = 8 + len(payload)
        if udp_len > 65535 - 20:
            raise DecodeError(f"UDP payload of {len(payload)} bytes does not fit one datagram")
        ip = bytearray(struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + udp_len, 0, 0, 64, 17, 0, self._src_ip, self._dst_ip))
        ip[10:12] = _ip_checksum(bytes(ip)).to_bytes(2, "big")
        frame = (
            b"\xff" * 6
            + b"\x60\x76\x88\x00\x00\x08"
            + b"\x08\x00"
            + bytes(ip)
            + struct.pack(">HHHH", dst_port if src_port is None else src_port, dst_port, udp_len, 0)
            + payload
        )
        sec, rem = divmod(int(timestamp_ns), 1_000_000_000)
        self._f.write(struct.pack("<IIII", sec, rem if self._ns else rem // 1000, len(frame), len(frame)))
        self._f.write(frame)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> PcapWriter:
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def _ip_checksum(header: bytes) -> int:
    words: tuple[int, ...] = struct.unpack(f">{len(header) // 2}H", header)
    s = sum(words)
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF
