"""Batched SO(3) / SE(3) logarithms against scipy and GTSAM, near pi and near the identity."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from onboard_usv.lie_batch import SE3, _so3_log


def _random_axes(rng: np.random.Generator, n: int) -> np.ndarray:
    axes = rng.normal(size=(n, 3))
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


@pytest.mark.parametrize(("lo", "hi"), [(np.pi - 1e-6, np.pi - 1e-12), (np.pi - 1e-3, np.pi - 1e-6), (1e-12, 1e-6), (0.0, np.pi)])
def test_so3_log_matches_scipy_rotvec(lo: float, hi: float) -> None:
    rng = np.random.default_rng(7)
    rotvec = _random_axes(rng, 500) * rng.uniform(lo, hi, 500)[:, None]
    matrices = Rotation.from_rotvec(rotvec).as_matrix()
    got = _so3_log(matrices)
    np.testing.assert_allclose(got, Rotation.from_matrix(matrices).as_rotvec(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(got, rotvec, rtol=0, atol=1e-9)


def test_so3_log_at_exactly_pi_is_the_axis_times_pi_up_to_sign() -> None:
    rng = np.random.default_rng(8)
    axes = np.vstack([np.eye(3), _random_axes(rng, 200)])
    matrices = 2.0 * axes[:, :, None] * axes[:, None, :] - np.eye(3)  # rotation by pi: 2 n n^T - I
    got = _so3_log(matrices)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), np.pi, rtol=0, atol=1e-9)
    sign = np.sign(np.sum(got * axes, axis=1))
    np.testing.assert_allclose(got, sign[:, None] * np.pi * axes, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Rotation.from_rotvec(got).as_matrix(), matrices, rtol=0, atol=1e-12)


def test_so3_log_keeps_leading_axes() -> None:
    rng = np.random.default_rng(9)
    rotvec = _random_axes(rng, 12) * rng.uniform(0, np.pi, 12)[:, None]
    matrices = Rotation.from_rotvec(rotvec).as_matrix().reshape(3, 4, 3, 3)
    np.testing.assert_allclose(_so3_log(matrices), rotvec.reshape(3, 4, 3), rtol=0, atol=1e-12)


def test_se3_log_near_pi_matches_gtsam_logmap() -> None:
    rng = np.random.default_rng(10)
    poses = []
    for axis, angle in zip(_random_axes(rng, 50), rng.uniform(np.pi - 1e-6, np.pi - 1e-9, 50), strict=True):
        rot = gtsam.Rot3(Rotation.from_rotvec(axis * angle).as_matrix())
        poses.append(gtsam.Pose3(rot, gtsam.Point3(*rng.uniform(-5, 5, 3))))
    got = SE3.log(SE3.matrices(poses))
    want = np.stack([gtsam.Pose3.Logmap(p) for p in poses])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
