"""benchmarks.lidar_drift: its choice of the USV's compass time constant and the front end it measures."""

from __future__ import annotations

import pytest

from benchmarks.lidar_drift import choice, front_end_drift
from tools.config import WaterlineConfig


def test_the_choice_is_the_shortest_time_constant_near_the_best_and_the_gyro_alone_is_the_longest() -> None:
    assert choice({None: 0.9, 300.0: 0.60, 600.0: 0.55, 1200.0: 0.67}, 0.1) == 300.0
    assert choice({None: 0.9, 300.0: 0.60, 600.0: 0.55}, 0.05) == 600.0
    assert choice({None: 0.50, 300.0: 0.60, 2400.0: 0.52}, 0.1) == 2400.0  # the shorter of the two near the best
    assert choice({None: 0.50, 300.0: 0.60}, 0.1) is None


@pytest.mark.slow
def test_the_front_end_drift_is_measured_against_the_truth(tmp_path) -> None:
    from tools.sim.cli import sim
    from tools.sim.config import SimConfig

    mission = tmp_path / "harbor_field_20s.mcap"
    sim("harbor", 5, 20.0, 0, mission, cfg=SimConfig(realism="field"))
    row = front_end_drift(mission, WaterlineConfig())
    assert (
        row.mission == "harbor_field_20s"
        and row.compass_time_constant_s == WaterlineConfig().usv.odometry.compass_time_constant_s
    )
    assert row.keyframes >= 5
    assert 0.0 < row.rmse_m < 1.0 and 0.0 < row.worst_step_m < 1.0  # 20 s of KISS-ICP: decimetres at most
    assert row.cpu_s > 0.0 and row.odometry_s > 0.0  # process time and the odometry stage's wall time
