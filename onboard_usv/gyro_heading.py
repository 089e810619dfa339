"""Gyro-aided heading for the USV's LiDAR odometry.

The IMU's angular rates, integrated, give the heading change between two keyframes with an error that grows
only with the gyro's bias over that interval (a VN-100: ~10 deg/h in run), while a LiDAR odometry's heading
error accumulates per keyframe and grows fastest where the scene is poor (one straight seawall, open water,
moving hulls). ``GyroYaw`` integrates the yaw rate of the levelled body through the gyro-compass filter the
AUVs' heading uses (``protocol.heading``): with a time constant it is held to the compass and the gyro's bias is
learned (a bias left in the integral turns every keyframe step the same way); without one it is the rates'
integral alone. ``fuse_step`` combines a keyframe step of LiDAR odometry with that heading change for the step
by their variances.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

from protocol.geometry import FloatArray, Pose2, wrap_angle
from protocol.heading import CompassGyroHeading


class GyroYaw:
    """``feed`` body attitude, compass yaw and FLU rates (rad/s) at host times (s); ``angle_at(t)`` is the yaw
    (rad) of the body about the world vertical at time t, integrated from the rates held to the compass over
    ``compass_time_constant_s`` (None: the rates alone), and the run it belongs to. A gap longer than
    ``max_gap_s`` between rate samples starts a new run (runs are numbered by the gaps before them, ``gaps``):
    angles of different runs are not comparable. The last ``history`` samples are held for interpolation."""

    def __init__(self, max_gap_s: float, compass_time_constant_s: float | None = None, history: int = 2048) -> None:
        self.max_gap_s = max_gap_s
        self.filter = CompassGyroHeading(compass_time_constant_s or math.inf, max_gap_s)
        self._samples: deque[tuple[float, float, float, int]] = deque(maxlen=history)  # t, angle, yaw rate, run
        self._yaw = 0.0  # the filter's last (wrapped) yaw

    @property
    def gaps(self) -> int:
        """Gaps longer than ``max_gap_s`` so far: each restarted the filter at the compass."""
        return self.filter.restarts

    def feed(self, t_s: float, roll_rad: float, pitch_rad: float, compass_yaw_rad: float, rate_flu: FloatArray) -> None:
        if self._samples and t_s <= self._samples[-1][0]:
            return  # out of order or repeated: the integral only moves forward
        last, self._yaw = self._yaw, self.filter.update(t_s, roll_rad, pitch_rad, compass_yaw_rad, rate_flu)
        angle = 0.0
        if self._samples:
            _, angle, _, run = self._samples[-1]
            if run == self.gaps:  # else the filter started again at the compass after a gap: a new run
                angle += float(wrap_angle(self._yaw - last))
        self._samples.append((t_s, angle, self.filter.yaw_rate_radps, self.gaps))

    def angle_at(self, t_s: float) -> tuple[float, int] | None:
        """(integrated yaw, run) at ``t_s``: interpolated between held samples of one run, or extrapolated by the
        last rate up to ``max_gap_s`` past the last sample; None outside that or across a gap."""
        if not self._samples or t_s < self._samples[0][0]:
            return None
        t1, a1, w1, run1 = self._samples[-1]
        if t_s >= t1:
            return (a1 + w1 * (t_s - t1), run1) if t_s - t1 <= self.max_gap_s else None
        times = [s[0] for s in self._samples]
        k = bisect.bisect_right(times, t_s)
        (ta, aa, _, ra), (tb, ab, _, rb) = self._samples[k - 1], self._samples[k]
        if ra != rb:
            return None
        return aa + (ab - aa) * (t_s - ta) / (tb - ta), ra


def fuse_step(step: Pose2, gyro_dyaw_rad: float, odometry_sigma_rad: float, gyro_sigma_rad: float) -> tuple[Pose2, float]:
    """A keyframe step (x, y, theta in the previous keyframe's frame) whose rotation is the variance-weighted
    mean of the odometry's and the gyro's heading change, and that rotation's sigma (rad); its translation is the
    odometry's."""
    vo, vg = odometry_sigma_rad**2, gyro_sigma_rad**2
    w = vo / (vo + vg)  # the gyro's weight
    innovation = float(wrap_angle(gyro_dyaw_rad - step[2]))
    return (step[0], step[1], float(wrap_angle(step[2] + w * innovation))), math.sqrt(vo * vg / (vo + vg))
