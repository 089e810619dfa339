"""benchmarks.lidar_drift: its choice of the USV's compass time constant and the front end it measures."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.lidar_drift import choice, front_end_drift, path_scale_pct, tilt_slopes
from tools.config import WaterlineConfig


def test_the_choice_is_the_shortest_time_constant_near_the_best_and_the_gyro_alone_is_the_longest() -> None:
    assert choice({None: 0.9, 300.0: 0.60, 600.0: 0.55, 1200.0: 0.67}, 0.1) == 300.0
    assert choice({None: 0.9, 300.0: 0.60, 600.0: 0.55}, 0.05) == 600.0
    assert choice({None: 0.50, 300.0: 0.60, 2400.0: 0.52}, 0.1) == 2400.0  # the shorter of the two near the best
    assert choice({None: 0.50, 300.0: 0.60}, 0.1) is None


def test_a_pose_that_follows_a_mast_moves_with_the_hulls_tilt_and_the_drift_does_not_count() -> None:
    """Keyframes 1.8 m up a mast swing -1.8 m/rad across the track with roll and +1.8 m/rad along it with pitch,
    whatever the heading and on top of a slow drift; the body origin's own keyframes do not."""
    rng = np.random.default_rng(3)
    n = 400
    roll, pitch = rng.normal(0.0, 0.03, n), rng.normal(0.0, 0.02, n)
    yaw = np.where(np.arange(n) < n // 2, 0.3, 0.3 + np.pi)  # out and back along one line
    drift = np.column_stack([np.linspace(0.0, 2.0, n), np.linspace(0.0, -1.0, n) ** 2])
    along, across = 1.8 * pitch, -1.8 * roll
    swing = np.column_stack([np.cos(yaw) * along - np.sin(yaw) * across, np.sin(yaw) * along + np.cos(yaw) * across])
    sway, surge = tilt_slopes(drift + swing, yaw, np.column_stack([roll, pitch]))
    assert sway == pytest.approx(-1.8, abs=0.15) and surge == pytest.approx(1.8, abs=0.15)
    sway, surge = tilt_slopes(drift + rng.normal(0.0, 0.01, (n, 2)), yaw, np.column_stack([roll, pitch]))
    assert abs(sway) < 0.15 and abs(surge) < 0.15


def test_a_path_measured_short_reads_negative_whatever_its_offset_and_heading() -> None:
    t = np.linspace(0.0, 2.0 * np.pi, 200)
    true = np.column_stack([60.0 * np.cos(t), 25.0 * np.sin(t)])  # a loop
    c, s = np.cos(0.7), np.sin(0.7)
    est = 0.96 * true @ np.array([[c, s], [-s, c]]) + [30.0, -4.0]
    assert path_scale_pct(est, true) == pytest.approx(-4.0, abs=1e-9)
    assert path_scale_pct(true, true) == 0.0
    assert np.isnan(path_scale_pct(true[:1], true[:1]))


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
        and row.voxel_size_m == WaterlineConfig().usv.odometry.voxel_size_m
    )
    assert row.keyframes >= 5
    assert 0.0 < row.rmse_m < 1.0 and 0.0 < row.worst_step_m < 1.0  # 20 s of KISS-ICP: decimetres at most
    assert np.isfinite(row.sway_per_roll_m) and np.isfinite(row.surge_per_pitch_m)  # the field hull rolls and pitches
    assert abs(row.path_scale_pct) < 10.0
    assert row.cpu_s > 0.0 and row.odometry_s > 0.0  # process time and the odometry stage's wall time
