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
        g.feed(k * 0.01, 0.0, 0.0, 0.0, np.array([0.0, 0.0, 0.3]))
    angle, run = g.angle_at(1.0) or (math.nan, -1)
    assert angle == pytest.approx(0.3, abs=1e-12) and run == 0
    assert (g.angle_at(0.455) or (0.0, 0))[0] == pytest.approx(0.3 * 0.455, abs=1e-12)  # between samples
    assert (g.angle_at(1.2) or (0.0, 0))[0] == pytest.approx(0.36, abs=1e-12)  # extrapolated by the last rate
    assert g.angle_at(1.6) is None and g.angle_at(-0.1) is None
    g.feed(0.5, 0.0, 0.0, 0.0, np.array([0.0, 0.0, 9.0]))  # older than the last sample: ignored
    assert g.angle_at(1.0) == (angle, 0)
    g.feed(2.0, 0.0, 0.0, 0.0, np.array([0.0, 0.0, 0.3]))  # 1 s without samples
    assert g.angle_at(2.0) == (angle, 1) and g.gaps == 1
    assert g.angle_at(1.5) is None  # across the gap


def test_rolled_body_rates_give_the_yaw_rate_about_the_vertical() -> None:
    roll = math.radians(30.0)
    g = GyroYaw(max_gap_s=0.5)
    # a level turn of 0.2 rad/s seen by a body rolled 30 deg: q = sin(roll) w, r = cos(roll) w
    for k in range(11):
        g.feed(k * 0.1, roll, 0.0, 0.0, np.array([0.0, math.sin(roll) * 0.2, math.cos(roll) * 0.2]))
    assert (g.angle_at(1.0) or (0.0, 0))[0] == pytest.approx(0.2, abs=1e-12)


def test_a_gyro_bias_is_held_to_the_compass_and_a_disturbance_is_not_followed() -> None:
    """30 min without a turn at 20 Hz: the gyro reads a constant bias, the compass is right but for an 8 deg
    disturbance for 60 s in the middle (next to steel). Held to the compass, the integrated angle's error is
    bounded by about bias x time constant instead of the bias's ramp, and the disturbance barely reaches a 10 s
    keyframe step."""
    bias, hz, tau = 5e-5, 20.0, 600.0
    held, alone = GyroYaw(max_gap_s=0.5, compass_time_constant_s=tau), GyroYaw(max_gap_s=0.5)
    marks = {}
    for k in range(int(1800 * hz) + 1):
        t = k / hz
        compass = math.radians(8.0) if 900.0 <= t < 960.0 else 0.0
        for g in (held, alone):
            g.feed(t, 0.0, 0.0, compass, np.array([0.0, 0.0, bias]))
        if t in (925.0, 935.0, 1800.0):
            marks[t] = ((held.angle_at(t) or (math.nan, 0))[0], (alone.angle_at(t) or (math.nan, 0))[0])
    assert marks[1800.0][1] == pytest.approx(bias * 1800.0, rel=1e-6)  # the gyro alone keeps its bias's ramp
    assert abs(marks[1800.0][0]) < 0.3 * bias * 1800.0 and abs(marks[1800.0][0]) < 1.2 * bias * tau
    assert 0.0 < held.filter.bias_radps < bias  # being learned (over about twice the time constant)
    step = marks[935.0][0] - marks[925.0][0]
    assert abs(step - 10.0 * bias) < 0.03 * math.radians(8.0)  # 10 s of the disturbance: 10 / 600 of it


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


@pytest.fixture(scope="module")
def biased_gyro_mission(tmp_path_factory: pytest.TempPathFactory):
    """The same 30 s with a gyro biased by 0.01 rad/s per axis (a poor MEMS gyro's)."""
    from tools.sim.cli import sim
    from tools.sim.config import FieldNavConfig, SimConfig

    out = tmp_path_factory.mktemp("gyro_bias") / "harbor_field_30s_biased.mcap"
    sim("harbor", 3, 30.0, 1, out, cfg=SimConfig(realism="field", field_nav=FieldNavConfig(gyro_bias_radps=0.01)))
    return out


def _step_errors(mission, **odometry: object) -> np.ndarray:
    """Each keyframe step's heading change minus the truth's (rad), with ``usv.odometry`` updated by ``odometry``."""
    cfg = load_config(None).usv
    cfg = cfg.model_copy(update={"odometry": cfg.odometry.model_copy(update=odometry)})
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
    aided, lidar = _step_errors(field_mission, gyro_heading=True), _step_errors(field_mission, gyro_heading=False)
    assert np.abs(aided).max() < math.radians(0.5)
    # the heading accumulated over the 30 s drifts no more than a gyro of the configured bias class turns
    bias_radps = math.radians(load_config(None).usv.odometry.gyro_bias_deg_per_h / 3600.0)
    assert abs(aided.sum()) <= bias_radps * 30.0
    # and each step follows the gyro's rates rather than the registration's heading noise
    assert np.abs(aided).mean() < np.abs(lidar).mean()


@pytest.mark.slow
def test_the_front_end_holds_a_biased_gyro_to_the_compass(biased_gyro_mission) -> None:
    alone = _step_errors(biased_gyro_mission, compass_time_constant_s=None)
    held = _step_errors(biased_gyro_mission, compass_time_constant_s=5.0)  # short: 30 s is all there is
    assert abs(alone.sum()) > 0.5 * 0.01 * 25.0  # the bias turns the steps: most of 0.01 rad/s over the run
    assert abs(held.sum()) < 0.25 * abs(alone.sum())
