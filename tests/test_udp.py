"""Live UDP receiver over loopback."""

from __future__ import annotations

import socket
import time

from drivers.udp import UdpReceiver


def test_loopback_receive_iterate_and_close() -> None:
    with UdpReceiver("127.0.0.1", 0, timeout=0.3) as rx:
        host, port = rx.address
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        before = time.time_ns()
        for i in range(3):
            tx.sendto(bytes([i]) * 1206, (host, port))
        tx.close()
        got = list(rx)  # ends after 0.3 s of silence
        assert [p for p, _ in got] == [bytes([i]) * 1206 for i in range(3)]
        assert all(before <= t <= time.time_ns() for _, t in got)
        assert rx.recv() is None and rx.received == 3
    assert rx.closed and rx.recv() is None


def test_reuseaddr_allows_a_second_listener_after_close() -> None:
    rx = UdpReceiver("127.0.0.1", 0, timeout=0.05)
    port = rx.address[1]
    rx.close()
    with UdpReceiver("127.0.0.1", port, timeout=0.05) as again:
        assert again.address[1] == port
