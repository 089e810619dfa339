"""CFAR speed: ms per 512-beam x 1000-range ping for each method (target for the default SOCA: <= 5 ms).

Run: python -m benchmarks.bench_cfar [--repeats 20]
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np

from benchmarks.sonar_images import synthetic_ping
from onboard_auv.cfar import cfar_detect
from onboard_auv.config import CfarConfig


def cfar_ms(image: np.ndarray, cfg: CfarConfig, repeats: int = 20) -> list[float]:
    """ms of each of ``repeats`` cfar_detect calls on ``image``, after one warm-up (threshold factors are cached)."""
    cfar_detect(image, cfg)
    return [1e3 * t for t in timeit.repeat(lambda: cfar_detect(image, cfg), number=1, repeat=repeats)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    image = synthetic_ping(np.random.default_rng(0), n_ranges=1000, n_beams=512)
    print("| method | ms / ping (best) | ms / ping (median) | contacts |")
    print("| --- | --- | --- | --- |")
    for method in ("SOCA", "CA", "GOCA", "OS"):
        cfg = CfarConfig(method=method)
        times = np.array(cfar_ms(image, cfg, args.repeats))
        n = int(cfar_detect(image, cfg).sum())
        print(f"| {method} | {times.min():.2f} | {np.median(times):.2f} | {n} |")


if __name__ == "__main__":
    main()
