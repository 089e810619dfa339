"""Shared fuzzing material: one target per decoder, seeds from the real captures, hypothesis strategies.

Used by ``tests/test_fuzz.py`` (hypothesis, in the suite) and ``tests/fuzz/fuzz_decoders.py`` (atheris, for
long runs). A target takes arbitrary bytes and runs one decoder over them the way the pipelines do; it may
raise only the ``WaterlineError`` subclasses its API documents (``Target.allowed``), never anything else.
"""

from __future__ import annotations

import json
import signal
import struct
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from hypothesis import strategies as st

from drivers import mavlink_depth, nortek, oculus, vectornav, velodyne
from drivers.pcap import PcapReader, read_udp
from protocol import contacts, frames, message
from protocol.config import FrameConfig
from protocol.errors import DecodeError, FrameError, RecordingError, WaterlineError

REAL = Path(__file__).parents[1] / "data" / "real"
SLOW_BYTES = 1 << 17  # the checksum-validating serial decoders scan ~0.1-1 MB/s of adversarial input
EXAMPLE_MESSAGE = Path(__file__).parents[2] / "tools" / "examples" / "keyframe_message.json"
CHUNK = 4096  # streaming decoders are fed in chunks of this size, as the drivers read sockets/serial ports


@dataclass(frozen=True)
class Target:
    """One decoder under fuzz: ``run(data)``, the errors its API raises on purpose, a seed and its length fields."""

    name: str
    run: Callable[[bytes], None]
    seed: Callable[[], bytes]
    allowed: tuple[type[WaterlineError], ...] = ()
    length_fields: tuple[tuple[int, str], ...] = ()  # (offset in the seed, struct code) of size/count fields
    adversarial_bytes: int = 1 << 20  # size of the memory-bound inputs in the suite (smaller for slow decoders)


def _stream(parser_factory: Callable[[], object]) -> Callable[[bytes], None]:
    def run(data: bytes) -> None:
        p = parser_factory()
        for i in range(0, len(data), CHUNK):
            p.feed(data[i : i + CHUNK])  # type: ignore[attr-defined]

    return run


def _oculus(data: bytes) -> None:
    _stream(oculus.OculusParser)(data)
    oculus.decode_message(data)
    oculus.decode_status(data)


def _nortek(data: bytes) -> None:
    _stream(nortek.NortekParser)(data)
    nortek.decode_unit(data)


def _vectornav(data: bytes) -> None:
    _stream(vectornav.VectorNavParser)(data)
    rec = _or_none(vectornav.decode_unit, data)
    if rec is not None:
        vectornav.attitude_from(rec)


def _mavlink(data: bytes) -> None:
    _stream(mavlink_depth.DepthParser)(data)
    _or_none(mavlink_depth.depth_from_frame, data)


def _or_none(fn: Callable[[bytes], object], data: bytes) -> object:
    """A unit decoder that raises ``DecodeError``/``WaterlineError`` by design: that is an answer, not a crash."""
    try:
        return fn(data)
    except WaterlineError:
        return None


def _velodyne(data: bytes) -> None:
    asm = velodyne.RevolutionAssembler()
    n = velodyne.PACKET_SIZE
    for k, i in enumerate(range(0, len(data), n)):
        asm.feed(data[i : i + n], 1_000_000 * k)
    velodyne.decode_position_packet(data)


@contextmanager
def _as_file(data: bytes, suffix: str) -> Iterator[Path]:
    with tempfile.NamedTemporaryFile(suffix=suffix) as f:
        f.write(data)
        f.flush()
        yield Path(f.name)


def _pcap(data: bytes) -> None:
    with _as_file(data, ".pcap") as p:
        for _ in PcapReader(p):
            pass


def _tlog(data: bytes) -> None:
    with _as_file(data, ".tlog") as p:
        for _ in mavlink_depth.TlogReader(p):
            pass


def _mcap(data: bytes) -> None:
    from drivers.replay import ReplaySource

    with _as_file(data, ".mcap") as p:
        for _ in ReplaySource([p]):
            pass


def _frames(data: bytes) -> None:
    for cfg in (FrameConfig(frame_size=64), FrameConfig(frame_size=32, key="fuzz-team-key")):
        r = frames.Reassembler(cfg)
        for i, f in enumerate(frames.split_frames(data, cfg.frame_size)):
            r.feed(f, float(i))
        assert r.pending <= cfg.max_pending_messages
    if len(data) <= 1 << 16:  # inference tries every divisor size over the whole input: bounded, but not cheap
        frames.infer_frame_size(data)


def _coded_frames(data: bytes) -> None:
    """Erasure-coded frames with their CRC-16 recomputed, so that mutated headers and parity reach reassembly."""
    cfg = FrameConfig(frame_size=64)
    r = frames.Reassembler(cfg)
    for i, f in enumerate(frames.split_frames(data, cfg.frame_size)):
        if len(f) == cfg.frame_size:
            f = f[:-2] + frames.frame_crc(f[:-2]).to_bytes(2, "little")
        r.feed(f, float(i))
    assert r.pending <= cfg.max_pending_messages


def _message(data: bytes) -> None:
    message.decode_message(data)


def _contacts(data: bytes) -> None:
    contacts.decode_contacts(data)


def _bearings(data: bytes) -> None:
    message.decode_bearings(data)


# ------------------------------------------------------------------------------------------------ seeds
def _read(name: str, n: int | None = None) -> bytes:
    return (REAL / name).read_bytes()[:n]


@cache
def example_message() -> bytes:
    return message.encode_message(message.message_from_json(json.loads(EXAMPLE_MESSAGE.read_text())))


def _velodyne_seed() -> bytes:
    return b"".join(d for _, _, d in list(read_udp(REAL / "vlp32c_nebula_5scans.pcap"))[:4])


def _tlog_seed() -> bytes:
    return _read("ardusub_small.tlog", 6000)


@cache
def _mcap_seed() -> bytes:
    from drivers.record import Recorder
    from drivers.source import RawMessage

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "seed.mcap"
        rec = Recorder(p, {"auv1": "auv"})
        for k in range(3):
            rec.write(RawMessage("/auv1/dvl/raw", _read("nortek_dvl_df21_pass.bin"), 1_700_000_000_000_000_000 + k))
        rec.close()
        return p.read_bytes()


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target("oculus", _oculus, lambda: _read("oculus_one_ping_8bit.raw"), length_fields=((10, "<I"), (8, "<H"))),
        Target(
            "nortek",
            _nortek,
            lambda: _read("nortek_dvl_df21_pass.bin") + _read("nortek_dvl_df21_fail.bin"),
            length_fields=((1, "B"), (4, "<H")),
            adversarial_bytes=SLOW_BYTES,
        ),
        Target(
            "vectornav",
            _vectornav,
            lambda: _read("vn100_binary_F00294.bin", 1000),
            length_fields=((1, "B"), (2, "<H")),
            adversarial_bytes=SLOW_BYTES,
        ),
        Target("mavlink", _mavlink, lambda: _tlog_seed()[8:], length_fields=((1, "B"),), adversarial_bytes=SLOW_BYTES),
        Target("tlog", _tlog, _tlog_seed, allowed=(WaterlineError,), length_fields=((9, "B"),), adversarial_bytes=SLOW_BYTES),
        Target("velodyne", _velodyne, _velodyne_seed),
        Target(
            "pcap",
            _pcap,
            lambda: _read("vlp32c_nebula_5scans.pcap", 24 + 3 * 1264),
            allowed=(DecodeError,),
            length_fields=((32, "<I"), (36, "<I")),
        ),
        Target("mcap", _mcap, _mcap_seed, allowed=(RecordingError,), length_fields=((9, "<Q"), (30, "<I"))),
        Target(
            "frames",
            _frames,
            lambda: b"".join(frames.fragment(example_message(), 3, 77, FrameConfig(frame_size=64))),
            length_fields=((7, "B"), (8, "<H")),
            adversarial_bytes=1 << 18,
        ),
        Target(
            "coded_frames",
            _coded_frames,
            lambda: b"".join(frames.fragment(example_message(), 3, 77, FrameConfig(frame_size=64, parity=1.0))),
            length_fields=((7, "B"), (8, "<H")),
            adversarial_bytes=1 << 18,
        ),
        Target("message", _message, example_message, allowed=(FrameError,), length_fields=((1, "B"), (2, "B"), (3, "<H"))),
        Target(
            "contacts",
            _contacts,
            lambda: contacts.encode_contacts([[1, 2], [3, 4], [3, 5], [40, 7]], (100, 16)),
            allowed=(FrameError,),
            length_fields=((1, "B"), (2, "B"), (3, "B")),
        ),
        Target(
            "bearings",
            _bearings,
            lambda: message.encode_bearings(message.centidegrees([-0.4, -0.1, 0.2, 0.5])),
            allowed=(FrameError,),
            length_fields=((0, "B"), (1, "B")),
        ),
    )
}


def run_target(target: Target, data: bytes) -> None:
    """Run one input; a documented error is an answer, any other exception escapes (a finding)."""
    try:
        target.run(data)
    except target.allowed:
        pass


# ------------------------------------------------------------------------------------------- strategies
def mutations(seed: bytes, max_edits: int = 8) -> st.SearchStrategy[bytes]:
    """The seed with a few byte overwrites, bit flips, insertions and deletions."""

    @st.composite
    def build(draw: st.DrawFn) -> bytes:
        b = bytearray(seed)
        for _ in range(draw(st.integers(1, max_edits))):
            op = draw(st.sampled_from(["set", "flip", "insert", "delete"]))
            i = draw(st.integers(0, max(len(b) - 1, 0)))
            if op == "set" and b:
                b[i] = draw(st.integers(0, 255))
            elif op == "flip" and b:
                b[i] ^= 1 << draw(st.integers(0, 7))
            elif op == "insert":
                b[i:i] = draw(st.binary(min_size=1, max_size=16))
            elif b:
                del b[i : i + draw(st.integers(1, 16))]
        return bytes(b)

    return build()


def truncations(seed: bytes) -> st.SearchStrategy[bytes]:
    """A prefix, a suffix or an inner slice of the seed (a unit cut by a reboot, a lost packet, a seek)."""
    n = len(seed)
    return st.tuples(st.integers(0, n), st.integers(0, n)).map(lambda ab: seed[min(ab) : max(ab)]) | st.integers(0, n).map(
        lambda k: seed[:k]
    )


ABSURD_U = {
    "B": (0, 1, 0x7F, 0xFF),
    "<H": (0, 1, 0x7FFF, 0xFFFF),
    "<I": (0, 1, 0x7FFFFFFF, 0xFFFFFFFF),
    "<Q": (0, 1, 2**63 - 1, 2**64 - 1),
}


def absurd_lengths(seed: bytes, fields: tuple[tuple[int, str], ...]) -> st.SearchStrategy[bytes]:
    """The seed with one of its length/count fields set to 0, 1, the type's maximum or half of it, or random."""

    @st.composite
    def build(draw: st.DrawFn) -> bytes:
        off, code = draw(st.sampled_from(fields))
        size = struct.calcsize(code)
        top = 256**size - 1
        v = draw(st.sampled_from(ABSURD_U[code]) | st.integers(0, top))
        b = bytearray(seed)
        if off + size <= len(b):
            struct.pack_into(code, b, off, v)
        return bytes(b)

    return build()


def adversarial_megabyte(target: Target, size: int = 1 << 20) -> list[bytes]:
    """Inputs of ``size`` bytes built to make a decoder buffer or allocate: the seed's first unit with each
    length field at its maximum, tiled; the seed's first 32 bytes (sync + header) tiled; and the seed itself
    tiled (a long run of valid units)."""
    seed = target.seed()
    heads = []
    for off, code in target.length_fields:
        b = bytearray(seed[:256])
        n = struct.calcsize(code)
        if off + n <= len(b):
            struct.pack_into(code, b, off, 256**n - 1)
            heads.append(bytes(b))
    out = [(h * (size // max(len(h), 1) + 1))[:size] for h in [*heads, seed[:32], seed]]
    return [o for o in out if o]


class Hang(AssertionError):
    """A decoder did not return within the watchdog's bound."""


@contextmanager
def watchdog(seconds: float) -> Iterator[None]:
    """Fail with ``Hang`` if the body runs longer than ``seconds`` (SIGALRM; main thread, POSIX only).

    A hang guard, not a speed check: the bound is orders of magnitude above a normal run.
    """

    def fire(signum: int, frame: object) -> None:
        raise Hang(f"no return within {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
