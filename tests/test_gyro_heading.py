"""Gyro-aided heading: the integrated yaw rate, its runs across gaps, the fusion weight, and the USV front end
that uses it on a simulated mission."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.replay import ReplaySource
from onboard_usv.gyro_heading import GyroYaw, fuse_step
from onboard_usv.lidar_frontend import LidarFrontEnd
from protocol.geometry import wrap_angle
from protocol.timings import Timings
from tools.config import load_config
from tools.evaluate import truth_at


def test_a_constant_turn_integrates_to_its_angle_and_a_gap_starts_a_new_run() -> None:
    g = GyroYaw(max_gap_s=0.5)
    assert g.angle_at(0.0) is None
    for k in range(101):  # 1 s at 100 Hz, 0.3 rad/s about the vertical, level
        g.feed(k * 0.01, 0.0, 0.0, np.array([0.0, 0.0, 0.3]))
    angle, run = g.angle_at(1.0) or (math.nan, -1)
    assert angle == pytest.approx(0.3, abs=1e-12) and run == 0
    assert (g.angle_at(0.455) or (0.0, 0))[0] == pytest.approx(0.3 * 0.455, abs=1e-12)  # between samples
    assert (g.angle_at(1.2) or (0.0, 0))[0] == pytest.approx(0.36, abs=1e-12)  # extrapolated by the last rate
    assert g.angle_at(1.6) is None and g.angle_at(-0.1) is None
    g.feed(0.5, 0.0, 0.0, np.array([0.0, 0.0, 9.0]))  # older than the last sample: ignored
    assert g.angle_at(1.0) == (angle, 0)
    g.feed(2.0, 0.0, 0.0, np.array([0.0, 0.0, 0.3]))  # 1 s without samples
    assert g.angle_at(2.0) == (angle, 1) and g.gaps == 1
    assert g.angle_at(1.5) is None  # across the gap


def test_rolled_body_rates_give_the_yaw_rate_about_the_vertical() -> None:
    roll = math.radians(30.0)
    g = GyroYaw(max_gap_s=0.5)
    # a level turn of 0.2 rad/s seen by a body rolled 30 deg: q = sin(roll) w, r = cos(roll) w
    for k in range(11):
        g.feed(k * 0.1, roll, 0.0, np.array([0.0, math.sin(roll) * 0.2, math.cos(roll) * 0.2]))
    assert (g.angle_at(1.0) or (0.0, 0))[0] == pytest.approx(0.2, abs=1e-12)


def test_fusion_weights_by_variance() -> None:
    step = (1.0, 0.5, 0.10)
    assert fuse_step(step, 0.20, 0.02, 0.02)[0][2] == pytest.approx(0.15)
    assert fuse_step(step, 0.20, 0.02, 0.02)[1] == pytest.approx(0.02 / math.sqrt(2.0))
    assert fuse_step(step, 0.20, 0.02, 1e-6)[0][2] == pytest.approx(0.20, abs=1e-6)
    assert fuse_step(step, 0.20, 0.02, 1e-6)[1] == pytest.approx(1e-6, rel=1e-3)
    assert fuse_step(step, 0.20, 0.02, 1e3)[0][2] == pytest.approx(0.10, abs=1e-6)
    assert fuse_step(step, 0.20, 0.02, 1e3)[1] == pytest.approx(0.02, rel=1e-3)
    assert fuse_step(step, 0.20, 0.02, 0.02)[0][:2] == (1.0, 0.5)
    across = fuse_step((0.0, 0.0, math.pi - 0.05), -math.pi + 0.05, 0.02, 0.02)  # wraps the short way
    assert abs(float(wrap_angle(across[0][2] - math.pi))) < 1e-9


@pytest.fixture(scope="module")
def field_mission(tmp_path_factory: pytest.TempPathFactory):
    """30 s of a field-realism harbour mission (the USV's VN-100 records carry angular rates)."""
    from tools.sim.cli import sim
    from tools.sim.config import SimConfig

    out = tmp_path_factory.mktemp("gyro") / "harbor_field_30s.mcap"
    sim("harbor", 3, 30.0, 1, out, cfg=SimConfig(realism="field"))
    return out


def _step_errors(mission, gyro: bool) -> np.ndarray:
    """Each keyframe step's heading change minus the truth's (rad)."""
    cfg = load_config(None).usv
    cfg = cfg.model_copy(update={"odometry": cfg.odometry.model_copy(update={"gyro_heading": gyro})})
    src = ReplaySource([mission])
    fe = LidarFrontEnd("usv", src.info, cfg, Timings())
    for msg in src:
        if msg.robot == "usv":
            fe.feed(msg)
    fe.finish()
    kfs = fe.keyframes
    assert len(kfs) >= 8 and fe.gyro.gaps == 0
    truth = truth_at(src.ground_truth("usv"), np.array([k.stamp for k in kfs]))
    return np.asarray(wrap_angle(np.diff(np.array([k.odom[2] for k in kfs])) - np.diff(np.unwrap(truth[:, 2]))))


@pytest.mark.slow
def test_the_front_end_steps_follow_the_gyro(field_mission) -> None:
    aided, lidar = _step_errors(field_mission, True), _step_errors(field_mission, False)
    # the keyframe's stamp is its revolution's first firing, its pose the deskewed middle: 50 ms apart in a turn
    assert np.abs(aided).max() < math.radians(0.5)
    # the heading accumulated over the run drifts less than the LiDAR odometry's alone
    assert abs(aided.sum()) <= abs(lidar.sum())
    assert np.abs(aided).mean() < np.abs(lidar).mean()
