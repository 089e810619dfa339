"""Live UDP: receive datagrams (e.g. Velodyne packets on 2368/8308) with their host receive time."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from types import TracebackType

from protocol.errors import ConfigError

MAX_DATAGRAM = 65535
RECV_BUFFER_BYTES = 4 << 20  # a VLP-32C in dual mode sends ~3.6 MB/s; ride out a second of scheduling stalls


class UdpReceiver:
    """A bound UDP socket: ``recv()`` one datagram, or iterate ``(payload, receive_time_ns)``.

    Iteration ends after ``timeout`` seconds without a datagram (never, when ``timeout`` is None) or once
    the receiver is closed. ``max_size`` bounds what one datagram may be (longer ones are truncated by the OS).
    """

    def __init__(self, host: str = "0.0.0.0", port: int = 2368, timeout: float | None = 1.0, max_size: int = 2048) -> None:
        if not 0 < max_size <= MAX_DATAGRAM:
            raise ConfigError(f"max_size {max_size} must be in 1..{MAX_DATAGRAM}")
        self.max_size = max_size
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            raise ConfigError(f"cannot listen on udp {host}:{port}: {e}") from None
        self._sock.settimeout(timeout)
        self.received = 0

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); the port is the real one when 0 was asked for."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def recv(self) -> tuple[bytes, int] | None:
        """The next datagram and its receive time (ns, UNIX epoch); None on timeout or when closed."""
        try:
            data = self._sock.recv(self.max_size)
        except (TimeoutError, OSError):
            return None
        self.received += 1
        return data, time.time_ns()

    def __iter__(self) -> Iterator[tuple[bytes, int]]:
        while (item := self.recv()) is not None:
            yield item

    def close(self) -> None:
        self._sock.close()

    @property
    def closed(self) -> bool:
        return self._sock.fileno() < 0

    def __enter__(self) -> UdpReceiver:
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
