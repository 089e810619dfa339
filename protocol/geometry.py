"""Pose conventions shared by both halves: SE(2) arrays and 6-DoF sensor extrinsics.

Frames follow the recording contract: body x forward, y left, z up; world x east, y north, z up.
SE(2) poses are ``(x, y, theta)``; homogeneous matrices are 3x3 (SE(2)) or 4x4 (SE(3)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import ConfigError

FloatArray = NDArray[np.float64]
Pose2 = tuple[float, float, float]  # SE(2) (x, y, theta), metres and radians


def wrap_angle(a: float | FloatArray) -> float | FloatArray:
    """Wrap angles to [-pi, pi)."""
    return (
        (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
        if isinstance(a, np.ndarray)
        else (a + math.pi) % (2.0 * math.pi) - math.pi
    )


def euler_yaw_rate(roll_rad: float, pitch_rad: float, rate_flu: FloatArray) -> float:
    """The yaw rate (rad/s) of R = Rz(yaw) Ry(pitch) Rx(roll) given the body's FLU rates (p, q, r)."""
    _, q, r = (float(v) for v in np.asarray(rate_flu, dtype=np.float64).reshape(3))
    return (q * math.sin(roll_rad) + r * math.cos(roll_rad)) / max(math.cos(pitch_rad), 1e-6)


def se2_compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a * b for SE(2) poses given as (x, y, theta)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap_angle(a[2] + b[2])))


def se2_inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    """Inverse of an SE(2) pose (x, y, theta)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], float(wrap_angle(-a[2])))


def se2_between(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a^-1 * b: pose b expressed in the frame of pose a."""
    return se2_compose(se2_inverse(a), b)


def transform_points_2d(pose: tuple[float, float, float], pts: FloatArray) -> FloatArray:
    """Apply an SE(2) pose to an (N, 2) array of points."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    r = np.array([[c, -s], [s, c]], dtype=np.float64)
    return np.asarray(pts, dtype=np.float64) @ r.T + np.array([pose[0], pose[1]], dtype=np.float64)


def rpy_rows(cr: Any, sr: Any, cp: Any, sp: Any, cy: Any, sy: Any) -> tuple[tuple[Any, Any, Any], ...]:
    """The rows of R = Rz(yaw) Ry(pitch) Rx(roll) from the cosines and sines of roll, pitch and yaw (floats, or
    arrays for many rotations at once)."""
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def rotation_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """3x3 rotation R = Rz(yaw) Ry(pitch) Rx(roll) (body to parent)."""
    rows = rpy_rows(math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return np.array(rows, dtype=np.float64)


def rpy_from_rotation(r: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of R = Rz Ry Rx."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


@dataclass(frozen=True, slots=True)
class Extrinsic:
    """A sensor's pose in its robot's body frame (metres, radians), as in ``waterline.extrinsics``."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Extrinsic:
        """Parse ``"x y z roll pitch yaw"``."""
        parts = text.split()
        if len(parts) != 6:
            raise ConfigError(f"extrinsic {text!r}: want 6 numbers 'x y z roll pitch yaw'")
        try:
            return cls(*(float(p) for p in parts))
        except ValueError as e:
            raise ConfigError(f"extrinsic {text!r}: {e}") from None

    def format(self) -> str:
        """The contract's text form, full precision."""
        return " ".join(repr(float(v)) for v in (self.x, self.y, self.z, self.roll, self.pitch, self.yaw))

    def rotation(self) -> FloatArray:
        return rotation_rpy(self.roll, self.pitch, self.yaw)

    def matrix(self) -> FloatArray:
        """4x4 homogeneous sensor-to-body transform."""
        m = np.eye(4)
        m[:3, :3] = self.rotation()
        m[:3, 3] = (self.x, self.y, self.z)
        return m

    def apply(self, pts: FloatArray) -> FloatArray:
        """Sensor-frame (N, 3) points to the body frame."""
        return np.asarray(pts, dtype=np.float64) @ self.rotation().T + np.array([self.x, self.y, self.z], dtype=np.float64)
