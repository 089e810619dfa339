"""Raw DVL and VN-100 units as dead-reckoning inputs: DVL-frame velocity over ground, body attitude and rates.

The one place where navigation bytes become numbers in the body conventions (ENU world, FLU body), shared by
the EKF's pipeline and the plain integration it is checked against. Times are not read here: the caller
stamps every input with the host's receive time, never with a clock inside the bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers import nortek, vectornav
from protocol.geometry import Extrinsic, FloatArray


@dataclass(frozen=True, slots=True)
class DvlVelocity:
    """One bottom-track velocity: vehicle over ground in the DVL's axes (m/s), lock flag, sound speed used."""

    vel_dvl_mps: FloatArray  # (3,)
    valid: bool
    sound_speed_used_mps: float | None  # what the DVL computed the velocity with, if the record says


def sound_speed_scale(used_mps: float | None, water_mps: float | None) -> float:
    """Factor correcting a Doppler velocity computed with ``used_mps`` to the water's sound speed ``water_mps``.

    A piston-transducer DVL's velocity is proportional to the sound speed it assumes (the beam angles are
    fixed), so v_true = v_reported * c_water / c_used. 1 when either speed is unknown.
    """
    if water_mps is None or used_mps is None or not used_mps > 0.0:
        return 1.0
    return water_mps / used_mps


def dvl_velocity(data: bytes, water_sound_speed_mps: float | None) -> DvlVelocity | None:
    """The bottom-track velocity in one Nortek unit (DF21 or $PNORBT6-9), sound-speed corrected; None otherwise
    (water track, other records, bad bytes)."""
    rec = nortek.decode_unit(data)
    if (
        not isinstance(rec, nortek.BottomTrack | nortek.PnorVelocity)
        or rec.kind == "water_track"
        or rec.kind.startswith("PNORWT")
    ):
        return None  # water track is velocity through the water, not over ground
    used = rec.sound_speed
    valid = bool(rec.valid)
    vel = np.asarray(rec.vel_xyz, dtype=np.float64)
    if valid:
        vel = vel * sound_speed_scale(used, water_sound_speed_mps)
    return DvlVelocity(vel, valid, None if used is None else float(used))


def imu_attitude(data: bytes, mount: Extrinsic) -> vectornav.Attitude | None:
    """The vehicle body's attitude and body rates from one VN-100 unit mounted at ``mount``; None if it has none."""
    rec = vectornav.decode_unit(data)
    att = vectornav.attitude_from(rec) if rec is not None else None
    return None if att is None else vectornav.body_attitude(att, mount)
