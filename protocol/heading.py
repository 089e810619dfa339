"""A vehicle's heading: the gyro's integrated yaw rate, held to the compass over a long time constant.

The AUV's EKF is given this heading; the USV's LiDAR odometry takes its keyframe steps' heading change from it
(``onboard_usv.gyro_heading``).

A magnetic heading is off by degrees for tens of metres next to steel (hulls, sheet pile), and an IMU's own
heading output wanders; the gyro's integrated yaw rate drifts only with its bias (a VN-100: ~10 deg/h in run).
``CompassGyroHeading`` is the complementary filter of the two, with the gyro's bias estimated (a
proportional-integral loop, critically damped): the heading integrates the gyro's yaw rate less the bias
estimate and is pulled toward the compass at 1 / ``time_constant_s``; the bias estimate integrates the same
difference at 1 / (4 ``time_constant_s``^2). Over times shorter than the time constant the heading turns as the
gyro does, so a sonar submap spanning minutes of track is not bent by the magnetic field it passes; over longer
ones it is the compass's mean, and a constant gyro bias leaves no lasting error. A sample without rates, one
after a gap in the samples longer than ``max_gap_s``, or ``restart`` restarts the heading at the compass (the
bias estimate is kept: a gap does not change the gyro).
"""

from __future__ import annotations

import math

from protocol.geometry import FloatArray, euler_yaw_rate, wrap_angle


class CompassGyroHeading:
    """``update`` with each IMU sample (host time, attitude, body rates) returns the filtered yaw (rad)."""

    def __init__(self, time_constant_s: float, max_gap_s: float) -> None:
        if not time_constant_s > 0.0 or not max_gap_s > 0.0:
            raise ValueError(f"time constant and gap must be positive, got {time_constant_s}, {max_gap_s}")
        self.time_constant_s = time_constant_s
        self.max_gap_s = max_gap_s
        self._t: float | None = None
        self._rate = 0.0
        self._yaw = 0.0
        self.bias_radps = 0.0  # the gyro's yaw-rate bias as estimated
        self.restarts = 0

    @property
    def yaw_rate_radps(self) -> float:
        """The yaw rate about the world vertical (rad/s) of the last sample with rates, bias not removed."""
        return self._rate

    def restart(self) -> None:
        """Start again at the next sample's compass (a jump of the IMU's heading, which the pipeline follows)."""
        if self._t is not None:
            self._t = None
            self.restarts += 1

    def update(self, t_s: float, roll_rad: float, pitch_rad: float, compass_yaw_rad: float, rate_flu: FloatArray | None) -> float:
        if self._t is not None and t_s <= self._t:
            return self._yaw  # not later: the integral only moves forward
        if rate_flu is None:
            self._t = None  # the next sample with rates starts again at the compass
            return float(wrap_angle(compass_yaw_rad))
        rate = euler_yaw_rate(roll_rad, pitch_rad, rate_flu)
        if self._t is None or t_s - self._t > self.max_gap_s:
            self.restarts += self._t is not None
            self._t, self._rate, self._yaw = t_s, rate, float(wrap_angle(compass_yaw_rad))
            return self._yaw
        dt = t_s - self._t
        predicted = self._yaw + (0.5 * (rate + self._rate) - self.bias_radps) * dt
        error = float(wrap_angle(compass_yaw_rad - predicted))
        self._yaw = float(wrap_angle(predicted - math.expm1(-dt / self.time_constant_s) * error))
        self.bias_radps -= error * dt / (4.0 * self.time_constant_s**2)
        self._t, self._rate = t_s, rate
        return self._yaw
