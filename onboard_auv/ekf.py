"""The AUV's dead-reckoning EKF (filterpy): DVL bottom-track velocity, IMU attitude and rates, depth.

State (12): world position x y z, world velocity vx vy vz, Euler angles roll pitch yaw (R = Rz Ry Rx, body
x forward y left z up, world x east y north z up), and the Euler-angle rates. The motion model is a free
particle whose velocity is constant relative to the heading (a vehicle goes where it points): over a step
the attitude advances by its rates and the world velocity turns about the vertical with the heading,
``v' = Rz(yaw_rate dt) v``, the position advancing by the mean of the two; white acceleration noise drives
velocity and angular rate. Roll and pitch wobble do not turn the velocity. With bottom lock this differs from
a constant world velocity only by the turn; without lock it keeps the vehicle on its turn instead of
sending it straight. The DVL measurement is ``v_dvl = R_dvl^T (R(rpy)^T v_world + omega_body x
r_dvl)``; its Jacobian (numerical, central differences) and the motion model's (closed form, as is the
attitude-and-rates measurement's) couple heading uncertainty into the position.

The AUV's own frame starts at its first pose: x and y at the origin, z at the first depth reading (the depth
sensor fixes z outright, as the first attitude fixes the attitude).

Inputs are plain values in these frames (convert NED/FRD sensors first, e.g. with ``attitude_ned_to_enu``):
``v_dvl`` is the vehicle's velocity over ground expressed in the DVL's own axes; attitude is ENU/FLU; depth
is positive down (z = -depth).

Time handling: the first input sets the filter time. Each input predicts the filter to its time, then
updates. An input older than the filter time by at most ``max_lag_s`` (another sensor advanced the filter)
is applied at the filter time without predicting backwards; an older one is dropped (``stats.stale``). A
time not after the previous input of the same sensor is dropped: equal is ``stats.duplicates``, earlier is
``stats.out_of_order`` (applying a measurement twice would shrink the covariance for nothing).

Lost bottom lock (``valid=False``) only predicts: the velocity keeps its last estimate relative to the
heading (turning with it), the covariance grows with the process noise, the pose moves on smoothly. DVL
updates before the first attitude are dropped (``stats.dvl_before_attitude``), since the velocity cannot be
rotated into the world without a heading. ``ready`` says when attitude, depth and a DVL velocity have all
been applied (before that the pose is a guess, and the pipeline sends no keyframe).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike

from onboard_auv.ekf_config import EkfConfig
from protocol.errors import ConfigError
from protocol.geometry import Extrinsic, FloatArray, rpy_rows, wrap_angle

POS, VEL, ATT, RATE = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
_XY_YAW = [0, 1, 8]
_POS_AXES, _ATT_AXES = np.arange(0, 3), np.arange(6, 9)  # each followed by its rate, three indexes on


def body_rates(att: ArrayLike, euler_rates: ArrayLike) -> FloatArray:
    """Body angular rates (p, q, r) of Euler-angle rates for R = Rz(yaw) Ry(pitch) Rx(roll); (..., 3) arrays."""
    a, e = np.asarray(att, dtype=np.float64), np.asarray(euler_rates, dtype=np.float64)
    sr, cr, sp, cp = np.sin(a[..., 0]), np.cos(a[..., 0]), np.sin(a[..., 1]), np.cos(a[..., 1])
    dr, dp, dy = e[..., 0], e[..., 1], e[..., 2]
    rates: FloatArray = np.stack([dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy], axis=-1)
    return rates


def _rotations(att: FloatArray) -> FloatArray:
    """(n, 3, 3) body-to-world rotations of (n, 3) roll, pitch, yaw (R = Rz Ry Rx, ``rotation_rpy`` of each row)."""
    c, s = np.cos(att), np.sin(att)
    r = np.empty((len(att), 3, 3))
    for i, row in enumerate(rpy_rows(c[:, 0], s[:, 0], c[:, 1], s[:, 1], c[:, 2], s[:, 2])):
        for j, value in enumerate(row):
            r[:, i, j] = value
    return r


def attitude_ned_to_enu(
    roll: float, pitch: float, yaw: float, rates: ArrayLike | None = None
) -> tuple[float, float, float, FloatArray | None]:
    """An NED/FRD attitude (VN-100: yaw = heading clockwise from north) as ENU/FLU roll, pitch, yaw, rates."""
    r = None if rates is None else np.asarray(rates, dtype=np.float64) * np.array([1.0, -1.0, -1.0])
    return roll, -pitch, float(wrap_angle(math.pi / 2 - yaw)), r


Measurement = Callable[[FloatArray], FloatArray]  # (n, 12) states -> (n, m) predicted measurements


def _jacobian(h: Measurement, x: FloatArray, eps: float = 1e-6) -> FloatArray:
    """Central-difference Jacobian of h at the state x, all perturbations in one batched call."""
    d = np.eye(x.size) * eps
    y = h(np.concatenate([x.reshape(1, -1) + d, x.reshape(1, -1) - d]))
    return (y[: x.size] - y[x.size :]).T / (2 * eps)


def body_rates_jacobian(att: FloatArray, euler_rates: FloatArray) -> FloatArray:
    """(3, 6) derivative of ``body_rates`` by (roll, pitch, yaw, roll rate, pitch rate, yaw rate) at one state."""
    sr, cr, sp, cp = math.sin(att[0]), math.cos(att[0]), math.sin(att[1]), math.cos(att[1])
    _, dp, dy = euler_rates
    return np.array(
        [
            [0.0, -cp * dy, 0.0, 1.0, 0.0, -sp],
            [-sr * dp + cr * cp * dy, -sr * sp * dy, 0.0, 0.0, cr, sr * cp],
            [-cr * dp - sr * cp * dy, -cr * sp * dy, 0.0, 0.0, -sr, cr * cp],
        ]
    )


def _propagate(x: FloatArray, dt: float) -> FloatArray:
    """The motion model over dt on (n, 12) states: attitude by its rates, velocity turning with the heading."""
    out = x.copy()
    out[:, ATT] = x[:, ATT] + x[:, RATE] * dt
    turn = x[:, 11] * dt  # heading change: the velocity turns with it about the vertical
    c, s = np.cos(turn), np.sin(turn)
    out[:, 3], out[:, 4] = c * x[:, 3] - s * x[:, 4], s * x[:, 3] + c * x[:, 4]
    out[:, POS] = x[:, POS] + 0.5 * (x[:, VEL] + out[:, VEL]) * dt
    return out


def _propagate_jacobian(x: FloatArray, dt: float) -> FloatArray:
    """(12, 12) derivative of ``_propagate`` by the state, at the state ``x`` (12,)."""
    f = np.eye(12)
    f[ATT, RATE] = np.eye(3) * dt
    c, s = math.cos(x[11] * dt), math.sin(x[11] * dt)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    d_turn = np.array([-s * x[3] - c * x[4], c * x[3] - s * x[4], 0.0]) * dt  # the turned velocity by the yaw rate
    f[VEL, VEL] = turn
    f[VEL, 11] = d_turn
    f[POS, VEL] = 0.5 * dt * (np.eye(3) + turn)
    f[POS, 11] = 0.5 * dt * d_turn
    return f


def white_noise_q(dt: float, accel_noise: float, angular_accel_noise: float) -> FloatArray:
    """(12, 12) process noise of white acceleration (position, velocity) and white angular acceleration (attitude,
    rates) over ``dt`` s, each axis's (value, rate) pair the continuous white-noise model's
    ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``."""
    q = np.zeros((12, 12))
    for values, density in ((_POS_AXES, accel_noise**2), (_ATT_AXES, angular_accel_noise**2)):
        rates = values + 3
        q[values, values] = density * dt**3 / 3.0
        q[values, rates] = q[rates, values] = density * dt**2 / 2.0
        q[rates, rates] = density * dt
    return q


@dataclass(slots=True)
class EkfStats:
    """Inputs applied and dropped, by kind."""

    predictions: int = 0
    dvl_updates: int = 0
    dvl_invalid: int = 0  # no bottom lock: predicted only
    dvl_rejected: int = 0  # failed the chi^2 gate
    dvl_before_attitude: int = 0
    attitude_updates: int = 0
    depth_updates: int = 0
    late_applied: int = 0  # older than the filter time but within max_lag_s: applied at the filter time
    stale: int = 0  # older than the filter time by more than max_lag_s: dropped
    duplicates: int = 0  # same time as the sensor's previous input: dropped
    out_of_order: int = 0  # earlier than the sensor's previous input: dropped
    non_finite: int = 0  # NaN or infinite input: dropped

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class AuvEkf:
    """DVL + IMU + depth dead reckoning in the AUV's own frame (origin at its start)."""

    def __init__(
        self,
        cfg: EkfConfig,
        dvl_extrinsic: Extrinsic = Extrinsic(),
        depth_extrinsic: Extrinsic = Extrinsic(),
        initial_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        if not isinstance(dvl_extrinsic, Extrinsic) or not isinstance(depth_extrinsic, Extrinsic):
            raise ConfigError("AuvEkf needs Extrinsic objects for the DVL and depth sensor")
        self.cfg = cfg
        self.stats = EkfStats()
        self._r_dvl_t = dvl_extrinsic.rotation().T
        lx, ly, lz = dvl_extrinsic.x, dvl_extrinsic.y, dvl_extrinsic.z
        self._lever_skew = np.array([[0.0, -lz, ly], [lz, 0.0, -lx], [-ly, lx, 0.0]], dtype=np.float64)  # w @ this = w x lever
        self._lever_depth = np.array([depth_extrinsic.x, depth_extrinsic.y, depth_extrinsic.z], dtype=np.float64)
        f = ExtendedKalmanFilter(dim_x=12, dim_z=3)
        f.x[POS, 0] = initial_position
        f.P = np.diag([cfg.initial_position_std_m**2] * 3 + [cfg.initial_velocity_std_mps**2] * 3 + [math.pi**2] * 3 + [1.0] * 3)
        self._f = f
        self._t: float | None = None
        self._last: dict[str, float] = {}
        self._attitude_known = False
        self._depth_known = False
        self._dvl_rejects = 0

    # ---- state --------------------------------------------------------------------------------------

    @property
    def time(self) -> float | None:
        """Filter time (s), None before the first input."""
        return self._t

    @property
    def ready(self) -> bool:
        """True once attitude, depth and a DVL velocity have been applied: before that the pose is a guess."""
        return self._attitude_known and self._depth_known and self.stats.dvl_updates > 0

    def _x(self) -> FloatArray:
        """The filter's state as a 12-vector (a view)."""
        x: FloatArray = self._f.x.reshape(-1)
        return x

    def _p(self) -> FloatArray:
        """The filter's 12 x 12 covariance (the array itself)."""
        p: FloatArray = self._f.P
        return p

    @property
    def state(self) -> FloatArray:
        """The 12-vector (copy)."""
        return self._x().copy()

    @property
    def covariance(self) -> FloatArray:
        """The 12 x 12 covariance (copy)."""
        return self._p().copy()

    def pose(self) -> tuple[float, float, float, float, float, float]:
        """(x, y, z, roll, pitch, yaw) at the filter time."""
        x = self._x()
        (px, py, pz), (roll, pitch, yaw) = x[POS], x[ATT]
        return float(px), float(py), float(pz), float(roll), float(pitch), float(yaw)

    def velocity(self) -> FloatArray:
        """World-frame velocity (m/s)."""
        return self._x()[VEL].copy()

    def covariance_xy_yaw(self) -> FloatArray:
        """3 x 3 covariance of (x, y, yaw)."""
        return self._p()[np.ix_(_XY_YAW, _XY_YAW)].copy()

    # ---- time ---------------------------------------------------------------------------------------

    def predict_to(self, t: float) -> None:
        """Propagate to time t (s); a time not after the filter time does nothing."""
        if self._t is None:
            self._t = float(t)
            return
        dt = float(t) - self._t
        if not dt > 0.0:
            return
        f = self._f
        F = _propagate_jacobian(f.x.reshape(-1), dt)
        f.x = _propagate(f.x.reshape(1, -1), dt).reshape(-1, 1)
        f.P = F @ f.P @ F.T + white_noise_q(dt, self.cfg.accel_noise, self.cfg.angular_accel_noise)
        self._wrap()
        self._t = float(t)
        self.stats.predictions += 1

    def _admit(self, sensor: str, t: float) -> bool:
        """Apply the time rules of the module docstring; True if the input is to be used (filter at its time)."""
        t = float(t)
        last = self._last.get(sensor)
        if last is not None and t <= last:
            if t == last:
                self.stats.duplicates += 1
            else:
                self.stats.out_of_order += 1
            return False
        if self._t is not None and t < self._t:
            if t < self._t - self.cfg.max_lag_s:
                self.stats.stale += 1
                return False
            self.stats.late_applied += 1
        self._last[sensor] = t
        self.predict_to(t)
        return True

    def _wrap(self) -> None:
        self._f.x[ATT, 0] = wrap_angle(self._f.x[ATT, 0])

    def _update(
        self, z: FloatArray, h: Measurement, r: FloatArray, angles: slice | None = None, hj: FloatArray | None = None
    ) -> None:
        """filterpy EKF update with z, h and its noise r; ``angles`` rows of the residual are wrapped."""

        def residual(a: FloatArray, b: FloatArray) -> FloatArray:
            y = a - b
            if angles is not None:
                y[angles] = wrap_angle(y[angles])
            return y

        hj = _jacobian(h, self._f.x) if hj is None else hj
        self._f.update(z.reshape(-1, 1), lambda _: hj, lambda x: h(x.reshape(1, -1)).reshape(-1, 1), R=r, residual=residual)
        self._wrap()

    # ---- measurements -------------------------------------------------------------------------------

    def _h_dvl(self, x: FloatArray) -> FloatArray:
        v_body: FloatArray = np.einsum("nji,nj->ni", _rotations(x[:, ATT]), x[:, VEL])
        return (v_body + body_rates(x[:, ATT], x[:, RATE]) @ self._lever_skew) @ self._r_dvl_t.T

    def update_dvl(self, t: float, v_dvl: ArrayLike, valid: bool) -> bool:
        """Bottom-track velocity (vehicle over ground, DVL axes, m/s); ``valid=False`` (no lock) only predicts.

        Returns whether the velocity was applied.
        """
        v = np.asarray(v_dvl, dtype=np.float64).reshape(-1)
        if valid and (v.size != 3 or not np.all(np.isfinite(v))):
            self.stats.non_finite += 1
            valid = False
        if not self._admit("dvl", t):
            return False
        if not valid:
            self.stats.dvl_invalid += 1
            return False
        if not self._attitude_known:
            self.stats.dvl_before_attitude += 1
            return False
        r = np.eye(3) * self.cfg.dvl_noise_mps**2
        hj = _jacobian(self._h_dvl, self._f.x)
        if self.cfg.dvl_gate_chi2 is not None and self._dvl_rejects < self.cfg.dvl_gate_max_rejects:
            y = v - self._h_dvl(self._f.x.reshape(1, -1))[0]
            s = hj @ self._f.P @ hj.T + r
            if float(y @ np.linalg.solve(s, y)) > self.cfg.dvl_gate_chi2:
                self._dvl_rejects += 1
                self.stats.dvl_rejected += 1
                return False
        self._dvl_rejects = 0
        self._update(v, self._h_dvl, r, hj=hj)
        self.stats.dvl_updates += 1
        return True

    def update_attitude(self, t: float, roll: float, pitch: float, yaw: float, rates: ArrayLike | None = None) -> bool:
        """IMU attitude (ENU/FLU, rad) and optionally body angular rates (p, q, r, rad/s). Returns whether applied."""
        att = np.array([roll, pitch, yaw], dtype=np.float64)
        w = None if rates is None else np.asarray(rates, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(att)) or (w is not None and (w.size != 3 or not np.all(np.isfinite(w)))):
            self.stats.non_finite += 1
            return False
        if not self._admit("attitude", t):
            return False
        c = self.cfg
        if not self._attitude_known:  # first fix: take it as is instead of linearising around a random heading
            self._f.x[ATT, 0] = wrap_angle(att)
            self._f.P[ATT, :] = self._f.P[:, ATT] = 0.0
            self._f.P[ATT, ATT] = np.diag([c.roll_pitch_noise_rad**2] * 2 + [c.yaw_noise_rad**2])
            self._attitude_known = True
        att_var = [c.roll_pitch_noise_rad**2] * 2 + [c.yaw_noise_rad**2]
        hj = np.zeros((3 if w is None else 6, 12))
        hj[:3, ATT] = np.eye(3)
        if w is None:
            self._update(att, lambda x: x[:, ATT], np.diag(att_var), angles=slice(0, 3), hj=hj)
        else:
            x = self._x()
            hj[3:, 6:] = body_rates_jacobian(x[ATT], x[RATE])
            self._update(
                np.concatenate([att, w]),
                lambda x: np.concatenate([x[:, ATT], body_rates(x[:, ATT], x[:, RATE])], axis=1),
                np.diag(att_var + [c.rate_noise_radps**2] * 3),
                angles=slice(0, 3),
                hj=hj,
            )
        self.stats.attitude_updates += 1
        return True

    def update_depth(self, t: float, depth: float) -> bool:
        """Depth of the pressure sensor, m, positive down. Returns whether applied."""
        if not math.isfinite(depth):
            self.stats.non_finite += 1
            return False
        if not self._admit("depth", t):
            return False

        def h(x: FloatArray) -> FloatArray:
            return -(x[:, 2:3] + _rotations(x[:, ATT])[:, 2, :] @ self._lever_depth[:, None])

        if not self._depth_known:  # first fix: z is the sensor's depth, not the start's guess
            f = self._f
            f.x[2, 0] -= depth - float(h(f.x.reshape(1, -1))[0, 0])
            f.P[2, :] = f.P[:, 2] = 0.0
            f.P[2, 2] = self.cfg.depth_noise_m**2
            self._depth_known = True
        self._update(np.array([depth]), h, np.array([[self.cfg.depth_noise_m**2]]))
        self.stats.depth_updates += 1
        return True
