"""Plain DVL + attitude dead reckoning: the reference the EKF's trajectory is held to.

Each bottom-track velocity (DVL axes) is taken to the body frame through the DVL's mount, its lever-arm
term removed (the DVL sees v + omega x r), rotated into the world by the full attitude interpolated at the
DVL's host receive time (slerp between VN-100 samples), and integrated with the trapezoidal rule. Without
bottom lock the last body-frame velocity is held (rotated by the current attitude). The horizontal part of
the result is the track; no filter, no tuning.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from drivers.source import RawMessage, RobotInfo
from onboard_auv.nav_inputs import dvl_velocity, imu_attitude
from protocol.errors import WaterlineError
from protocol.geometry import Extrinsic, FloatArray

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class NavRecords:
    """DVL and attitude inputs of one AUV as arrays, each stamped with its host receive time (s)."""

    dvl_t_s: FloatArray  # (M,)
    vel_dvl_mps: FloatArray  # (M, 3) DVL axes
    dvl_valid: BoolArray  # (M,)
    att_t_s: FloatArray  # (N,)
    rpy_rad: FloatArray  # (N, 3) body roll, pitch, yaw (ENU/FLU, R = Rz Ry Rx)
    rate_radps: FloatArray  # (N, 3) body angular rates (FLU); zeros where the IMU sent none


@dataclass(frozen=True, slots=True)
class DeadReckoning:
    """Positions (own frame, origin at the first usable DVL sample) at the DVL receive times."""

    t_s: FloatArray  # (K,)
    xyz_m: FloatArray  # (K, 3)


def nav_records(messages: Iterable[RawMessage], robot: str, info: RobotInfo, water_sound_speed_mps: float | None) -> NavRecords:
    """Decode ``robot``'s DVL and VN-100 units (through the pipeline's own decoders) into :class:`NavRecords`."""
    mount = info.extrinsic(robot, "imu")
    dvl_t, vel, valid, att_t, rpy, rate = [], [], [], [], [], []
    for msg in messages:
        if msg.robot != robot:
            continue
        t = msg.log_time * 1e-9
        if msg.channel == "dvl/raw":
            d = dvl_velocity(msg.data, water_sound_speed_mps)
            if d is not None:
                dvl_t.append(t)
                vel.append(d.vel_dvl_mps)
                valid.append(d.valid)
        elif msg.channel == "imu/raw":
            a = imu_attitude(msg.data, mount)
            if a is not None:
                att_t.append(t)
                rpy.append((a.roll, a.pitch, a.yaw))
                rate.append(np.zeros(3) if a.angular_rate is None else a.angular_rate)
    return NavRecords(
        np.asarray(dvl_t, dtype=np.float64),
        np.asarray(vel, dtype=np.float64).reshape(-1, 3),
        np.asarray(valid, dtype=bool),
        np.asarray(att_t, dtype=np.float64),
        np.asarray(rpy, dtype=np.float64).reshape(-1, 3),
        np.asarray(rate, dtype=np.float64).reshape(-1, 3),
    )


def _increasing(t: FloatArray) -> BoolArray:
    """Samples later than every one before them (a repeated or out-of-order time is dropped, as the EKF does)."""
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    return keep


def integrate(rec: NavRecords, dvl_extrinsic: Extrinsic) -> DeadReckoning:
    """Integrate the DVL velocities rotated by the attitude (module docstring). DVL samples outside the
    attitude's time span, and samples not later than their stream's previous one, are left out."""
    att = _increasing(rec.att_t_s)
    att_t, rpy, rate = rec.att_t_s[att], rec.rpy_rad[att], rec.rate_radps[att]
    if len(att_t) < 2:
        raise WaterlineError(f"dead reckoning needs at least two attitude samples, got {len(att_t)}")
    keep = _increasing(rec.dvl_t_s) & (rec.dvl_t_s >= att_t[0]) & (rec.dvl_t_s <= att_t[-1])
    t = rec.dvl_t_s[keep]
    if len(t) == 0:
        return DeadReckoning(t, np.zeros((0, 3)))
    rot = Slerp(att_t, Rotation.from_euler("ZYX", rpy[:, ::-1]))(t).as_matrix()
    omega = np.column_stack([np.interp(t, att_t, rate[:, i]) for i in range(3)])
    lever = np.array([dvl_extrinsic.x, dvl_extrinsic.y, dvl_extrinsic.z])
    v_body = rec.vel_dvl_mps[keep] @ dvl_extrinsic.rotation().T - np.cross(omega, lever)
    valid = rec.dvl_valid[keep]
    held = np.maximum.accumulate(np.where(valid, np.arange(len(t)), -1))  # index of the last valid sample
    v_body = np.where((held >= 0)[:, None], v_body[np.maximum(held, 0)], 0.0)
    v_world = np.einsum("nij,nj->ni", rot, v_body)
    steps = 0.5 * (v_world[1:] + v_world[:-1]) * np.diff(t)[:, None]
    return DeadReckoning(t, np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)]))
