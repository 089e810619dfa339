"""Simulator speed: LiDAR revolution render and sonar ping render vs real time, per environment (one core).

    python -m benchmarks.sim_speed [--table]   # --table: the VLP-32C table model instead of drivers.velodyne
"""

from __future__ import annotations

import sys
import time

import numpy as np

from tools.sim.config import SimConfig
from tools.sim.lidar import BeamModel, lidar_packets, velodyne_beam_model
from tools.sim.mission import mission_info
from tools.sim.sonar import sonar_pings
from tools.sim.worlds import ENVIRONMENTS


def run(beams: BeamModel, seconds: float = 1.0) -> None:
    cfg = SimConfig()
    for env in ENVIRONMENTS:
        info = mission_info(env, 0, 1, cfg)
        rng = np.random.default_rng(0)
        usv, auv = info.trajectories["usv"], info.trajectories["auv1"]
        t0 = time.process_time()
        n = sum(1 for _ in lidar_packets(info.world, usv, info.extrinsics["usv.velodyne"], beams, 30.0, 30.0 + seconds,
                                         cfg.lidar, rng))
        lidar_s = (time.process_time() - t0) / seconds
        times = 30.0 + np.arange(0.0, seconds, 1.0 / cfg.sonar.ping_rate_hz)
        t0 = time.process_time()
        sonar_pings(info.world, auv, info.extrinsics["auv1.oculus"], times, cfg.sonar, rng)
        ping_s = (time.process_time() - t0) / len(times)
        print(f"{env:11s} lidar {n / seconds:.0f} pkt/s: {lidar_s * 1e3 / cfg.lidar.rotation_hz:6.1f} ms CPU per revolution "
              f"= {1 / lidar_s:4.1f}x real time | sonar {ping_s * 1e3:5.1f} ms per ping "
              f"= {1 / (ping_s * cfg.sonar.ping_rate_hz):4.1f}x real time at {cfg.sonar.ping_rate_hz:g} Hz")


if __name__ == "__main__":
    if "--table" in sys.argv:
        sys.path.insert(0, ".")
        from tests.sim_beams import VLP32C_TABLE_MODEL

        run(VLP32C_TABLE_MODEL)
    else:
        run(velodyne_beam_model())
