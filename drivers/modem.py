"""The acoustic modem link: fixed-size frames out (a ``Sink``) and in (a framer over a serial byte stream).

Over UDP one datagram carries whole frames; over a serial line the stream is cut every ``frame_size`` bytes,
realigning on the frame CRC when bytes were lost.
"""

from __future__ import annotations

import socket

from drivers.live_config import ModemEndpoint
from drivers.serial_port import SerialReader, TransportError
from drivers.source import RawMessage
from drivers.stream import ParserStats
from drivers.topics import MODEM_TX
from protocol.errors import ConfigError
from protocol.frames import crc_ok


class ModemFramer:
    """Bytes -> fixed-size frames, as they arrived.

    A frame whose CRC fails is still passed on (the reassembler counts it) unless a CRC-valid frame starts
    within its span: then the bytes before that frame are skipped as the remains of a broken one.
    """

    def __init__(self, frame_size: int) -> None:
        if frame_size < 1:
            raise ConfigError(f"frame_size {frame_size} must be positive")
        self.n = frame_size
        self.stats = ParserStats()
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        buf, n = self._buf, self.n
        buf += data
        out: list[bytes] = []
        pos = 0
        while len(buf) - pos >= n:
            if crc_ok(bytes(buf[pos : pos + n])):
                self.stats.accepted += 1
            else:
                if len(buf) - pos < 2 * n - 1:
                    break  # wait: a valid frame may start inside this span
                k = next((k for k in range(1, n) if crc_ok(bytes(buf[pos + k : pos + k + n]))), 0)
                if k:
                    self.stats.skipped_bytes += k
                    pos += k
                    continue
                self.stats.rejected += 1
            out.append(bytes(buf[pos : pos + n]))
            pos += n
        del buf[:pos]
        return out


class ModemSink:
    """A ``Sink`` writing each frame to the modem: a serial port, or one UDP datagram per frame."""

    def __init__(self, cfg: ModemEndpoint, frame_size: int) -> None:
        self.frame_size = frame_size
        self.sent = 0
        self._serial: SerialReader | None = None
        self._sock: socket.socket | None = None
        if cfg.transport == "serial":
            self._serial = SerialReader(cfg.device, cfg.baudrate)
        else:
            if cfg.send_port is None:
                raise ConfigError("modem: udp transport needs send_port to send frames")
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._dest = (cfg.send_host, cfg.send_port)

    def write(self, msg: RawMessage) -> None:
        """Send one ``modem/tx`` frame (``msg.data`` must be exactly ``frame_size`` bytes); other units are not
        the modem's and are ignored."""
        if msg.channel != MODEM_TX:
            return
        if len(msg.data) != self.frame_size:
            raise ConfigError(f"modem frame of {len(msg.data)} bytes, the link carries {self.frame_size}")
        if self._serial is not None:
            self._serial.write(msg.data)
        else:
            assert self._sock is not None
            try:
                self._sock.sendto(msg.data, self._dest)
            except OSError as e:
                raise TransportError(f"modem udp send to {self._dest[0]}:{self._dest[1]} failed: {e}") from None
        self.sent += 1

    def close(self) -> None:
        if self._serial is not None:
            self._serial.close()
        if self._sock is not None:
            self._sock.close()
