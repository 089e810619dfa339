"""A DVL-odometry factor whose translation carries the AUV's scale: one unknown per AUV in the merged graph.

A DVL measures velocity with the sound speed it is set to, so every step of its odometry is too long or too short
by one factor s. The factor between keyframes a and b predicts their relative pose as the measured step with its
translation times s (``s`` is a 1-vector value of the graph); its error is GTSAM's ``BetweenFactor`` error
``Logmap(m(s)^-1 (x_a^-1 x_b))`` with analytic Jacobians, so at s = 1 it is the plain between factor.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np

from protocol.geometry import FloatArray


def scaled_step(measured: gtsam.Pose2, scale: float) -> gtsam.Pose2:
    """The measured step with its translation times ``scale``."""
    return gtsam.Pose2(scale * measured.x(), scale * measured.y(), measured.theta())


def scaled_error(
    measured: gtsam.Pose2, pose_a: gtsam.Pose2, pose_b: gtsam.Pose2, scale: float, jacobians: list[FloatArray] | None = None
) -> FloatArray:
    """``Logmap(m(s)^-1 x_a^-1 x_b)``; with ``jacobians`` (a list of three), its derivatives with respect to x_a,
    x_b (GTSAM's local coordinates) and s are written into it."""
    step = scaled_step(measured, scale)
    h_a, h_b, h_rel, h_step, h_log = (np.zeros((3, 3), order="F") for _ in range(5))
    rel = pose_a.between(pose_b, h_a, h_b)
    diff = step.between(rel, h_step, h_rel)
    err: FloatArray = gtsam.Pose2.Logmap(diff, h_log)
    if jacobians is not None:
        # the step's right perturbation for ds: (R^T t ds, 0) with R its own rotation, i.e. (x, y) of the measured
        # step's translation in the step's frame
        d_step = np.array([measured.x(), measured.y()])
        rot = step.rotation().matrix()
        ds = np.concatenate((rot.T @ d_step, [0.0]))
        jacobians[0] = h_log @ h_rel @ h_a
        jacobians[1] = h_log @ h_rel @ h_b
        jacobians[2] = (h_log @ h_step @ ds).reshape(3, 1)
    return err


def scaled_between_factor(key_a: int, key_b: int, key_scale: int, measured: gtsam.Pose2, noise: Any) -> gtsam.CustomFactor:
    """The factor on (x_a, x_b, s) for one DVL-odometry step."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[FloatArray] | None) -> FloatArray:
        keys = this.keys()
        s = float(values.atVector(keys[2])[0])
        return scaled_error(measured, values.atPose2(keys[0]), values.atPose2(keys[1]), s, jacobians)

    return gtsam.CustomFactor(noise, [key_a, key_b, key_scale], error)
