"""``waterline decode SENSOR FILE``: one JSON object per decoded record, then ``{"summary": {...}}``.

Input is a raw capture (pcap for velodyne, a tlog for mavlink, a raw byte stream for the rest) or an MCAP
recording per the contract, whose raw units of one topic are fed to the same streaming decoders.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np

from drivers import mavlink_depth, vectornav
from drivers.decode_sonar_dvl import decode_dvl, decode_oculus, read_chunks
from drivers.pcap import PcapReader
from drivers.replay import MCAP_MAGIC, ReplaySource
from drivers.topics import SENSOR_CHANNEL
from drivers.velodyne import (
    DATA_PORT,
    POSITION_PACKET_SIZE,
    POSITION_PORT,
    RevolutionAssembler,
    decode_position_packet,
    load_calibration,
)
from protocol.errors import WaterlineError

Sensor = Literal["velodyne", "oculus", "dvl", "imu", "mavlink"]
# decoder name -> the channel of its raw units (the mavlink decoder reads the depth sensor's channel)
CHANNEL = {**{s: c for s, c in SENSOR_CHANNEL.items() if s != "depth"}, "mavlink": SENSOR_CHANNEL["depth"]}


def is_mcap(path: Path) -> bool:
    if not path.is_file():
        raise WaterlineError(f"{path}: no such file")
    with open(path, "rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def mcap_units(path: Path, sensor: Sensor, topic: str | None) -> Iterator[tuple[bytes, int]]:
    """(unit bytes, receive time ns) of one raw topic of a recording (default: the first ``/<robot>/<sensor>``)."""
    src = ReplaySource([path])
    if topic is None:
        topics = sorted(t for t in src.topic_counts() if t.endswith("/" + CHANNEL[sensor]))
        if not topics:
            raise WaterlineError(f"{path}: no */{CHANNEL[sensor]} topic in this recording")
        topic = topics[0]
    src = ReplaySource([path], topics=[topic])
    for msg in src:
        yield msg.data, msg.log_time


def decode_velodyne(packets: Iterable[tuple[bytes, int]], calibration: Path | None, out: Path | None) -> Iterator[dict[str, Any]]:
    """Revolutions (and position packets) of a packet stream; ``out/scan_NNNN.npy`` per revolution."""
    asm = RevolutionAssembler(calibration=load_calibration(calibration) if calibration else None)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    scans = positions = 0

    def emit(scan: Any) -> dict[str, Any]:
        nonlocal scans
        rec = scan.as_json()
        if out is not None:
            path = out / f"scan_{scans:04d}.npy"
            np.save(path, scan.points.astype(np.float32))
            rec["file"] = str(path)
        scans += 1
        return rec

    for data, t_ns in packets:
        if len(data) == POSITION_PACKET_SIZE:
            pos = decode_position_packet(data)
            if pos is not None:
                positions += 1
                yield pos.as_json()
                continue
        for scan in asm.feed(data, t_ns):
            yield emit(scan)
    for scan in asm.flush():
        yield emit(scan)
    s = asm.stats
    yield {
        "summary": {
            "decoded": s.accepted,
            "rejected": s.rejected,
            "skipped_bytes": s.skipped_bytes,
            "scans": scans,
            "position_packets": positions,
        }
    }


def _stream_json(parser: Any, chunks: Iterable[bytes]) -> Iterator[dict[str, Any]]:
    for chunk in chunks:
        for rec in parser.feed(chunk):
            yield rec.as_json()
    s = parser.stats
    yield {"summary": {"decoded": s.accepted, "rejected": s.rejected, "skipped_bytes": s.skipped_bytes}}


def decode_file(
    sensor: Sensor, path: Path, *, out: Path | None = None, topic: str | None = None, calibration: Path | None = None
) -> Iterator[dict[str, Any]]:
    """Every record of ``path`` as JSON, then the summary."""
    mcap = is_mcap(path)
    units: Iterable[tuple[bytes, int]] | None = mcap_units(path, sensor, topic) if mcap else None
    if sensor == "velodyne":
        if units is None:
            units = ((d.payload, d.timestamp_ns) for d in PcapReader(path, {DATA_PORT, POSITION_PORT}))
        yield from decode_velodyne(units, calibration, out)
        return
    chunks = (d for d, _ in units) if units is not None else read_chunks(path)
    if sensor == "oculus":
        yield from decode_oculus(chunks, out)
    elif sensor == "dvl":
        yield from decode_dvl(chunks)
    elif sensor == "imu":
        yield from _stream_json(vectornav.VectorNavParser(), chunks)
    elif not mcap and path.suffix == ".tlog":
        yield from mavlink_depth.decode_file_json(path)
    else:
        yield from mavlink_depth.stream_json(chunks)
