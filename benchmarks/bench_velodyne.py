"""Velodyne decode throughput: VLP-32C packets/s to points (decode_packets and the RevolutionAssembler)."""

from __future__ import annotations

import time
from pathlib import Path

from drivers.pcap import read_udp
from drivers.velodyne import RevolutionAssembler, decode_packets, load_calibration

REAL = Path(__file__).resolve().parent.parent / "tests" / "data" / "real"


def run(n_packets: int = 20_000, repeats: int = 3, batch: int = 151) -> dict[str, float]:
    """Best-of-``repeats`` packets/s for one big decode and for the assembler fed one revolution at a time."""
    base = [p for _, port, p in read_udp(REAL / "vlp32c_nebula_5scans.pcap") if port == 2368]
    packets = (base * (n_packets // len(base) + 1))[:n_packets]
    times = list(range(len(packets)))
    calib = load_calibration(REAL / "vlp32c_calibration_nebula.yaml")
    buf = b"".join(packets)
    decode, assemble = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        decode_packets(buf, calib)
        decode.append(time.perf_counter() - t)
        asm = RevolutionAssembler(calibration=calib)
        t = time.perf_counter()
        for i in range(0, len(packets), batch):
            asm.feed_many(packets[i:i + batch], times[i:i + batch])
        asm.flush()
        assemble.append(time.perf_counter() - t)
    stats = {"packets": float(n_packets), "decode_pkt_per_s": n_packets / min(decode),
             "assembler_pkt_per_s": n_packets / min(assemble), "points_per_packet": 384.0}
    print(f"{'measure':<24}{'value':>14}")
    for k, v in stats.items():
        print(f"{k:<24}{v:>14,.0f}")
    return stats


if __name__ == "__main__":
    run()
