"""Candidate search speed: the range-histogram descriptor of an AUV submap plus the KD-tree query over the USV
keyframes of a mission, as the USV does for every AUV keyframe. Submaps are the registration benchmark's scenes."""

from __future__ import annotations

import time

import numpy as np

from benchmarks.bench_registration import make_case
from onboard_usv.descriptors import CandidateIndex, range_histogram
from onboard_usv.registration_config import CandidateConfig


def run(n_usv: int = 650, n_queries: int = 200, seed: int = 0, cfg: CandidateConfig | None = None) -> list[float]:
    """ms of each (descriptor + query) of ``n_queries`` AUV submaps while ``n_usv`` USV keyframes (about an hour
    at one per 5.5 s) join the index between queries, so the lazy KD-tree rebuilds are included."""
    cfg = cfg or CandidateConfig()
    rng = np.random.default_rng(seed)
    cases = [make_case(seed + i) for i in range(6)]
    index = CandidateIndex(cfg.n_bins)
    ms: list[float] = []
    per_query = max(1, n_usv // n_queries)
    for q in range(n_queries):
        for j in range(q * per_query, min(n_usv, (q + 1) * per_query)):
            target = cases[j % len(cases)].target - rng.uniform(-15.0, 15.0, 2)
            index.add(j, range_histogram(target, cfg.n_bins, cfg.r_max_m))
        source = cases[q % len(cases)].source
        t = time.perf_counter()
        index.query(range_histogram(source, cfg.n_bins, cfg.r_max_m), cfg.k, cfg.max_distance)
        ms.append((time.perf_counter() - t) * 1e3)
    return ms


if __name__ == "__main__":
    times = np.array(run())
    print(
        f"descriptor + query: {len(times)} calls, median {np.median(times):.3f} ms, p90 {np.percentile(times, 90):.3f} ms, max {times.max():.3f} ms"
    )
