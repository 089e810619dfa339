"""Velodyne decode throughput: VLP-32C packets/s to points (decode_packets and the RevolutionAssembler)."""

from __future__ import annotations

import time
from pathlib import Path

from drivers.pcap import read_udp
from drivers.velodyne import RevolutionAssembler, decode_packets, load_calibration

REAL = Path(__file__).resolve().parent.parent / "tests" / "data" / "real"


def measure(n_packets: int = 20_000, repeats: int = 3, batch: int = 151) -> dict[str, list[float]]:
    """Seconds of ``repeats`` one-buffer decodes of ``n_packets`` real VLP-32C packets, and ms per ``batch``
    packets (about one revolution) fed to the RevolutionAssembler, over all repeats."""
    base = [p for _, port, p in read_udp(REAL / "vlp32c_nebula_5scans.pcap") if port == 2368]
    packets = (base * (n_packets // len(base) + 1))[:n_packets]
    times = list(range(len(packets)))
    calib = load_calibration(REAL / "vlp32c_calibration_nebula.yaml")
    buf = b"".join(packets)
    decode_s, batch_ms = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        decode_packets(buf, calib)
        decode_s.append(time.perf_counter() - t)
        asm = RevolutionAssembler(calibration=calib)
        for i in range(0, len(packets) - batch + 1, batch):
            t = time.perf_counter()
            asm.feed_many(packets[i : i + batch], times[i : i + batch])
            batch_ms.append((time.perf_counter() - t) * 1e3)
        asm.flush()
    return {"decode_s": decode_s, "batch_ms": batch_ms}


def run(n_packets: int = 20_000, repeats: int = 3, batch: int = 151) -> dict[str, float]:
    """Best-of-``repeats`` packets/s for one big decode and for the assembler fed one revolution at a time."""
    m = measure(n_packets, repeats, batch)
    per_repeat = len(m["batch_ms"]) // repeats
    best_ms = min(sum(m["batch_ms"][k * per_repeat : (k + 1) * per_repeat]) for k in range(repeats))
    return {
        "packets": float(n_packets),
        "decode_pkt_per_s": n_packets / min(m["decode_s"]),
        "assembler_pkt_per_s": per_repeat * batch / (1e-3 * best_ms),
        "points_per_packet": 384.0,
    }


def main() -> None:
    print(f"{'measure':<24}{'value':>14}")
    for k, v in run().items():
        print(f"{k:<24}{v:>14,.0f}")


if __name__ == "__main__":
    main()
