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


def bench_frames(
    size: int = 64, n_msgs: int = 500, msg_bytes: int = 250, parity: float = 1.0, loss: float = 0.0
) -> dict[str, float]:
    """Fragment and reassemble authenticated, erasure-coded messages; ``loss``: share of each message's frames
    dropped (the first ones, data fragments, so that the parity has to rebuild them), at most its parity."""
    cfg = FrameConfig(frame_size=size, key="benchmark-key", parity=parity)
    rng = np.random.default_rng(1)
    msgs = [rng.integers(0, 256, msg_bytes, dtype=np.uint8).tobytes() for _ in range(n_msgs)]
    t0 = time.perf_counter()
    per_msg = [fragment(m, 1, seq, cfg) for seq, m in enumerate(msgs)]
    t1 = time.perf_counter()
    frames = [f for fs in per_msg for f in fs[int(loss * len(fs)) :]]
    r = Reassembler(cfg)
    t2 = time.perf_counter()
    got = sum(len(r.feed(f, 0.0)) for f in frames)
    t3 = time.perf_counter()
    assert got == n_msgs
    return {
        "frames_per_message": len(per_msg[0]),
        "fragment_ms_per_message": 1e3 * (t1 - t0) / n_msgs,
        "reassemble_ms_per_message": 1e3 * (t3 - t2) / n_msgs,
    }


if __name__ == "__main__":
    rows = {
        f"parity {p}, {int(100 * loss)} % of frames lost": bench_frames(parity=p, loss=loss)
        for p, loss in ((0.0, 0.0), (1.0, 0.0), (1.0, 0.3), (1.0, 0.5))
    }
    print(json.dumps(bench_ekf() | rows, indent=2))
