"""Live byte transports: a serial port (pyserial) and a reconnecting TCP client.

Both yield ``(chunk, receive_time_ns)`` and never block for longer than their timeouts: ``read_chunk`` returns
None when nothing arrived. Framing is the caller's job (feed the chunks to a ``Framer``).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Self

import serial

from protocol.errors import WaterlineError

Chunk = tuple[bytes, int]


class TransportError(WaterlineError):
    """A serial port or socket could not be opened, or a link died and is not to be reconnected."""


class _ChunkIterable:
    """``for chunk, t_ns in reader`` until ``close()`` (from any thread)."""

    _closed: bool

    @property
    def closed(self) -> bool:
        return self._closed

    def read_chunk(self) -> Chunk | None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __iter__(self) -> Iterator[Chunk]:
        while not self._closed:
            chunk = self.read_chunk()
            if chunk is not None:
                yield chunk

    def __enter__(self) -> Self:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class SerialReader(_ChunkIterable):
    """Reads a serial port in chunks stamped with the host receive time."""

    def __init__(self, port: str, baudrate: int = 115200, timeout: float = 0.5) -> None:
        try:
            self._ser = serial.Serial(port, baudrate, timeout=timeout)
        except (serial.SerialException, OSError, ValueError) as e:
            raise TransportError(f"cannot open serial port {port}: {e}") from None
        self.port = port
        self._closed = False

    def read_chunk(self) -> Chunk | None:
        """The bytes waiting (at least one, waiting up to ``timeout``), or None."""
        if self._closed:
            return None
        try:
            data = self._ser.read(max(1, self._ser.in_waiting))
            t_ns = time.time_ns()
            if data and self._ser.in_waiting:
                data += self._ser.read(self._ser.in_waiting)
        except (serial.SerialException, OSError, TypeError) as e:
            if self._closed:
                return None
            raise TransportError(f"serial port {self.port} failed: {e}") from None
        return (data, t_ns) if data else None

    def write(self, data: bytes) -> None:
        """Send bytes (commands) to the device."""
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as e:
            raise TransportError(f"serial port {self.port} write failed: {e}") from None

    def close(self) -> None:
        self._closed = True
        self._ser.close()


class TcpReader(_ChunkIterable):
    """A TCP client that reads chunks and, with ``reconnect``, reopens the link when it closes, errs or goes
    silent for ``link_timeout`` s. ``on_connect(sock)`` runs after every (re)connect (e.g. to send a command).
    """

    def __init__(
        self,
        host: str,
        port: int,
        timeout: float = 0.5,
        reconnect: bool = True,
        *,
        connect_timeout: float = 5.0,
        link_timeout: float = 10.0,
        on_connect: Callable[[socket.socket], None] | None = None,
        retry_interval: float = 1.0,
        bufsize: int = 1 << 16,
    ) -> None:
        self.host, self.port = host, port
        self.timeout, self.reconnect = timeout, reconnect
        self.connect_timeout, self.link_timeout = connect_timeout, link_timeout
        self.on_connect, self.retry_interval, self.bufsize = on_connect, retry_interval, bufsize
        self.connects = 0
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._next_attempt = 0.0
        self._last_data = 0.0

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def _connect(self) -> bool:
        now = time.monotonic()
        if now < self._next_attempt:
            time.sleep(min(self.timeout, self._next_attempt - now))
            return False
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout)
            sock.settimeout(self.timeout)
            if self.on_connect is not None:
                self.on_connect(sock)
        except OSError as e:
            self._next_attempt = time.monotonic() + self.retry_interval
            if not self.reconnect:
                raise TransportError(f"cannot connect to {self.host}:{self.port}: {e}") from None
            return False
        with self._lock:
            if self._closed:
                sock.close()
                return False
            self._sock = sock
        self.connects += 1
        self._last_data = time.monotonic()
        return True

    def _drop(self, why: str) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
            self._sock = None
        self._next_attempt = time.monotonic() + self.retry_interval
        if not self.reconnect and not self._closed:
            raise TransportError(f"link to {self.host}:{self.port} lost: {why}")

    def read_chunk(self) -> Chunk | None:
        """The next chunk, or None after at most about ``timeout`` (+ ``connect_timeout`` when connecting)."""
        if self._closed:
            return None
        sock = self._sock
        if sock is None:
            if not self._connect():
                return None
            sock = self._sock
            if sock is None:
                return None  # closed while connecting
        try:
            data = sock.recv(self.bufsize)
        except TimeoutError:
            if time.monotonic() - self._last_data > self.link_timeout:
                self._drop(f"no data for {self.link_timeout} s")
            return None
        except OSError as e:
            if not self._closed:
                self._drop(str(e))
            return None
        if not data:
            self._drop("closed by peer")
            return None
        self._last_data = time.monotonic()
        return data, time.time_ns()

    def send(self, data: bytes) -> bool:
        """Send on the current link; False when not connected or the send failed (the link is then dropped)."""
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.sendall(data)
        except OSError as e:
            self._drop(str(e))
            return False
        return True

    def close(self) -> None:
        with self._lock:
            self._closed = True
            if self._sock is not None:
                self._sock.close()
            self._sock = None
