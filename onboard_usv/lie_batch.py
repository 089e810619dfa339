"""Batched SE(2) / SE(3) on numpy arrays of homogeneous matrices, in GTSAM's tangent conventions.

GTSAM orders the SE(2) tangent as (vx, vy, omega) and the SE(3) tangent as (omega, v); perturbations are on the
right (``T * Exp(xi)``), and ``Ad(T)`` maps a right perturbation to a left one (``T Exp(xi) = Exp(Ad(T) xi) T``).
Every function takes arrays of shape ``(..., m, m)`` and works elementwise over the leading axes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from protocol.geometry import FloatArray

_SMALL = 1e-8


def _inverse(t: FloatArray) -> FloatArray:
    m = t.shape[-1]
    r_t = np.swapaxes(t[..., : m - 1, : m - 1], -1, -2)
    out = np.zeros_like(t)
    out[..., : m - 1, : m - 1] = r_t
    out[..., : m - 1, m - 1] = -np.einsum("...ij,...j->...i", r_t, t[..., : m - 1, m - 1])
    out[..., m - 1, m - 1] = 1.0
    return out


def _se2_adjoint(t: FloatArray) -> FloatArray:
    out = np.zeros(t.shape[:-2] + (3, 3))
    out[..., :2, :2] = t[..., :2, :2]
    out[..., 0, 2] = t[..., 1, 2]
    out[..., 1, 2] = -t[..., 0, 2]
    out[..., 2, 2] = 1.0
    return out


def _se2_log(t: FloatArray) -> FloatArray:
    w = np.arctan2(t[..., 1, 0], t[..., 0, 0])
    small = np.abs(w) < _SMALL
    ws = np.where(small, 1.0, w)
    a = np.where(small, 1.0 - w * w / 6.0, np.sin(ws) / ws)
    b = np.where(small, 0.5 * w, (1.0 - np.cos(ws)) / ws)
    det = a * a + b * b
    x, y = t[..., 0, 2], t[..., 1, 2]
    return np.stack([(a * x + b * y) / det, (-b * x + a * y) / det, w], axis=-1)


def _skew(v: FloatArray) -> FloatArray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _so3_log(r: FloatArray) -> FloatArray:
    """Rotation vectors of rotation matrices, accurate at every angle up to and including pi.

    Through the unit quaternion, built with Shepperd's choice of the largest of (w, x, y, z) so that no
    component is recovered from a difference of nearly equal numbers; the angle is ``2 atan2(|v|, w)`` with
    ``w >= 0``, which stays exact near pi where ``arccos`` of the trace (and the axis from (R + I) / 2) does not."""
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    trace = r00 + r11 + r22
    # rows: (w, x, y, z) up to a common positive factor, each accurate when its own leading term is the largest
    candidates = np.stack(
        [
            np.stack([1.0 + trace, r21 - r12, r02 - r20, r10 - r01], axis=-1),
            np.stack([r21 - r12, 1.0 + 2.0 * r00 - trace, r01 + r10, r02 + r20], axis=-1),
            np.stack([r02 - r20, r01 + r10, 1.0 + 2.0 * r11 - trace, r12 + r21], axis=-1),
            np.stack([r10 - r01, r02 + r20, r12 + r21, 1.0 + 2.0 * r22 - trace], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(np.stack([trace, r00, r11, r22], axis=-1), axis=-1)
    q: FloatArray = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q * np.where(q[..., :1] < 0.0, -1.0, 1.0)  # w >= 0: the angle in [0, pi]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    v = q[..., 1:]
    sin_half: FloatArray = np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(sin_half, q[..., 0])
    small = sin_half < _SMALL
    scale = np.where(small, 2.0 / np.maximum(q[..., 0], _SMALL), theta / np.where(small, 1.0, sin_half))
    out: FloatArray = scale[..., None] * v
    return out


def _se3_adjoint(t: FloatArray) -> FloatArray:
    r = t[..., :3, :3]
    out = np.zeros(t.shape[:-2] + (6, 6))
    out[..., :3, :3] = r
    out[..., 3:, 3:] = r
    out[..., 3:, :3] = _skew(t[..., :3, 3]) @ r
    return out


def _se3_log(t: FloatArray) -> FloatArray:
    omega = _so3_log(t[..., :3, :3])
    theta = np.linalg.norm(omega, axis=-1)
    w = _skew(omega)
    small = theta < 1e-4
    ts = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0, (1.0 - ts * np.sin(ts) / (2.0 * (1.0 - np.cos(ts)))) / ts**2)
    v_inv = np.eye(3) - 0.5 * w + coef[..., None, None] * (w @ w)
    v = np.einsum("...ij,...j->...i", v_inv, t[..., :3, 3])
    return np.concatenate([omega, v], axis=-1)


@dataclass(frozen=True)
class LieGroup:
    """One pose type: its GTSAM class, sizes and batched operations."""

    pose_type: type
    dim: int
    matrix_size: int
    adjoint: Callable[[FloatArray], FloatArray]
    log: Callable[[FloatArray], FloatArray]

    @staticmethod
    def inverse(t: FloatArray) -> FloatArray:
        """Inverse of each homogeneous transform."""
        return _inverse(t)

    def matrices(self, poses: Sequence[gtsam.Pose2 | gtsam.Pose3]) -> FloatArray:
        """Stack GTSAM poses into an ``(n, m, m)`` array."""
        if not poses:
            return np.zeros((0, self.matrix_size, self.matrix_size))
        return np.stack([p.matrix() for p in poses])

    def pose(self, matrix: FloatArray) -> gtsam.Pose2 | gtsam.Pose3:
        """One homogeneous matrix back to a GTSAM pose."""
        m = np.asarray(matrix, dtype=float)
        if self.pose_type is gtsam.Pose2:
            return gtsam.Pose2(m[0, 2], m[1, 2], float(np.arctan2(m[1, 0], m[0, 0])))
        return gtsam.Pose3(m)


SE2 = LieGroup(gtsam.Pose2, 3, 3, _se2_adjoint, _se2_log)
SE3 = LieGroup(gtsam.Pose3, 6, 4, _se3_adjoint, _se3_log)


def lie_group_of(pose: object) -> LieGroup:
    """The batched group matching a GTSAM pose instance (Pose2 or Pose3)."""
    if isinstance(pose, gtsam.Pose2):
        return SE2
    if isinstance(pose, gtsam.Pose3):
        return SE3
    raise TypeError(f"unsupported pose type {type(pose).__name__}: expected gtsam.Pose2 or gtsam.Pose3")
