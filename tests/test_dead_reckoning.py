"""The EKF's dead reckoning against a plain DVL + attitude integration of the same records and the truth.

Hand-built recordings (``nav_streams``) vary the mounts (identity, upside down, yawed), lever arms with a yaw
rate, trim pitch and roll, sensor clocks that differ from the host's, the DVL's sound speed and bottom-lock
outages in a turn; each runs through the AUV pipeline exactly as a recording would.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard_auv.dead_reckoning import NavRecords, integrate, nav_records
from onboard_auv.nav_inputs import dvl_velocity, sound_speed_scale
from onboard_auv.pipeline import AuvPipeline
from protocol.errors import WaterlineError
from protocol.geometry import Extrinsic, transform_points_2d
from tests.nav_streams import ROBOT, T0_UNIX, NavCase
from tools.config import WaterlineConfig
from tools.evaluate import fit_se2

D = math.radians
DVL_DOWN = Extrinsic(0.3, 0.1, -0.25, math.pi, 0.0, D(45))  # facing down, turned 45 deg, off the body origin
IMU_DOWN = Extrinsic(0.0, 0.0, 0.1, math.pi, 0.0, D(-30))  # upside down, turned
DEPTH_AFT = Extrinsic(-0.4, 0.0, 0.1)
NOISE = {
    "dvl_noise_mps": 0.01,
    "attitude_noise_rad": D(0.05),
    "yaw_noise_rad": D(0.2),
    "rate_noise_radps": 0.002,
    "depth_noise_m": 0.01,
}


def ekf_track(
    case: NavCase, water_sound_speed_mps: float | None = None, compass_only: bool = False
) -> tuple[np.ndarray, np.ndarray, AuvPipeline]:
    """The EKF's position after every DVL unit, at that unit's host receive time, and the pipeline
    (``compass_only``: the IMU's heading as it is, without the gyro-compass filter)."""
    cfg = WaterlineConfig()
    cfg.auv.ekf.water_sound_speed_mps = water_sound_speed_mps
    if compass_only:
        cfg.auv.heading = cfg.auv.heading.model_copy(update={"compass_time_constant_s": None})
    pipe = AuvPipeline(ROBOT, 1, case.info, cfg.auv, cfg.frames)
    t, xyz = [], []
    for msg in case.messages():
        pipe.process(msg)
        if msg.channel == "dvl/raw" and pipe.ekf.stats.dvl_updates:
            t.append(msg.log_time * 1e-9)
            xyz.append(pipe.ekf.pose()[:3])
    return np.array(t), np.array(xyz), pipe


def plain_track(case: NavCase, water_sound_speed_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    dr = integrate(nav_records(case.messages(), ROBOT, case.info, water_sound_speed_mps), case.dvl)
    return dr.t_s, dr.xyz_m


def errors(case: NavCase, t: np.ndarray, xyz: np.ndarray) -> tuple[float, float]:
    """(RMSE after an SE(2) fit to the truth, m; true over estimated distance between the end points)."""
    true = case.position(t - T0_UNIX)[:, :2]
    est = transform_points_2d(fit_se2(xyz[:, :2], true), xyz[:, :2])
    rmse = float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))
    return rmse, float(np.linalg.norm(true[-1] - true[0]) / np.linalg.norm(est[-1] - est[0]))


EXACT = [
    NavCase("identity"),
    NavCase("pitch_3deg", pitch_rad=D(3.0)),
    NavCase("pitch_10deg_roll_5deg", pitch_rad=D(10.0), roll_rad=D(-5.0)),
    NavCase("dvl_down_yaw45_lever", dvl=DVL_DOWN),
    NavCase("imu_upside_down_yawed", imu=IMU_DOWN, pitch_rad=D(-6.0)),
    NavCase("turn_lever_pitch", yaw_rate_radps=0.2, pitch_rad=D(5.0), dvl=DVL_DOWN, imu=IMU_DOWN, depth_sensor=DEPTH_AFT),
    NavCase("sensor_clocks", dvl_clock_offset_s=3600.7, imu_clock_offset_s=55.0, clock_drift_ppm=80.0, latency_s=0.02),
]


@pytest.mark.parametrize("case", EXACT, ids=[c.name for c in EXACT])
def test_noise_free_tracks_are_the_truth(case: NavCase) -> None:
    case = dataclasses.replace(case, duration_s=30.0)
    t, xyz, pipe = ekf_track(case)
    tp, xyzp = plain_track(case)
    rmse_ekf, scale_ekf = errors(case, t, xyz)
    rmse_plain, scale_plain = errors(case, tp, xyzp)
    assert rmse_plain < 0.005 and abs(scale_plain - 1.0) < 1e-3, (rmse_plain, scale_plain)
    assert rmse_ekf < 0.005 and abs(scale_ekf - 1.0) < 1e-3, (rmse_ekf, scale_ekf)  # pitch does not shorten the track
    assert rmse_ekf <= rmse_plain + 0.002
    assert pipe.ekf.stats.dvl_rejected == 0  # no start-up transient for the gate to refuse
    assert abs(pipe.ekf.pose()[2] + case.depth_m) < 0.01


def test_sound_speed_of_the_water_rescales_the_dvl() -> None:
    case = NavCase("sound_speed", duration_s=30.0, sound_speed_used_mps=1500.0, sound_speed_water_mps=1480.0, dvl=DVL_DOWN)
    for water, want_scale in ((None, 1500.0 / 1480.0), (1480.0, 1.0)):
        t, xyz, _ = ekf_track(case, water)
        tp, xyzp = plain_track(case, water)
        (rmse_ekf, scale_ekf), (rmse_plain, scale_plain) = errors(case, t, xyz), errors(case, tp, xyzp)
        assert scale_ekf == pytest.approx(1.0 / want_scale, abs=1e-3) and scale_plain == pytest.approx(1.0 / want_scale, abs=1e-3)
        assert rmse_ekf <= rmse_plain + 0.002
    assert rmse_ekf < 0.005
    assert sound_speed_scale(1500.0, 1480.0) == pytest.approx(1480.0 / 1500.0)
    assert sound_speed_scale(None, 1480.0) == 1.0 and sound_speed_scale(1500.0, None) == 1.0


NOISY = [
    NavCase(
        "noisy_turn_pitch_mounts",
        duration_s=60.0,
        speed_mps=0.5,
        yaw_rate_radps=0.1,
        pitch_rad=D(3.0),
        dvl=DVL_DOWN,
        imu=IMU_DOWN,
        depth_sensor=DEPTH_AFT,
        **NOISE,
    ),  # type: ignore[arg-type]
    NavCase(
        "noisy_outage_in_a_turn",
        duration_s=60.0,
        speed_mps=0.5,
        yaw_rate_radps=0.1,
        dvl=DVL_DOWN,
        dropouts_s=((20.0, 26.0), (40.0, 43.0)),
        seed=1,
        **NOISE,
    ),  # type: ignore[arg-type]
]


@pytest.mark.slow
@pytest.mark.parametrize("case", NOISY, ids=[c.name for c in NOISY])
def test_noisy_ekf_is_at_least_as_good_as_plain_integration(case: NavCase) -> None:
    t, xyz, _ = ekf_track(case)
    tp, xyzp = plain_track(case)
    rmse_ekf, _ = errors(case, t, xyz)
    rmse_plain, _ = errors(case, tp, xyzp)
    assert rmse_ekf <= 1.05 * rmse_plain + 0.002, (rmse_ekf, rmse_plain)
    assert rmse_ekf < 0.1


@pytest.mark.slow
def test_a_disturbed_compass_does_not_bend_the_track() -> None:
    case = NavCase(
        "disturbed_compass",
        duration_s=300.0,
        speed_mps=0.5,
        yaw_rate_radps=0.02,
        dvl=DVL_DOWN,
        imu=IMU_DOWN,
        compass_error_rad=D(8.0),  # as next to a steel hull, changing over 100 s
        gyro_bias_radps=5e-5,  # a VN-100's in-run bias stability, ~10 deg/h
        seed=2,
        **NOISE,
    )  # type: ignore[arg-type]
    rmse_plain = errors(case, *plain_track(case))[0]
    rmse_compass = errors(case, *ekf_track(case, compass_only=True)[:2])[0]
    t, xyz, pipe = ekf_track(case)
    rmse = errors(case, t, xyz)[0]
    assert rmse_compass > 0.7 * rmse_plain > 0.5  # the compass's error bends the track by metres ...
    assert rmse < 0.3 * rmse_plain, (rmse, rmse_plain, rmse_compass)  # ... the gyro keeps it out
    assert pipe.heading is not None and pipe.heading.restarts == 0


def test_the_trajectory_is_the_sent_dead_reckoning() -> None:
    case = NavCase("keyframes", duration_s=20.0, yaw_rate_radps=0.1, pitch_rad=D(4.0), dvl=DVL_DOWN)
    _, _, pipe = ekf_track(case)
    tr = pipe.trajectory()
    assert len(tr) == len(pipe.keyframes) >= 5
    for i, k in enumerate(pipe.keyframes):
        m = k.message
        assert tr.index[i] == m.keyframe_index and tr.stamp[i] == m.stamp
        assert (*tr.xyz[i], tr.yaw[i]) == (m.pose[0], m.pose[1], m.pose[2], m.pose[5])
    t = tr.stamp
    true = case.position(t - T0_UNIX)
    xyz = tr.xyz
    assert np.abs(xyz[:, 2] - true[:, 2]).max() < 0.01  # z up, at the vehicle's depth
    assert errors(case, t, xyz)[0] < 0.005


def test_water_track_is_not_bottom_track() -> None:
    from drivers import nortek

    def sentence(body: str) -> bytes:
        return f"${body}*{nortek.nmea_checksum(body.encode()):02X}\r\n".encode()

    fields = "1452244916.7508,1.234,-1.234,0.5,0.1,0.0,0.01,10.0,10.0,10.0,10.0"
    bt, wt = dvl_velocity(sentence("PNORBT7," + fields), None), dvl_velocity(sentence("PNORWT7," + fields), None)
    assert bt is not None and bt.valid and np.allclose(bt.vel_dvl_mps, [0.5, 0.1, 0.0]) and bt.sound_speed_used_mps is None
    assert wt is None


def test_plain_integration_drops_repeated_and_late_samples_and_needs_attitude() -> None:
    case = NavCase("repeats", duration_s=10.0, yaw_rate_radps=0.2, dvl=DVL_DOWN)
    msgs = case.messages()
    messy = [m for i, m in enumerate(msgs) for _ in range(2 if i % 5 == 0 else 1)]  # every fifth unit twice
    late = next(i for i, m in enumerate(messy) if m.channel == "dvl/raw" and i > 100)
    messy.insert(late + 3, messy[late - 40])  # an old unit arriving late
    clean = integrate(nav_records(msgs, ROBOT, case.info, None), case.dvl)
    got = integrate(nav_records(messy, ROBOT, case.info, None), case.dvl)
    np.testing.assert_array_equal(got.t_s, clean.t_s)
    np.testing.assert_allclose(got.xyz_m, clean.xyz_m, atol=1e-12)
    rec = nav_records(msgs, ROBOT, case.info, None)
    with pytest.raises(WaterlineError):
        integrate(
            NavRecords(rec.dvl_t_s, rec.vel_dvl_mps, rec.dvl_valid, rec.att_t_s[:1], rec.rpy_rad[:1], rec.rate_radps[:1]),
            case.dvl,
        )
