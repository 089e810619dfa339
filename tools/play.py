"""Live playback: send a recording's raw channels out as the real sensors would, with the original timing.

Velodyne and MAVLink go out as UDP datagrams, the Oculus (and a TCP DVL) from a TCP server that sends each
recorded message to every connected client (and ignores what the client sends, e.g. its SimpleFire), DVL and
VN-100 serial lines from pseudo-terminals (optionally symlinked to the device path a live config names; the
VN-100 side echoes ``$VN...`` commands as the sensor acknowledges them), and recorded ``modem/rx`` frames as
UDP datagrams. Timing is the recording's log time divided by ``speed``.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import select
import socket
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from drivers.live_config import LiveConfig
from drivers.replay import ReplaySource
from drivers.source import RawMessage, Sink
from drivers.topics import DVL_RAW, IMU_RAW, MAVLINK_RAW, MODEM_RX, OCULUS_RAW, VELODYNE_PACKETS, VELODYNE_POSITION
from protocol.errors import ConfigError, WaterlineError

log = logging.getLogger(__name__)
LOOPBACK = "127.0.0.1"


@dataclass
class RobotTargets:
    """Where one robot's channels go. None: that channel is not played."""

    velodyne: tuple[str, int] | None = (LOOPBACK, 2368)
    velodyne_position: tuple[str, int] | None = (LOOPBACK, 8308)
    oculus: tuple[str, int] | None = (LOOPBACK, 52100)  # TCP server address
    dvl_tcp: tuple[str, int] | None = None  # a TCP server instead of a pty
    dvl_link: Path | None = None  # symlink to the DVL pty
    imu_link: Path | None = None
    mavlink: tuple[str, int] | None = (LOOPBACK, 14550)
    mavlink_link: Path | None = None  # a pty instead of UDP
    modem_rx: tuple[str, int] | None = None


def _dest(host: str) -> str:
    return LOOPBACK if host in ("", "0.0.0.0") else host


def targets_from_config(live: LiveConfig, robot: str) -> RobotTargets:
    """The targets a live source with this config listens on or connects to."""
    rc = live.robot(robot)
    t = RobotTargets(velodyne=None, velodyne_position=None, oculus=None, mavlink=None)
    if rc.velodyne is not None:
        t.velodyne = (_dest(rc.velodyne.host), rc.velodyne.port)
    if rc.velodyne_position is not None:
        t.velodyne_position = (_dest(rc.velodyne_position.host), rc.velodyne_position.port)
    if rc.oculus is not None:
        t.oculus = (rc.oculus.host, rc.oculus.port)
    if rc.dvl is not None:
        if rc.dvl.transport == "tcp":
            t.dvl_tcp = (rc.dvl.host, rc.dvl.port)
        else:
            t.dvl_link = Path(rc.dvl.serial_port)
    if rc.imu is not None:
        t.imu_link = Path(rc.imu.port)
    if rc.mavlink is not None:
        kind, _, rest = rc.mavlink.connection.partition(":")
        if kind in ("udpin", "udp"):
            host, _, port = rest.rpartition(":")
            t.mavlink = (_dest(host), int(port))
        else:
            t.mavlink_link = Path(rest if kind == "serial" else rc.mavlink.connection)
    if rc.modem is not None and rc.modem.transport == "udp" and rc.modem.listen_port is not None:
        t.modem_rx = (_dest(rc.modem.listen_host), rc.modem.listen_port)
    return t


class PlayOut(Sink, Protocol):
    """A ``Sink`` that sends each unit it is given as the real sensor would, counting what it sent and dropped."""

    sent: int
    dropped: int

    def describe(self) -> str: ...


class UdpOut:
    """Each unit as one datagram to ``dest``."""

    def __init__(self, dest: tuple[str, int]) -> None:
        self.dest, self.sent, self.dropped = dest, 0, 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def write(self, msg: RawMessage) -> None:
        try:
            self._sock.sendto(msg.data, self.dest)
            self.sent += 1
        except OSError:
            self.dropped += 1

    def close(self) -> None:
        self._sock.close()

    def describe(self) -> str:
        return f"udp {self.dest[0]}:{self.dest[1]}"


class TcpServerOut:
    """A TCP server: every unit goes to every connected client; what clients send is read and ignored."""

    def __init__(self, addr: tuple[str, int]) -> None:
        self.sent, self.dropped = 0, 0
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._srv.bind(addr)
        except OSError as e:
            self._srv.close()
            raise ConfigError(f"cannot serve tcp {addr[0]}:{addr[1]}: {e}") from None
        self._srv.listen(4)
        self.addr = self._srv.getsockname()[:2]
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.connected = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"play-tcp-{self.addr[1]}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                socks = [self._srv, *self._clients]
            try:
                ready, _, _ = select.select(socks, [], [], 0.1)
            except (OSError, ValueError):
                return
            for s in ready:
                if s is self._srv:
                    conn, _ = self._srv.accept()
                    with self._lock:
                        self._clients.append(conn)
                    self.connected.set()
                    continue
                try:
                    alive = bool(s.recv(65536))
                except OSError:
                    alive = False
                if not alive:
                    self._drop(s)

    def _drop(self, s: socket.socket) -> None:
        with self._lock:
            if s in self._clients:
                self._clients.remove(s)
        s.close()

    def write(self, msg: RawMessage) -> None:
        with self._lock:
            clients = list(self._clients)
        if not clients:
            self.dropped += 1
        for c in clients:
            try:
                c.sendall(msg.data)
                self.sent += 1
            except OSError:
                self._drop(c)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        with self._lock:
            for c in self._clients:
                c.close()
            self._clients.clear()
        self._srv.close()

    def describe(self) -> str:
        return f"tcp server {self.addr[0]}:{self.addr[1]}"


_VN_COMMAND = re.compile(rb"\$VN[A-Z]{3}[^\r\n$]*\r?\n")


class PtyOut:
    """A pseudo-terminal in raw mode: units are written to the master, a serial reader opens ``path``.

    With ``link`` the slave is also reachable at that path (a symlink). Writes that would block (nobody
    reading and the buffer full) are dropped and counted. With ``echo_vn`` each ``$VN...`` command read from
    the line is written back, as a VN-100 acknowledges a command.
    """

    def __init__(self, link: Path | None = None, *, echo_vn: bool = False) -> None:
        self.sent, self.dropped = 0, 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.link = link
        if link is not None:
            if link.exists() and not link.is_symlink():
                self.close()
                raise ConfigError(f"{link} exists and is not a symlink: not replacing it with a pty")
            link.parent.mkdir(parents=True, exist_ok=True)
            link.unlink(missing_ok=True)
            link.symlink_to(self.path)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if echo_vn:
            self._thread = threading.Thread(target=self._echo, name=f"play-pty-{self.path}", daemon=True)
            self._thread.start()

    def _echo(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.1)
                if not ready:
                    continue
                buf += os.read(self._master, 4096)
            except OSError:
                return
            for m in _VN_COMMAND.finditer(buf):
                self._write(m.group(0))
            buf = buf[buf.rfind(b"\n") + 1 :][-256:]

    def _write(self, data: bytes) -> bool:
        view = memoryview(data)
        with self._lock:
            while view:
                try:
                    view = view[os.write(self._master, view) :]
                except BlockingIOError:
                    return False
                except OSError as e:
                    if e.errno in (errno.EIO, errno.EBADF):
                        return False
                    raise
        return True

    def write(self, msg: RawMessage) -> None:
        if self._write(msg.data):
            self.sent += 1
        else:
            self.dropped += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def describe(self) -> str:
        return f"pty {self.path}" + (f" (linked at {self.link})" if self.link else "")


@dataclass
class PlayStats:
    """What playback sent and dropped per topic, and how late it ran behind the recording's clock."""

    sent: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    max_lag_s: float = 0.0


class Player:
    """Opens every target at construction (so clients can connect), sends on :meth:`run`."""

    def __init__(self, paths: Sequence[Path], targets: dict[str, RobotTargets], *, speed: float = 1.0) -> None:
        if speed <= 0:
            raise ConfigError(f"--speed {speed} must be > 0")
        self.speed = speed
        self.source = ReplaySource(paths)
        unknown = set(targets) - set(self.source.info.roles)
        if unknown:
            raise ConfigError(f"robots {sorted(unknown)} are not in the recording (it has {sorted(self.source.info.roles)})")
        self.outs: dict[str, PlayOut] = {}
        self._servers: list[TcpServerOut] = []
        self._stop = threading.Event()
        counts = self.source.topic_counts()
        try:
            for robot, t in targets.items():
                self._open(robot, t, counts)
        except (WaterlineError, OSError):
            self.close()
            raise
        if not self.outs:
            raise ConfigError("nothing to play: no recorded raw channel has a target")

    def _open(self, robot: str, t: RobotTargets, counts: dict[str, int]) -> None:
        p = f"/{robot}/"

        def has(channel: str) -> bool:
            return counts.get(p + channel, 0) > 0

        def add(channel: str, out: PlayOut) -> None:
            self.outs[p + channel] = out
            if isinstance(out, TcpServerOut):
                self._servers.append(out)

        if t.velodyne and has(VELODYNE_PACKETS):
            add(VELODYNE_PACKETS, UdpOut(t.velodyne))
        if t.velodyne_position and has(VELODYNE_POSITION):
            add(VELODYNE_POSITION, UdpOut(t.velodyne_position))
        if t.oculus and has(OCULUS_RAW):
            add(OCULUS_RAW, TcpServerOut(t.oculus))
        if has(DVL_RAW):
            add(DVL_RAW, TcpServerOut(t.dvl_tcp) if t.dvl_tcp else PtyOut(t.dvl_link))
        if has(IMU_RAW):
            add(IMU_RAW, PtyOut(t.imu_link, echo_vn=True))
        if has(MAVLINK_RAW) and t.mavlink_link:
            add(MAVLINK_RAW, PtyOut(t.mavlink_link))
        elif has(MAVLINK_RAW) and t.mavlink:
            add(MAVLINK_RAW, UdpOut(t.mavlink))
        if t.modem_rx and has(MODEM_RX):
            add(MODEM_RX, UdpOut(t.modem_rx))

    def endpoints(self) -> dict[str, str]:
        """Topic -> where it is played (pty paths included)."""
        return {topic: out.describe() for topic, out in self.outs.items()}

    def wait_for_clients(self, timeout_s: float) -> bool:
        """Wait until every TCP server has a client (at most ``timeout_s``); True if all have one."""
        deadline = time.monotonic() + timeout_s
        for s in self._servers:
            if not s.connected.wait(max(0.0, deadline - time.monotonic())):
                return False
        return True

    def stop(self) -> None:
        """Make :meth:`run` return soon (from any thread)."""
        self._stop.set()

    def run(self, *, wait_s: float = 10.0) -> PlayStats:
        """Send every unit at its recorded time (scaled), after waiting up to ``wait_s`` for TCP clients."""
        if not self.wait_for_clients(wait_s):
            log.warning("play: not every TCP client connected within %.1f s; starting anyway", wait_s)
        stats = PlayStats()
        t0: int | None = None
        wall0 = time.monotonic()
        for msg in self.source:
            if self._stop.is_set():
                break
            out = self.outs.get(msg.topic)
            if out is None:
                continue
            if t0 is None:
                t0, wall0 = msg.log_time, time.monotonic()
            due = wall0 + (msg.log_time - t0) * 1e-9 / self.speed
            lag = time.monotonic() - due
            if lag < 0:
                if self._stop.wait(-lag):
                    break
            else:
                stats.max_lag_s = max(stats.max_lag_s, lag)
            out.write(msg)
        for topic, out in self.outs.items():
            stats.sent[topic], stats.dropped[topic] = out.sent, out.dropped
        return stats

    def close(self) -> None:
        for out in self.outs.values():
            out.close()
        self.outs.clear()
        self._servers.clear()
