"""The live ``Source``: every configured transport read in its own thread, framed into wire units.

Each thread reads its socket or serial port, cuts the bytes into units with the sensor's framer (Velodyne
datagrams and Oculus messages are units already), stamps them with the host receive time of the chunk they
completed in, and puts ``RawMessage(topic, unit, t_ns)`` on one bounded queue; units that find it full are
dropped and counted. Iteration yields them until :meth:`LiveSource.close`, an idle timeout (counted from
the first unit, so a source may be opened before its sensors start), or the end of every transport. Log times are made non-decreasing across threads (a unit stamped a few microseconds before
one of another thread, but queued after it, takes that one's time), so the source keeps receive-time order.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.live_config import LiveConfig, MavlinkEndpoint, ModemEndpoint, RobotLiveConfig, UdpEndpoint
from drivers.mavlink_depth import MavlinkFramer
from drivers.modem import ModemFramer
from drivers.nortek import NortekFramer
from drivers.oculus_live import OculusClient
from drivers.serial_port import Chunk, SerialReader, TcpReader
from drivers.source import RawMessage, RobotInfo, Role
from drivers.stream import Framer, ParserStats
from drivers.topics import DVL_RAW, IMU_RAW, MAVLINK_RAW, MODEM_RX, OCULUS_RAW, VELODYNE_PACKETS, VELODYNE_POSITION
from drivers.udp import UdpReceiver
from drivers.vectornav import VectorNavFramer, VectorNavSerial
from protocol.errors import ConfigError, WaterlineError
from protocol.frames import split_frames
from protocol.geometry import Extrinsic

log = logging.getLogger(__name__)
VELODYNE_MAX_DATAGRAM = 1248  # a data packet is 1206 B, a position packet 512 B; HDL-64 packets are 1248 B


@dataclass
class _Reader:
    """One transport: its topic, a chunk iterator (runs until the transport closes), how chunks become units."""

    topic: str
    chunks: Callable[[], Iterator[Chunk]]
    units: Callable[[bytes], list[bytes]]
    close: Callable[[], None]
    parser: ParserStats | None = None
    received: int = 0
    dropped: int = 0
    error: str | None = None
    thread: threading.Thread | None = field(default=None, repr=False)


def _udp_chunks(rx: UdpReceiver) -> Callable[[], Iterator[Chunk]]:
    def chunks() -> Iterator[Chunk]:
        while not rx.closed:
            got = rx.recv()
            if got is not None:
                yield got

    return chunks


def _udp(
    topic: str, ep: UdpEndpoint, units: Callable[[bytes], list[bytes]], max_size: int = 65535, parser: ParserStats | None = None
) -> _Reader:
    rx = UdpReceiver(ep.host, ep.port, timeout=0.2, max_size=max_size)
    return _Reader(topic, _udp_chunks(rx), units, rx.close, parser)


def _whole(data: bytes) -> list[bytes]:
    return [data]


def _framed(topic: str, transport: SerialReader | TcpReader, framer: Framer) -> _Reader:
    return _Reader(topic, transport.__iter__, framer.feed, transport.close, framer.stats)


def _oculus(topic: str, client: OculusClient) -> _Reader:
    return _Reader(topic, client.__iter__, _whole, client.close, client.stats)


def _imu(topic: str, dev: VectorNavSerial) -> _Reader:
    framer = VectorNavFramer()
    closed = threading.Event()

    def chunks() -> Iterator[Chunk]:
        while not closed.is_set():  # the device's own iterator ends after its idle timeout: start it again
            yield from dev

    def close() -> None:
        closed.set()
        dev.close()

    return _Reader(topic, chunks, framer.feed, close, framer.stats)


def _mavlink(topic: str, ep: MavlinkEndpoint) -> _Reader:
    framer = MavlinkFramer()
    kind, _, rest = ep.connection.partition(":")
    if kind in ("udpin", "udp"):
        host, _, port = rest.rpartition(":")
        if not port.isdigit():
            raise ConfigError(f"mavlink connection {ep.connection!r}: want udpin:HOST:PORT")
        return _udp(topic, UdpEndpoint(host=host or "0.0.0.0", port=int(port)), framer.feed, parser=framer.stats)
    device = rest if kind == "serial" else ep.connection
    return _framed(topic, SerialReader(device, ep.baudrate), framer)


def _modem(topic: str, ep: ModemEndpoint, frame_size: int) -> _Reader | None:
    if ep.transport == "serial":
        return _framed(topic, SerialReader(ep.device, ep.baudrate), ModemFramer(frame_size))
    if ep.listen_port is None:
        return None
    return _udp(topic, UdpEndpoint(host=ep.listen_host, port=ep.listen_port), lambda d: split_frames(d, frame_size))


def _open_robot(robot: str, rc: RobotLiveConfig, frame_size: int) -> Iterator[_Reader]:
    """The readers of one robot's configured sensors (each opened as it is yielded)."""
    p = f"/{robot}/"
    if rc.velodyne is not None:
        yield _udp(p + VELODYNE_PACKETS, rc.velodyne, _whole, VELODYNE_MAX_DATAGRAM)
    if rc.velodyne_position is not None:
        yield _udp(p + VELODYNE_POSITION, rc.velodyne_position, _whole, VELODYNE_MAX_DATAGRAM)
    if rc.oculus is not None:
        yield _oculus(p + OCULUS_RAW, OculusClient(rc.oculus.host, rc.oculus.port, rc.oculus))
    if rc.dvl is not None:
        d = rc.dvl
        link: SerialReader | TcpReader = (
            SerialReader(d.serial_port, d.baudrate, d.read_timeout_s)
            if d.transport == "serial"
            else TcpReader(d.host, d.port, d.read_timeout_s, reconnect=True, link_timeout=d.link_timeout_s)
        )
        yield _framed(p + DVL_RAW, link, NortekFramer(d.max_data_size, d.max_sentence_bytes))
    if rc.imu is not None:
        yield _imu(p + IMU_RAW, VectorNavSerial.from_config(rc.imu))
    if rc.mavlink is not None:
        yield _mavlink(p + MAVLINK_RAW, rc.mavlink)
    if rc.modem is not None and rc.modem.receive:
        reader = _modem(p + MODEM_RX, rc.modem, frame_size)
        if reader is not None:
            yield reader


def robot_info(cfg: LiveConfig, roles: Mapping[str, Role]) -> RobotInfo:
    """Roles and the configured extrinsics of the robots in ``roles``."""
    ext = {f"{r}.{s}": Extrinsic.parse(t) for r in roles for s, t in cfg.robot(r).extrinsics.items()}
    return RobotInfo(dict(roles), ext)


class LiveSource:
    """A ``Source`` over the live transports of the robots in ``roles`` (each must be in ``cfg.robots``)."""

    def __init__(
        self, cfg: LiveConfig, roles: Mapping[str, Role], frame_size: int, *, idle_timeout_s: float | None = None
    ) -> None:
        self.info = robot_info(cfg, roles)
        self.idle_timeout_s = idle_timeout_s if idle_timeout_s is not None else cfg.idle_timeout_s
        self._queue: queue.Queue[RawMessage] = queue.Queue(cfg.queue_size)
        self._closed = threading.Event()
        self._last_t = 0
        self.readers: list[_Reader] = []
        try:
            for robot in roles:
                self.readers.extend(_open_robot(robot, cfg.robot(robot), frame_size))
        except WaterlineError:
            self.close()
            raise
        if not self.readers:
            raise ConfigError(f"no live sensor configured for {', '.join(roles)}")
        for r in self.readers:
            r.thread = threading.Thread(target=self._run, args=(r,), name=f"live{r.topic}", daemon=True)
            r.thread.start()

    @property
    def topics(self) -> list[str]:
        return [r.topic for r in self.readers]

    def _run(self, r: _Reader) -> None:
        try:
            for data, t_ns in r.chunks():
                for unit in r.units(data):
                    r.received += 1
                    try:
                        self._queue.put_nowait(RawMessage(r.topic, unit, t_ns))
                    except queue.Full:
                        r.dropped += 1
                if self._closed.is_set():
                    return
        except Exception as e:  # noqa: BLE001 - a dying transport ends its thread, not the source
            if not self._closed.is_set():
                r.error = str(e)
                log.error("%s: transport failed: %s", r.topic, e)

    def _alive(self) -> bool:
        return any(r.thread is not None and r.thread.is_alive() for r in self.readers)

    def __iter__(self) -> Iterator[RawMessage]:
        """Units until closed, until every transport ended, or ``idle_timeout_s`` after the last unit."""
        last_unit: float | None = None  # the idle clock starts with the first unit
        while True:
            try:
                msg = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._closed.is_set() or not self._alive():
                    return
                if (
                    self.idle_timeout_s is not None
                    and last_unit is not None
                    and time.monotonic() - last_unit > self.idle_timeout_s
                ):
                    return
                continue
            last_unit = time.monotonic()
            if msg.log_time < self._last_t:
                msg = RawMessage(msg.topic, msg.data, self._last_t)
            self._last_t = msg.log_time
            yield msg

    def close(self) -> None:
        """Stop every transport and its thread; units already queued are still yielded. Idempotent."""
        self._closed.set()
        for r in self.readers:
            try:
                r.close()
            except Exception as e:  # noqa: BLE001 - closing must reach every transport
                log.warning("%s: close failed: %s", r.topic, e)
        for r in self.readers:
            if r.thread is not None and r.thread is not threading.current_thread():
                r.thread.join(timeout=2.0)

    def stats(self) -> dict[str, dict[str, Any]]:
        """Per topic: units received, units dropped at the full queue, the framer's counts, a transport error."""
        out: dict[str, dict[str, Any]] = {}
        for r in self.readers:
            d: dict[str, Any] = {"received": r.received, "dropped": r.dropped}
            if r.parser is not None:
                d["parser"] = r.parser.as_dict()
            if r.error is not None:
                d["error"] = r.error
            out[r.topic] = d
        return out

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
