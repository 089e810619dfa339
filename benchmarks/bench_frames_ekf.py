"""Speed of the AUV EKF and of the frame layer: ``python -m benchmarks.bench_frames_ekf``."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from onboard_auv.ekf import AuvEkf
from onboard_auv.ekf_config import EkfConfig
from protocol.config import FrameConfig
from protocol.frames import Reassembler, fragment
from protocol.geometry import Extrinsic


def bench_ekf(seconds: float = 60.0) -> dict[str, float]:
    """Per-input cost on a 20 Hz attitude + rates, 5 Hz DVL, 2 Hz depth stream."""
    ekf = AuvEkf(EkfConfig(), Extrinsic(0.3, 0.0, -0.2, math.pi, 0.0, 0.78))
    rng = np.random.default_rng(0)
    n = 0
    start = time.perf_counter()
    for k, t in enumerate(np.arange(0.0, seconds, 0.05)):
        ekf.update_attitude(t, 0.0, 0.0, 0.1 * t + rng.normal(0, 0.01), rates=[0.0, 0.0, 0.1])
        n += 1
        if k % 4 == 1:
            ekf.update_dvl(t + 0.01, [1.0, 0.0, 0.0] + rng.normal(0, 0.02, 3), True)
            n += 1
        if k % 10 == 3:
            ekf.update_depth(t + 0.02, 5.0)
            n += 1
    dt = time.perf_counter() - start
    return {"ekf_inputs": n, "ekf_us_per_input": 1e6 * dt / n}


def bench_frames(size: int = 64, n_msgs: int = 2000, msg_bytes: int = 700) -> dict[str, float]:
    """Fragment and reassemble authenticated messages."""
    cfg = FrameConfig(frame_size=size, key="benchmark-key")
    rng = np.random.default_rng(1)
    msgs = [rng.integers(0, 256, msg_bytes, dtype=np.uint8).tobytes() for _ in range(n_msgs)]
    t0 = time.perf_counter()
    frames = [f for seq, m in enumerate(msgs) for f in fragment(m, 1, seq, cfg)]
    t1 = time.perf_counter()
    r = Reassembler(cfg)
    got = sum(len(r.feed(f, 0.0)) for f in frames)
    t2 = time.perf_counter()
    assert got == n_msgs
    return {"frames": len(frames), "fragment_us_per_frame": 1e6 * (t1 - t0) / len(frames), "reassemble_us_per_frame": 1e6 * (t2 - t1) / len(frames)}


if __name__ == "__main__":
    print(json.dumps(bench_ekf() | bench_frames(), indent=2))
