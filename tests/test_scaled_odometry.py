"""The DVL-odometry factor on a scale variable: GTSAM's between error at scale 1, Jacobians that match differences."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from onboard_usv.scaled_odometry import scaled_between_factor, scaled_error


@pytest.mark.parametrize("seed", range(5))
def test_the_scaled_factor_is_the_between_factor_at_scale_one_with_exact_jacobians(seed: int) -> None:
    rng = np.random.default_rng(seed)
    measured = gtsam.Pose2(*rng.normal(0, 3, 2), rng.uniform(-1, 1))
    a = gtsam.Pose2(*rng.normal(0, 20, 2), rng.uniform(-3, 3))
    b = a.compose(measured).compose(gtsam.Pose2(*rng.normal(0, 0.2, 2), rng.normal(0, 0.05)))
    noise = gtsam.noiseModel.Unit.Create(3)
    values = gtsam.Values()
    values.insert(1, a)
    values.insert(2, b)
    values.insert(3, np.array([1.0]))
    plain = gtsam.BetweenFactorPose2(1, 2, measured, noise)
    scaled = scaled_between_factor(1, 2, 3, measured, noise)
    np.testing.assert_allclose(scaled.unwhitenedError(values), plain.unwhitenedError(values), atol=1e-12)
    s = 1.0 + rng.normal(0, 0.05)
    jac: list = [None, None, None]
    err = scaled_error(measured, a, b, s, jac)
    eps = 1e-7
    for k in range(3):
        d = eps * np.eye(3)[k]
        np.testing.assert_allclose((scaled_error(measured, a.retract(d), b, s) - err) / eps, jac[0][:, k], atol=1e-5)
        np.testing.assert_allclose((scaled_error(measured, a, b.retract(d), s) - err) / eps, jac[1][:, k], atol=1e-5)
    np.testing.assert_allclose((scaled_error(measured, a, b, s + eps) - err) / eps, jac[2][:, 0], atol=1e-5)
    # b placed by the step stretched by s: no error at s
    stretched = a.compose(gtsam.Pose2(s * measured.x(), s * measured.y(), measured.theta()))
    np.testing.assert_allclose(scaled_error(measured, a, stretched, s), np.zeros(3), atol=1e-12)
