"""AUV EKF: dead reckoning on simulated straight and circular runs against known truth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from onboard_auv.ekf import AuvEkf, attitude_ned_to_enu, body_rates
from onboard_auv.ekf_config import EkfConfig
from protocol.geometry import Extrinsic, rotation_rpy, wrap_angle

T0 = 1.7e9
SPEED = 1.0
ROLL = 0.02
DEPTH = 5.0
DVL = Extrinsic(0.3, 0.0, -0.2, math.pi, 0.0, math.radians(45))  # downward looking, turned 45 deg, offset
NOISE = dict(dvl=0.02, rp=0.005, yaw=0.02, rate=0.005, depth=0.05)


@dataclass
class Truth:
    yaw0: float
    yaw_rate: float

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, world velocity, attitude, Euler rates at time t since the start."""
        psi = self.yaw0 + self.yaw_rate * t
        if self.yaw_rate == 0.0:
            p = SPEED * t * np.array([math.cos(psi), math.sin(psi)])
        else:
            k = SPEED / self.yaw_rate
            p = k * np.array([math.sin(psi) - math.sin(self.yaw0), math.cos(self.yaw0) - math.cos(psi)])
        return (
            np.array([p[0], p[1], -DEPTH]),
            SPEED * np.array([math.cos(psi), math.sin(psi), 0.0]),
            np.array([ROLL, 0.0, float(wrap_angle(psi))]),
            np.array([0.0, 0.0, self.yaw_rate]),
        )


def events(truth: Truth, duration: float, seed: int, outage: tuple[float, float] | None = None) -> list[tuple]:
    """Noisy sensor inputs in time order: attitude+rates 20 Hz, DVL 5 Hz, depth 2 Hz (times since T0)."""
    rng = np.random.default_rng(seed)
    r_dvl = DVL.rotation()
    lever = np.array([DVL.x, DVL.y, DVL.z])
    out = []
    for t in np.arange(0.0, duration, 0.05):
        _, v, att, er = truth.at(t)
        w = body_rates(att, er)
        out.append((t, "att", att + rng.normal(0, [NOISE["rp"], NOISE["rp"], NOISE["yaw"]]), w + rng.normal(0, NOISE["rate"], 3)))
        if round(t / 0.05) % 4 == 1:
            v_dvl = r_dvl.T @ (rotation_rpy(*att).T @ v + np.cross(w, lever)) + rng.normal(0, NOISE["dvl"], 3)
            valid = outage is None or not outage[0] <= t < outage[1]
            out.append((t + 0.01, "dvl", v_dvl, valid))
        if round(t / 0.05) % 10 == 3:
            out.append((t + 0.02, "depth", DEPTH + rng.normal(0, NOISE["depth"])))
    return out


def make_ekf() -> AuvEkf:
    cfg = EkfConfig(
        dvl_noise_mps=NOISE["dvl"],
        roll_pitch_noise_rad=NOISE["rp"],
        yaw_noise_rad=NOISE["yaw"],
        rate_noise_radps=NOISE["rate"],
        depth_noise_m=NOISE["depth"],
    )
    return AuvEkf(cfg, DVL, initial_position=(0.0, 0.0, -DEPTH))


def feed(ekf: AuvEkf, ev: tuple) -> None:
    t, kind, *vals = ev
    if kind == "att":
        ekf.update_attitude(T0 + t, *vals[0], rates=vals[1])
    elif kind == "dvl":
        ekf.update_dvl(T0 + t, vals[0], vals[1])
    else:
        ekf.update_depth(T0 + t, vals[0])


def run(truth: Truth, duration: float, seed: int, outage: tuple[float, float] | None = None, stream: list | None = None):
    """Feed a run; return the EKF and, at each DVL time, (t, error of x y yaw, covariance of x y yaw, position)."""
    ekf = make_ekf()
    log = []
    for ev in stream if stream is not None else events(truth, duration, seed, outage):
        feed(ekf, ev)
        if ev[1] == "dvl":
            t = ekf.time - T0
            p, _, att, _ = truth.at(t)
            x = ekf.pose()
            e = np.array([x[0] - p[0], x[1] - p[1], float(wrap_angle(x[5] - att[2]))])
            log.append((t, e, ekf.covariance_xy_yaw(), np.array(x[:3])))
    return ekf, log


@pytest.mark.parametrize("yaw_rate", [0.0, 0.05], ids=["straight", "circle"])
def test_dead_reckoning_is_accurate_and_consistent(yaw_rate: float) -> None:
    nees = []
    for seed in range(2):
        ekf, log = run(Truth(math.radians(30), yaw_rate), 120.0, seed)
        final = np.linalg.norm(log[-1][1][:2])
        assert final < 0.01 * 120 * SPEED, final  # under 1% of the distance travelled
        assert abs(ekf.pose()[2] + DEPTH) < 0.1 and abs(ekf.pose()[3] - ROLL) < 0.01
        nees += [float(e @ np.linalg.solve(c, e)) for _, e, c, _ in log[50:]]
        assert ekf.stats.dvl_updates == len(log) and ekf.stats.dvl_rejected == 0
    nees = np.asarray(nees)
    # 3-dof NEES: mean near 3 for a consistent filter, few beyond the 99% bound of 11.34
    assert 0.3 < nees.mean() < 6.0, nees.mean()
    assert np.mean(nees > 11.34) < 0.1


def test_lost_bottom_lock_grows_covariance_without_a_jump() -> None:
    truth = Truth(math.radians(-60), 0.0)
    ekf, log = run(truth, 150.0, 5, outage=(40.0, 100.0))
    t = np.array([r[0] for r in log])
    var_xy = np.array([np.trace(r[2][:2, :2]) for r in log])
    pos = np.array([r[3] for r in log])
    inside = (t >= 40.0) & (t < 100.0)
    assert np.all(np.diff(var_xy[inside]) > 0)
    assert var_xy[inside][-1] > 20 * var_xy[inside][0]
    steps = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1) / np.diff(t)
    reacquire = (t[1:] >= 100.0) & (t[1:] < 101.0)
    assert steps[~reacquire].max() < 1.5 * SPEED  # no jump at the loss or during it (DVL spacing 0.2 s)
    # on re-acquisition the velocity fix corrects the position through their correlation: within 1 sigma
    before, after = np.flatnonzero(inside)[-1], np.flatnonzero(t >= 101.0)[0]
    shift = np.linalg.norm(pos[after, :2] - pos[before, :2]) - SPEED * (t[after] - t[before])
    assert abs(shift) < math.sqrt(var_xy[before])
    assert ekf.stats.dvl_invalid == inside.sum()
    assert np.linalg.norm(log[-1][1][:2]) < 3.0
    after = t > 105.0
    assert var_xy[after][-1] < var_xy[inside][-1]  # velocity fixes are back; growth slows to the lock rate


def test_out_of_order_and_duplicate_inputs_are_dropped_or_applied_late() -> None:
    truth = Truth(0.5, 0.05)
    clean = events(truth, 60.0, 11)
    rng = np.random.default_rng(3)
    messy = []
    for ev in clean:
        messy.append(ev)
        if rng.random() < 0.1:
            messy.append(ev)  # duplicate
        if rng.random() < 0.02:
            messy.append((ev[0] - 5.0, *ev[1:]))  # far too old
    for i in range(0, len(messy) - 1, 7):  # swap neighbours: a sensor a little late
        messy[i], messy[i + 1] = messy[i + 1], messy[i]
    ekf_clean, log_clean = run(truth, 60.0, 11)
    ekf, log = run(truth, 60.0, 11, stream=messy)
    s = ekf.stats
    assert s.duplicates > 0 and s.out_of_order + s.stale > 0 and s.late_applied > 0
    assert np.all(np.isfinite(ekf.state)) and np.all(np.isfinite(ekf.covariance))
    assert np.linalg.norm(log[-1][1][:2]) < np.linalg.norm(log_clean[-1][1][:2]) + 0.3
    t_last = ekf.time
    ekf.update_depth(t_last, DEPTH)
    p, x = ekf.covariance, ekf.state
    assert not ekf.update_depth(t_last, DEPTH)  # the same time again: dropped
    ekf.predict_to(t_last - 10.0)  # backwards: nothing happens
    assert ekf.time == t_last and np.array_equal(ekf.covariance, p) and np.array_equal(ekf.state, x)


def test_dvl_outlier_is_gated_and_inputs_before_attitude_wait() -> None:
    ekf = make_ekf()
    assert not ekf.update_dvl(T0, [1.0, 0.0, 0.0], True) and ekf.stats.dvl_before_attitude == 1
    for ev in events(Truth(0.0, 0.0), 20.0, 2):
        feed(ekf, ev)
    t = ekf.time + 0.2
    ekf.predict_to(t)  # the motion model turns the velocity with the heading; the rejected fix must not move it
    v = ekf.velocity()
    assert not ekf.update_dvl(t, [5.0, 5.0, 5.0], True) and ekf.stats.dvl_rejected == 1
    assert np.allclose(ekf.velocity(), v, atol=1e-9)
    assert not ekf.update_dvl(t + 0.2, [math.nan, 0, 0], True) and ekf.stats.non_finite == 1
    assert not ekf.update_attitude(t + 0.3, 0.0, math.inf, 0.0)


def test_ned_to_enu_attitude() -> None:
    r, p, y, w = attitude_ned_to_enu(0.1, 0.2, 0.0, [0.01, 0.02, 0.03])
    assert (r, p) == (0.1, -0.2) and y == pytest.approx(math.pi / 2) and w.tolist() == [0.01, -0.02, -0.03]
    assert attitude_ned_to_enu(0.0, 0.0, math.pi / 2)[2] == pytest.approx(0.0)  # heading east


def test_the_closed_form_jacobians_and_process_noise_match_numerical_ones_and_filterpy_s() -> None:
    from filterpy.common import Q_continuous_white_noise

    from onboard_auv.ekf import _jacobian, _propagate, _propagate_jacobian, body_rates_jacobian, white_noise_q

    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(size=12) * np.r_[[20.0] * 3, [1.5] * 3, [0.6, 0.6, 3.0], [0.4] * 3]
        dt = float(rng.uniform(0.001, 0.5))
        numerical = _jacobian(lambda xs, dt=dt: _propagate(xs, dt), x.reshape(-1, 1))
        np.testing.assert_allclose(_propagate_jacobian(x, dt), numerical, atol=1e-8)
        numerical = _jacobian(lambda xs: body_rates(xs[:, 6:9], xs[:, 9:12]), x.reshape(-1, 1))[:, 6:]
        np.testing.assert_allclose(body_rates_jacobian(x[6:9], x[9:12]), numerical, atol=1e-8)
        a, w = rng.uniform(0.01, 1.0, size=2)
        expected = np.zeros((12, 12))
        expected[:6, :6] = Q_continuous_white_noise(2, dt, a**2, block_size=3, order_by_dim=False)
        expected[6:, 6:] = Q_continuous_white_noise(2, dt, w**2, block_size=3, order_by_dim=False)
        np.testing.assert_allclose(white_noise_q(dt, a, w), expected, rtol=1e-12, atol=0)
