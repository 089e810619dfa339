"""Batched SE(2) / SE(3) on numpy arrays of homogeneous matrices, in GTSAM's tangent conventions.

GTSAM orders the SE(2) tangent as (vx, vy, omega) and the SE(3) tangent as (omega, v); perturbations are on the
right (``T * Exp(xi)``), and ``Ad(T)`` maps a right perturbation to a left one (``T Exp(xi) = Exp(Ad(T) xi) T``).
Every function takes arrays of shape ``(..., m, m)`` and works elementwise over the leading axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

FloatArray = np.ndarray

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
    vee = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    sin = np.sin(theta)
    regular = sin > 1e-6
    scale = np.where(regular, theta / (2.0 * np.where(regular, sin, 1.0)), 0.5 + theta**2 / 12.0)
    omega = scale[..., None] * vee
    near_pi = (cos < 0.0) & (sin < 1e-3)
    if np.any(near_pi):
        # theta close to pi: axis from the dominant column of (R + I) / 2 = n n^T, sign from the skew part.
        rp = r[near_pi]
        sym = (rp + np.eye(3)) / 2.0
        col = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
        n = sym[np.arange(len(rp)), :, col] / np.sqrt(sym[np.arange(len(rp)), col, col])[:, None]
        sign = np.sign(np.einsum("ij,ij->i", n, vee[near_pi]))
        sign[sign == 0] = 1.0
        omega[near_pi] = (sign * theta[near_pi])[:, None] * n
    return omega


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

    def matrices(self, poses: list) -> FloatArray:
        """Stack GTSAM poses into an ``(n, m, m)`` array."""
        if not poses:
            return np.zeros((0, self.matrix_size, self.matrix_size))
        return np.stack([p.matrix() for p in poses])

    def pose(self, matrix: FloatArray):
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
