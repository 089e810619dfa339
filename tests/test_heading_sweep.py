"""benchmarks.heading_sweep: its scores, its choice of time constant, and the dead reckoning it runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.heading_sweep import HeadingRow, choice, dead_reckoning, scores
from tests.nav_streams import ROBOT, T0_UNIX, NavCase
from tools.config import WaterlineConfig


def test_scores_fit_the_frame_and_measure_the_heading_error_change() -> None:
    t = np.arange(0.0, 600.0, 0.5)
    truth = np.column_stack([0.5 * t, np.zeros_like(t), np.zeros_like(t)])
    ramp = np.radians(1.0) * t / 100.0  # the heading error grows by 1 deg per 100 s
    c, s = math.cos(0.3), math.sin(0.3)
    track = np.column_stack([t, c * truth[:, 0] + 5.0, s * truth[:, 0] - 2.0, 0.3 + ramp])  # another frame
    rmse, change = scores(track, truth, 175.0)
    assert rmse == pytest.approx(0.0, abs=1e-9)
    assert change == pytest.approx(1.75, rel=1e-3)


def row(tc: float | None, rmse: float) -> HeadingRow:
    return HeadingRow("m", "auv1", tc, rmse, 0.0)


def test_the_choice_is_the_shortest_time_constant_near_the_best() -> None:
    rows = [row(None, 1.0), row(300.0, 0.5), row(1200.0, 0.30), row(2400.0, 0.29), row(4800.0, 0.28)]
    assert choice(rows, 0.1) == 1200.0
    assert choice(rows, 0.01) == 4800.0
    assert choice([row(None, 0.3), row(600.0, 0.31)], 0.1) is None  # the compass alone is as good


def test_the_dead_reckoning_is_the_ekf_after_every_dvl_unit() -> None:
    case = NavCase(
        "sweep", duration_s=30.0, yaw_rate_radps=0.05, compass_error_rad=math.radians(5.0), compass_error_period_s=40.0
    )
    track = dead_reckoning(list(case.messages()), ROBOT, case.info, WaterlineConfig())
    assert len(track) > 0.9 * 30.0 * case.dvl_hz and np.all(np.diff(track[:, 0]) > 0)
    true = case.position(track[:, 0] - T0_UNIX)
    rmse, _ = scores(track, np.column_stack([true[:, :2], case.yaw(track[:, 0] - T0_UNIX)]), 10.0)
    assert rmse < 0.02  # the gyro keeps the 5 deg compass error out of the track
