"""Live transports over a pseudo-terminal pair and loopback sockets, with a small fake Oculus sonar."""

from __future__ import annotations

import os
import socket
import struct
import threading
import time
from pathlib import Path

import pytest

from drivers.nortek import NortekFramer, decode_df21
from drivers.oculus import (
    HEADER,
    OCULUS_ID,
    STATUS,
    OculusFramer,
    OculusPing,
    decode_message,
    decode_status,
)
from drivers.oculus_live import OculusClient, OculusStatusListener
from drivers.serial_port import SerialReader, TcpReader, TransportError
from drivers.sonar_dvl_config import OculusConfig

REAL = Path(__file__).parent / "data" / "real"
PING = (REAL / "oculus_one_ping_8bit.raw").read_bytes()
DVL = (REAL / "nortek_dvl_df21_pass.bin").read_bytes()


def _collect(read, want: int, deadline_s: float = 10.0) -> list:
    got: list = []
    deadline = time.monotonic() + deadline_s
    while len(got) < want and time.monotonic() < deadline:
        r = read()
        if isinstance(r, list):
            got += r
        elif r is not None:
            got.append(r)
    return got


def test_serial_reader_over_pty():
    master, slave = os.openpty()
    reader = SerialReader(os.ttyname(slave), 115200, timeout=0.05)
    try:
        assert reader.read_chunk() is None  # nothing sent yet: returns after the timeout
        stream = b"\r\nNortek DVL1000 Data Interface\r\n" + DVL + DVL
        for i in range(0, len(stream), 50):
            os.write(master, stream[i : i + 50])
        framer = NortekFramer()
        t0 = time.time_ns()
        chunks = _collect(reader.read_chunk, 10**9, deadline_s=0.5)
        assert sum(len(c) for c, _ in chunks) == len(stream)
        assert all(t >= t0 for _, t in chunks)
        units = [u for c, _ in chunks for u in framer.feed(c)]
        assert units == [DVL, DVL] and decode_df21(units[0]).serial == 100996
        reader.write(b"START\r\n")
        assert os.read(master, 64) == b"START\r\n"
    finally:
        reader.close()
        os.close(master)
        os.close(slave)


def test_serial_reader_missing_port():
    with pytest.raises(TransportError):
        SerialReader("/dev/does-not-exist-waterline", 9600)


def _server() -> socket.socket:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(10)
    return srv


def test_tcp_reader_reconnects_after_peer_close():
    srv = _server()
    port = srv.getsockname()[1]

    def serve():
        for _ in range(2):
            conn, _ = srv.accept()
            conn.sendall(b"\r\nNortek DVL1000 Data Interface\r\n" + DVL)
            conn.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    reader = TcpReader("127.0.0.1", port, timeout=0.1, reconnect=True, retry_interval=0.05)
    framer = NortekFramer()
    try:
        units = _collect(lambda: [u for c in [reader.read_chunk()] if c for u in framer.feed(c[0])], 2)
        assert units == [DVL, DVL] and reader.connects == 2
    finally:
        reader.close()
        th.join(5)
        srv.close()


def test_tcp_reader_without_reconnect_raises():
    srv = _server()
    port = srv.getsockname()[1]
    reader = TcpReader("127.0.0.1", port, timeout=0.1, reconnect=False)
    try:
        assert reader.read_chunk() is None  # connected, nothing sent
        conn, _ = srv.accept()
        conn.close()
        with pytest.raises(TransportError):
            _collect(reader.read_chunk, 1, deadline_s=2.0)
    finally:
        reader.close()
        srv.close()
    with pytest.raises(TransportError):  # nobody listens on this port any more
        TcpReader("127.0.0.1", port, timeout=0.1, reconnect=False).read_chunk()


class FakeSonar:
    """Accepts connections, records the fire message each one sends, then runs a per-connection script."""

    def __init__(self, scripts):
        self.srv = _server()
        self.port = self.srv.getsockname()[1]
        self.fires: list[bytes] = []
        self.scripts = scripts
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _recv_fire(self, conn: socket.socket) -> bytes:
        framer = OculusFramer()
        while True:
            units = framer.feed(conn.recv(4096))
            if units:
                return units[0]

    def _run(self):
        for script in self.scripts:
            conn, _ = self.srv.accept()
            conn.settimeout(10)
            self.fires.append(self._recv_fire(conn))
            script(conn)

    def close(self):
        self.thread.join(10)
        self.srv.close()


def _send_ping_in_pieces(conn: socket.socket) -> None:
    conn.sendall(b"garbage" + PING[:70000])
    time.sleep(0.02)
    conn.sendall(PING[70000:])


def test_oculus_client_fires_streams_and_reconnects():
    def ping_then_close(conn):
        _send_ping_in_pieces(conn)
        conn.sendall(PING[:5000])  # a partial message, then the link dies
        conn.close()

    def go_silent(conn):
        assert conn.recv(10) == b""  # send nothing until the client gives the silent link up
        conn.close()

    def ping_and_wait(conn):
        _send_ping_in_pieces(conn)
        time.sleep(0.5)
        conn.close()

    sonar = FakeSonar([ping_then_close, go_silent, ping_and_wait])
    cfg = OculusConfig(
        host="127.0.0.1",
        port=sonar.port,
        range_m=12.0,
        gain_percent=40.0,
        master_mode=2,
        ping_rate=3,
        link_timeout_s=0.4,
        connect_timeout_s=2.0,
    )
    client = OculusClient("127.0.0.1", sonar.port, cfg, read_timeout=0.05, retry_interval=0.05)
    t0 = time.time_ns()
    try:
        msgs = _collect(client.read, 2)
    finally:
        client.close()
        sonar.close()
    assert [m for m, _ in msgs] == [PING, PING] and all(t >= t0 for _, t in msgs)
    ping = decode_message(msgs[1][0])
    assert isinstance(ping, OculusPing) and ping.image.shape == (703, 256)
    assert len(sonar.fires) == 3 and client.connects == 3  # fire re-sent on each reconnect
    fire = decode_message(sonar.fires[0])
    assert len(sonar.fires[0]) == 89 and fire.header.msg_version == 2
    assert (fire.range, fire.gain_percent, fire.master_mode, fire.ping_rate) == (12.0, 40.0, 2, 3)
    assert client.stats.skipped_bytes >= 5000 + 2 * len(b"garbage")  # the dead link's partial ping dropped


def test_oculus_client_never_blocks_without_a_sonar():
    srv = _server()
    port = srv.getsockname()[1]
    srv.close()  # nothing listens
    client = OculusClient("127.0.0.1", port, read_timeout=0.05, retry_interval=0.05)
    t = time.monotonic()
    assert client.read() == [] and client.read() == []
    assert time.monotonic() - t < 5.0 and client.connects == 0
    client.close()
    assert list(client) == []


def test_status_listener_over_loopback():
    listener = OculusStatusListener(0, host="127.0.0.1", timeout=0.05)
    fields = (
        0x1ED4,
        1,
        1032,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        int.from_bytes(bytes([127, 0, 0, 1]), "little"),
        0,
        0,
        *range(6),
        *[30.0] * 8,
        0.0,
    )
    status = HEADER.pack(OCULUS_ID, 0x1ED4, 0, 0x01, 0, STATUS.size, 0) + STATUS.pack(*fields)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert listener.receive() is None
        tx.sendto(b"not a status", ("127.0.0.1", listener.port))
        tx.sendto(status, ("127.0.0.1", listener.port))
        s = listener.wait_for_status(5.0)
        assert s is not None and s.ip_addr == "127.0.0.1" and s.part_number == 1032
        tx.sendto(status, ("127.0.0.1", listener.port))
        data, t_ns = next(iter(listener))
        assert data == status and decode_status(data).device_id == 0x1ED4 and t_ns > 0
        assert struct.unpack_from("<H", data)[0] == OCULUS_ID
    finally:
        tx.close()
        listener.close()
