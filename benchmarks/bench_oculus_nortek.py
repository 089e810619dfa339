"""Throughput of the Oculus and Nortek decoders on the real captures: ``python -m benchmarks.bench_oculus_nortek``."""

from __future__ import annotations

import time
from pathlib import Path

from drivers.nortek import NortekParser
from drivers.oculus import OculusFramer, OculusParser, decode_message

REAL = Path(__file__).resolve().parent.parent / "tests" / "data" / "real"


def _rate(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main() -> None:
    ping = (REAL / "oculus_one_ping_8bit.raw").read_bytes()
    dvl = (REAL / "nortek_dvl_df21_pass.bin").read_bytes()
    stream = ping * 20
    frame = _rate(lambda: OculusFramer().feed(stream), 20) / 20
    decode = _rate(lambda: decode_message(ping), 200)
    chunked = _rate(lambda: [OculusParser().feed(stream[i : i + 1448]) for i in range(0, len(stream), 1448)], 3) / 20
    dvl_stream = dvl * 1000
    nortek = _rate(lambda: NortekParser().feed(dvl_stream), 5) / 1000
    print(f"oculus framing      {frame * 1e6:8.1f} us/ping (182 kB, one feed)")
    print(f"oculus decode       {decode * 1e6:8.1f} us/ping (703 x 256, 8-bit)")
    print(f"oculus parser, 1448-B TCP segments {chunked * 1e3:6.2f} ms/ping")
    print(f"nortek DF21 parse   {nortek * 1e6:8.1f} us/record")


if __name__ == "__main__":
    main()
