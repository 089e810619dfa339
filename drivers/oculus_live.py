"""Live Oculus link: the TCP data/command client (SimpleFire v2 on every connect) and the UDP status listener."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from types import TracebackType

from drivers.oculus import OculusFramer, OculusStatus, build_simple_fire, decode_status
from drivers.serial_port import Chunk, TcpReader, TransportError
from drivers.sonar_dvl_config import OculusConfig
from drivers.stream import ParserStats


def fire_from_config(cfg: OculusConfig) -> bytes:
    """The SimpleFire v2 command for a config."""
    return build_simple_fire(
        cfg.range_m,
        cfg.gain_percent,
        cfg.master_mode,
        cfg.ping_rate,
        gamma=cfg.gamma,
        data_16bit=cfg.data_16bit,
        send_gain=cfg.send_gain,
        simple_return=cfg.simple_return,
        beams_512=cfg.beams_512,
        speed_of_sound=cfg.speed_of_sound,
        salinity=cfg.salinity,
    )


class OculusClient:
    """Connects to the sonar's TCP port, sends SimpleFire v2, and yields complete messages with receive time.

    Reconnects (and re-sends the fire) when the link closes or carries nothing for ``link_timeout_s``;
    a partial message of a dead link is dropped. Iteration ends when :meth:`close` is called.
    """

    def __init__(
        self,
        host: str,
        port: int = 52100,
        config: OculusConfig | None = None,
        *,
        read_timeout: float = 0.5,
        retry_interval: float = 1.0,
    ) -> None:
        self.config = config if config is not None else OculusConfig(host=host, port=port)
        self._fire = fire_from_config(self.config)
        self.framer = OculusFramer(self.config.max_payload_bytes)
        self._link = TcpReader(
            host,
            port,
            read_timeout,
            reconnect=True,
            connect_timeout=self.config.connect_timeout_s,
            link_timeout=self.config.link_timeout_s,
            on_connect=self._on_connect,
            retry_interval=retry_interval,
        )

    @property
    def stats(self) -> ParserStats:
        return self.framer.stats

    @property
    def connects(self) -> int:
        """How many times the link was (re)opened."""
        return self._link.connects

    def _on_connect(self, sock: socket.socket) -> None:
        self.framer.reset()
        sock.sendall(self._fire)

    def configure(self, config: OculusConfig) -> None:
        """Change range/gain/mode/rate: send the new fire now (if connected) and on every reconnect."""
        self.config = config
        self._fire = fire_from_config(config)
        self._link.send(self._fire)

    def read(self) -> list[Chunk]:
        """Messages completed by the next chunk (possibly none), each with the chunk's receive time (ns)."""
        chunk = self._link.read_chunk()
        if chunk is None:
            return []
        data, t_ns = chunk
        return [(m, t_ns) for m in self.framer.feed(data)]

    def __iter__(self) -> Iterator[Chunk]:
        while not self._link.closed:
            yield from self.read()

    def close(self) -> None:
        self._link.close()

    def __enter__(self) -> OculusClient:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class OculusStatusListener:
    """Receives the sonar's UDP status broadcasts (port 52102 by default; 0 picks a free port, see ``.port``)."""

    def __init__(self, port: int = 52102, *, host: str = "", timeout: float = 0.5) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            raise TransportError(f"cannot bind UDP {host or '*'}:{port}: {e}") from None
        self._sock.settimeout(timeout)
        self.port = self._sock.getsockname()[1]
        self._closed = False

    def receive(self) -> Chunk | None:
        """One datagram with its receive time, or None after the timeout."""
        try:
            data = self._sock.recv(65536)
        except (TimeoutError, OSError):
            return None
        return data, time.time_ns()

    def wait_for_status(self, timeout: float) -> OculusStatus | None:
        """The first decodable status within ``timeout`` s (e.g. to learn the sonar's IP), or None."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self._closed:
            got = self.receive()
            status = decode_status(got[0]) if got else None
            if status is not None:
                return status
        return None

    def __iter__(self) -> Iterator[Chunk]:
        while not self._closed:
            got = self.receive()
            if got is not None:
                yield got

    def close(self) -> None:
        self._closed = True
        self._sock.close()
