"""The gyro-compass heading filter: the gyro over short times, the compass's mean over long ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.geometry import wrap_angle
from protocol.heading import CompassGyroHeading

RATE_HZ = 40.0


def run(
    duration_s: float,
    time_constant_s: float,
    yaw_rate_radps: float = 0.0,
    disturbance_rad: float = 0.0,
    period_s: float = 100.0,
    gyro_bias_radps: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, CompassGyroHeading]:
    """(times, filtered heading errors, compass errors, the filter) of a level run turning at a constant rate."""
    rng = np.random.default_rng(seed)
    f = CompassGyroHeading(time_constant_s, 0.5)
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    true = 0.4 + yaw_rate_radps * t
    compass = true + disturbance_rad * np.sin(2 * math.pi * t / period_s) + rng.normal(0.0, math.radians(0.2), len(t))
    out = np.array(
        [
            f.update(
                float(ti),
                0.0,
                0.0,
                float(wrap_angle(ci)),
                np.array([0.0, 0.0, yaw_rate_radps + gyro_bias_radps]) + rng.normal(0.0, 0.002, 3),
            )
            for ti, ci in zip(t, compass, strict=True)
        ]
    )
    return t, np.asarray(wrap_angle(out - true)), compass - true, f


def test_a_slow_magnetic_disturbance_is_left_out_of_the_heading() -> None:
    _, err, compass_err, _ = run(400.0, 600.0, disturbance_rad=math.radians(8.0))
    rms, compass_rms = (float(np.sqrt(np.mean(np.square(e)))) for e in (err, compass_err))
    assert compass_rms > math.radians(5.0)
    assert rms < 0.25 * compass_rms, (math.degrees(rms), math.degrees(compass_rms))


def test_the_heading_turns_with_the_gyro_through_the_wrap() -> None:
    _, err, _, _ = run(120.0, 600.0, yaw_rate_radps=0.2)  # more than three full turns
    assert np.abs(err).max() < math.radians(1.0)  # a jump at +-pi would be an error of a turn


def test_a_gyro_bias_is_learned_and_leaves_no_lasting_error() -> None:
    bias, tau = 2e-4, 60.0
    _, e, _, f = run(20 * tau, tau, gyro_bias_radps=bias, seed=1)
    assert abs(np.mean(e[: int(2 * tau * RATE_HZ)])) > 0.2 * bias * tau  # it takes a while to learn ...
    assert abs(np.mean(e[-int(5 * tau * RATE_HZ) :])) < 0.1 * bias * tau  # ... then it is gone
    assert f.bias_radps == pytest.approx(bias, rel=0.1)


def test_without_rates_or_after_a_gap_the_heading_is_the_compass() -> None:
    f = CompassGyroHeading(600.0, 0.5)
    assert f.update(0.0, 0.0, 0.0, 1.0, None) == pytest.approx(1.0)
    assert f.update(0.1, 0.0, 0.0, 1.1, None) == pytest.approx(1.1)  # no rates: nothing to integrate
    spin = np.array([0.0, 0.0, 0.5])
    assert f.update(0.2, 0.0, 0.0, 1.2, spin) == pytest.approx(1.2)  # the first rates start at the compass
    assert f.update(0.3, 0.0, 0.0, 1.2, spin) == pytest.approx(1.25, abs=1e-3)  # then the gyro: +0.05 rad
    assert f.update(0.25, 0.0, 0.0, 3.0, spin) == pytest.approx(1.25, abs=1e-3)  # earlier sample: unchanged
    assert f.restarts == 0
    assert f.update(2.0, 0.0, 0.0, -0.7, spin) == pytest.approx(-0.7)  # a 1.7 s gap restarts at the compass
    assert f.restarts == 1
    f.restart()
    assert f.update(2.1, 0.0, 0.0, 2.5, spin) == pytest.approx(2.5) and f.restarts == 2
    with pytest.raises(ValueError):
        CompassGyroHeading(0.0, 0.5)
