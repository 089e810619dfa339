"""Fixed-size acoustic-modem frames: fragment a message, reassemble it from a lossy, hostile link.

Frame layout (``FrameConfig.frame_size`` = N bytes, little-endian)::

    0      u8   version << 4 | tag length (0 = untagged, else 4..15)
    1      u8   robot id
    2      u32  message sequence number
    6      u8   fragment index (0-based)
    7      u8   fragment count (1..255)
    8      u16  version 1: this fragment's payload length; version 2: the whole message's length (with its CRC-32)
    10     payload, zero-padded
    N-2-t  t-byte tag: HMAC-SHA256(team key, bytes 0 .. N-3-t) truncated to t bytes
    N-2    u16  CRC-16/CCITT-FALSE of bytes 0 .. N-3

Overhead per frame: 12 bytes, plus the tag (4 bytes by default) when authenticated: 16 of 64 bytes.
The message is sent with its CRC-32 appended (4 bytes, split across the fragments like the rest).

Version 2 frames carry an erasure-coded message (``FrameConfig.parity`` > 0, ``protocol.fec``): the message is
cut into k = ceil(length / payload capacity) full-size data fragments (the last zero-padded), followed by
count - k Reed-Solomon parity fragments; any k of the count fragments rebuild it. Version 1 frames (no parity)
are what ``parity: 0`` sends, and both are always accepted.

Why CRC-16 per frame: it detects every 1-, 2- and 3-bit error and every burst of up to 16 bits in frames up
to 4 KB, and keeps 2 more bytes for payload in a 32- or 64-byte frame; a corrupted frame slipping past it
(1 in 65536) still has to pass the message CRC-32, so a wrong message needs both to fail (~2^-48), and with
a key set a forged one needs the HMAC too. The modems add their own FEC and CRC below this layer.

Sequence numbers: u32, monotonic per robot. With a key, a frame whose sequence is ``replay_window`` or more
below the newest authenticated sequence of its robot is a replay. A sender should therefore keep its
sequence increasing across reboots: start it at ``initial_sequence(unix_time)`` (UNIX seconds, which stays
ahead of the previous run while the robot sends at most one message per second on average, as the 1-s
keyframe interval guarantees). Without a key there is no replay protection (anyone can send frames
anyway); re-deliveries of the last ``replay_window`` messages per robot are still suppressed as duplicates.

Memory is bounded whatever arrives: at most ``max_pending_messages`` partial messages of at most 255
fragments each, plus ``replay_window`` sequence numbers for each of at most 256 robot ids.
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import struct
import zlib
from collections import OrderedDict, deque
from dataclasses import asdict, dataclass, field

from protocol.config import CRC_BYTES, HEADER_BYTES, FrameConfig
from protocol.errors import FrameError
from protocol.fec import encode_parity, parity_count, recover

FORMAT_VERSION = 1  # plain fragments
FEC_FORMAT_VERSION = 2  # erasure-coded fragments
MAX_FRAGMENTS = 255
MESSAGE_CRC_BYTES = 4
_HEADER = struct.Struct("<BBIBBH")
assert _HEADER.size == HEADER_BYTES


def frame_crc(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF)."""
    return binascii.crc_hqx(data, 0xFFFF)


def initial_sequence(unix_time_s: float) -> int:
    """A first sequence number that stays above any used before a reboot (see the module docstring)."""
    return int(unix_time_s) & 0xFFFFFFFF


def data_fragments_max(cfg: FrameConfig) -> int:
    """Most data fragments a message may have so that they and their parity fit in 255 frames."""
    return max(k for k in range(1, MAX_FRAGMENTS + 1) if k + parity_count(k, cfg.parity) <= MAX_FRAGMENTS)


def max_message_bytes(cfg: FrameConfig) -> int:
    """Largest message ``fragment`` accepts at this configuration."""
    return data_fragments_max(cfg) * cfg.payload_capacity - MESSAGE_CRC_BYTES


def _tag(key: bytes, body: bytes, n: int) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:n]


def fragment(message_bytes: bytes, robot_id: int, seq: int, cfg: FrameConfig) -> list[bytes]:
    """Split a message (with its CRC-32 appended) into ``cfg.frame_size``-byte frames."""
    if not 0 <= robot_id <= 255:
        raise FrameError(f"robot id {robot_id} outside 0..255")
    if not 0 <= seq <= 0xFFFFFFFF:
        raise FrameError(f"sequence {seq} outside 0..2^32-1")
    if len(message_bytes) > max_message_bytes(cfg):
        raise FrameError(
            f"message of {len(message_bytes)} bytes exceeds {max_message_bytes(cfg)} "
            f"({MAX_FRAGMENTS} frames of {cfg.frame_size} bytes)"
        )
    data = bytes(message_bytes) + zlib.crc32(message_bytes).to_bytes(MESSAGE_CRC_BYTES, "little")
    cap, t, key = cfg.payload_capacity, cfg.tag_bytes, cfg.key_bytes()
    chunks = [data[i : i + cap] for i in range(0, len(data), cap)]
    m = parity_count(len(chunks), cfg.parity)
    if m:
        chunks[-1] = chunks[-1].ljust(cap, b"\0")
        chunks += encode_parity(chunks, m)
    version = FEC_FORMAT_VERSION if m else FORMAT_VERSION
    frames = []
    for i, chunk in enumerate(chunks):
        body = _HEADER.pack(version << 4 | t, robot_id, seq, i, len(chunks), len(data) if m else len(chunk)) + chunk
        body += bytes(cfg.frame_size - CRC_BYTES - t - len(body))
        if key is not None:
            body += _tag(key, body, t)
        frames.append(body + frame_crc(body).to_bytes(CRC_BYTES, "little"))
    return frames


def crc_ok(frame: bytes) -> bool:
    """Whether a frame's trailing CRC-16 matches (its length is taken as the frame size)."""
    return len(frame) > CRC_BYTES and frame_crc(frame[:-CRC_BYTES]) == int.from_bytes(frame[-CRC_BYTES:], "little")


@dataclass(slots=True)
class FrameStats:
    """What a ``Reassembler`` did with every frame it was fed (each frame lands in exactly one bucket)."""

    frames: int = 0
    accepted: int = 0  # new fragments stored
    rejected_format: int = 0  # wrong size, version or header fields
    rejected_crc: int = 0
    rejected_auth: int = 0  # missing or wrong tag while a key is configured
    replayed: int = 0  # authenticated but older than the replay window
    duplicates: int = 0  # fragment already held, or message already delivered
    conflicts: int = 0  # same fragment or message, different contents or fragment count
    messages: int = 0  # delivered (message CRC-32 checked)
    rejected_message: int = 0  # all fragments arrived but the message CRC-32 failed
    expired: int = 0  # incomplete messages dropped on timeout or by ``finish``
    evicted: int = 0  # incomplete messages dropped because the buffer was full

    @property
    def rejected(self) -> int:
        return self.frames - self.accepted

    @property
    def incomplete(self) -> int:
        return self.expired + self.evicted

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def summary(self) -> dict[str, int]:
        """The counts ``waterline frame decode`` prints last."""
        return {
            "frames": self.frames,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "messages": self.messages,
            "incomplete": self.incomplete,
        }


@dataclass(slots=True)
class _Partial:
    count: int
    first_s: float
    length: int | None  # erasure-coded (version 2): the message length; plain: None
    capacity: int  # payload bytes per fragment
    parts: dict[int, bytes] = field(default_factory=dict)

    @property
    def needed(self) -> int:
        """Fragments that complete the message: all of them, or any k data-fragments' worth when erasure-coded."""
        return self.count if self.length is None else -(-self.length // self.capacity)

    def message(self) -> bytes:
        """The message bytes (with CRC-32) from the ``needed`` fragments held."""
        if self.length is None:
            return b"".join(self.parts[i] for i in range(self.count))
        k = self.needed
        return b"".join(recover(self.parts, k, self.count - k))[: self.length]


@dataclass(slots=True)
class _RobotState:
    window: int
    newest: int = -1
    delivered: deque[int] = field(default_factory=deque)
    delivered_set: set[int] = field(default_factory=set)

    def deliver(self, seq: int) -> None:
        self.delivered.append(seq)
        self.delivered_set.add(seq)
        if len(self.delivered) > self.window:
            self.delivered_set.discard(self.delivered.popleft())


class Reassembler:
    """Frames in (any order, any damage), complete verified messages out; counts everything in ``stats``."""

    def __init__(self, cfg: FrameConfig) -> None:
        self.cfg = cfg
        self.stats = FrameStats()
        self._key = cfg.key_bytes()
        self._partials: OrderedDict[tuple[int, int], _Partial] = OrderedDict()  # least recently fed first
        self._robots: dict[int, _RobotState] = {}

    @property
    def pending(self) -> int:
        """Incomplete messages held."""
        return len(self._partials)

    def expire(self, now_s: float) -> None:
        """Drop incomplete messages older than the timeout."""
        old = [k for k, p in self._partials.items() if now_s - p.first_s > self.cfg.message_timeout_s]
        for k in old:
            del self._partials[k]
        self.stats.expired += len(old)

    def finish(self) -> None:
        """End of input: every incomplete message counts as expired."""
        self.stats.expired += len(self._partials)
        self._partials.clear()

    def feed(self, frame: bytes, now_s: float) -> list[tuple[int, int, bytes]]:
        """Consume one frame received at ``now_s``; return ``(robot_id, seq, message_bytes)`` it completed."""
        st = self.stats
        st.frames += 1
        self.expire(now_s)
        frame = bytes(frame)
        n = self.cfg.frame_size
        if len(frame) != n:
            st.rejected_format += 1
            return []
        if not crc_ok(frame):
            st.rejected_crc += 1
            return []
        vt, robot, seq, index, count, length = _HEADER.unpack_from(frame)
        t, version = vt & 0x0F, vt >> 4
        if version not in (FORMAT_VERSION, FEC_FORMAT_VERSION):
            st.rejected_format += 1
            return []
        if self._key is not None:
            end = n - CRC_BYTES - t
            if t != self.cfg.tag_length or not hmac.compare_digest(frame[end : n - CRC_BYTES], _tag(self._key, frame[:end], t)):
                st.rejected_auth += 1
                return []
        cap = n - HEADER_BYTES - t - CRC_BYTES
        coded = version == FEC_FORMAT_VERSION
        fits = (1 <= -(-length // cap) <= count) if coded else length <= cap
        if not (1 <= count and index < count and fits and (t == 0 or t >= 4)):
            st.rejected_format += 1
            return []
        robot_state = self._robots.setdefault(robot, _RobotState(self.cfg.replay_window))
        if self._key is not None:
            if seq <= robot_state.newest - self.cfg.replay_window:
                st.replayed += 1
                return []
            robot_state.newest = max(robot_state.newest, seq)
        if seq in robot_state.delivered_set:
            st.duplicates += 1
            return []
        payload = frame[HEADER_BYTES : HEADER_BYTES + (cap if coded else length)]
        key = (robot, seq)
        part = self._partials.get(key)
        if part is None:
            if len(self._partials) >= self.cfg.max_pending_messages:
                self._partials.popitem(last=False)
                st.evicted += 1
            part = self._partials[key] = _Partial(count, now_s, length if coded else None, cap)
        elif part.count != count or part.length != (length if coded else None):
            st.conflicts += 1
            return []
        self._partials.move_to_end(key)
        held = part.parts.get(index)
        if held is not None:
            if held == payload:
                st.duplicates += 1
            else:
                st.conflicts += 1
            return []
        part.parts[index] = payload
        st.accepted += 1
        if len(part.parts) < part.needed:
            return []
        del self._partials[key]
        try:
            data = part.message()
        except FrameError:
            data = b""  # parity that does not decode: counted as a failed message below
        body, crc = data[:-MESSAGE_CRC_BYTES], data[-MESSAGE_CRC_BYTES:]
        if len(data) < MESSAGE_CRC_BYTES or zlib.crc32(body) != int.from_bytes(crc, "little"):
            st.rejected_message += 1
            return []
        robot_state.deliver(seq)
        st.messages += 1
        return [(robot, seq, body)]


STANDARD_FRAME_SIZES = (32, 64, 128, 256, 512, 1024, 2048, 4096)


def infer_frame_size(data: bytes) -> int | None:
    """The frame size of a file of concatenated frames, or None if no size yields a CRC-valid frame.

    Tries the standard sizes (32 .. 4096) and every size from 24 to 4096 that divides the file length, and
    picks the one under which the most frames pass their CRC-16 (ties: the smaller size). A wrong size
    puts the CRC at the wrong offset, so its frames pass only by chance (1 in 65536 each).
    """
    n = len(data)
    sizes = sorted(set(STANDARD_FRAME_SIZES) | {s for s in range(24, min(n, 4096) + 1) if n % s == 0})
    best, best_valid = None, 0
    for s in sizes:
        valid = sum(crc_ok(data[i : i + s]) for i in range(0, n - s + 1, s))
        if valid > best_valid:
            best, best_valid = s, valid
    return best


def split_frames(data: bytes, frame_size: int) -> list[bytes]:
    """Cut a file of concatenated frames; a short tail is kept as a last (short, hence rejected) frame."""
    return [data[i : i + frame_size] for i in range(0, len(data), frame_size)]
