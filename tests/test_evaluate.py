"""``tools.evaluate`` against hand-computed cases: SE(2) alignment, truth interpolation, closure truth, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.replay import GroundTruthPose
from protocol.errors import WaterlineError
from protocol.geometry import transform_points_2d
from protocol.trajectory import Trajectory
from tools.evaluate import (
    CLOSURE_TOLERANCE_M,
    CLOSURE_TOLERANCE_RAD,
    closure_scores,
    closure_truth,
    error_stats,
    evaluate_trajectories,
    fit_se2,
    truth_at,
)

T0 = 1_765_000_000.0  # UNIX seconds, as the recordings stamp


def gt(t_s: float, x: float, y: float, yaw: float, z: float = 0.0) -> GroundTruthPose:
    return GroundTruthPose(round(t_s * 1e9), (x, y, z), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))


def poses(t_s: np.ndarray, xy: np.ndarray) -> Trajectory:
    return Trajectory.from_se2(t_s, np.column_stack([xy, np.zeros(len(xy))]))


# ------------------------------------------------------------------------------------------ alignment
def test_fit_se2_by_hand_two_points() -> None:
    # (0, 0) -> (1, 1) and (2, 0) -> (1, 3): a quarter turn, then (1, 1)
    x, y, th = fit_se2(np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([[1.0, 1.0], [1.0, 3.0]]))
    assert (x, y, th) == pytest.approx((1.0, 1.0, math.pi / 2), abs=1e-12)


@pytest.mark.parametrize("pose", [(3.0, -2.0, 0.7), (-40.0, 12.5, -2.9), (0.5, 0.25, math.pi - 1e-9), (0.0, 0.0, 0.0)])
def test_fit_se2_recovers_a_known_transform_exactly(pose: tuple[float, float, float]) -> None:
    src = np.random.default_rng(1).uniform(-50, 50, size=(30, 2))
    got = fit_se2(src, transform_points_2d(pose, src))
    assert got[:2] == pytest.approx(pose[:2], abs=1e-9)
    assert math.remainder(got[2] - pose[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_fit_se2_is_the_least_squares_fit_of_noisy_points() -> None:
    src = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    pose = (2.0, -1.0, 0.3)
    dst = transform_points_2d(pose, src) + np.array([[0.1, 0.0], [-0.1, 0.0], [0.1, 0.0], [-0.1, 0.0]])
    best = fit_se2(src, dst)
    assert best == pytest.approx(pose, abs=1e-3)
    # the optimum: no small change of the fitted transform lowers the squared error
    cost = lambda p: float(np.sum((transform_points_2d(p, src) - dst) ** 2))  # noqa: E731
    for d in np.eye(3) * 1e-4:
        assert cost(best) < cost(tuple(np.add(best, d))) and cost(best) < cost(tuple(np.subtract(best, d)))


# -------------------------------------------------------------------------------------- interpolation
def test_truth_at_interpolates_position_and_yaw_between_samples() -> None:
    truth = [gt(T0, 0.0, 0.0, 0.0), gt(T0 + 2.0, 4.0, 2.0, math.pi / 2), gt(T0 + 4.0, 4.0, 6.0, math.pi / 2)]
    got = truth_at(truth, np.array([T0, T0 + 0.5, T0 + 2.0, T0 + 3.0]))
    np.testing.assert_allclose(got, [[0, 0, 0], [1.0, 0.5, math.pi / 8], [4, 2, math.pi / 2], [4, 4, math.pi / 2]], atol=1e-6)


def test_truth_at_interpolates_yaw_across_the_wrap() -> None:
    truth = [gt(T0, 0.0, 0.0, 3.0), gt(T0 + 1.0, 0.0, 0.0, -3.0)]  # 0.283 rad apart through pi, not 6 rad
    yaw = truth_at(truth, np.array([T0 + 0.25, T0 + 0.5]))[:, 2]
    assert math.remainder(yaw[0] - (3.0 + 0.25 * (2 * math.pi - 6.0)), 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    assert abs(yaw[1]) == pytest.approx(math.pi, abs=1e-6)


def test_truth_at_takes_the_heading_of_a_tilted_body() -> None:
    q = Rotation.from_euler("ZYX", [1.0, 0.2, -0.3]).as_quat()  # yaw 1.0 rad, pitched and rolled
    truth = [
        GroundTruthPose(round(T0 * 1e9), (1.0, 2.0, -5.0), tuple(q)),
        GroundTruthPose(round((T0 + 1) * 1e9), (1.0, 2.0, -5.0), tuple(q)),
    ]
    np.testing.assert_allclose(truth_at(truth, np.array([T0 + 0.5])), [[1.0, 2.0, 1.0]], atol=1e-6)


def test_truth_at_without_truth_is_an_error() -> None:
    with pytest.raises(WaterlineError):
        truth_at([], np.array([T0]))


# ------------------------------------------------------------------------------------------ errors
def test_error_stats_by_hand() -> None:
    est = np.array([[3.0, 4.0], [1.0, 1.0], [0.0, -4.0]])
    true = np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    s = error_stats(est, true)  # errors 5, 0, 4
    assert (s.mae, s.rmse, s.final, s.n) == pytest.approx((3.0, math.sqrt(41 / 3), 4.0, 3))
    empty = error_stats(np.zeros((0, 2)), np.zeros((0, 2)))
    assert empty.n == 0 and math.isnan(empty.rmse)


def test_evaluate_trajectories_aligns_everything_in_the_usv_frame_with_the_usv_fit() -> None:
    t = T0 + np.arange(0.0, 10.0, 1.0)
    usv_true = np.column_stack([2.0 * (t - T0), np.zeros_like(t)])
    auv_true = np.column_stack([10.0 * np.ones_like(t), -(t - T0)])
    truth = {
        r: [gt(tt, *p, 0.0) for tt, p in zip(t, xy, strict=True)]
        for r, xy in (("usv", usv_true), ("auv1", auv_true), ("auv2", auv_true))
    }
    frame = (5.0, -3.0, 0.4)  # the estimate's frame in the truth's: est = frame^-1 * truth
    c, s = math.cos(frame[2]), math.sin(frame[2])
    to_est = lambda xy: (xy - frame[:2]) @ np.array([[c, -s], [s, c]])  # noqa: E731
    auv_est = to_est(auv_true)
    auv_est[-1] += (0.3, 0.4)  # a 0.5 m error at the last keyframe
    own = transform_points_2d((1.0, 2.0, -1.0), auv_true)  # auv2 in a frame of its own
    est = {"usv": poses(t, to_est(usv_true)), "auv1": poses(t, auv_est), "auv2": poses(t, own)}
    res = evaluate_trajectories(est, truth, "usv", own_frame=["auv2"])
    assert res["usv"]["usv_aligned"]["rmse"] == pytest.approx(0.0, abs=1e-6)
    a = res["auv1"]["usv_aligned"]
    assert (a["mae"], a["rmse"], a["final"], a["n"]) == pytest.approx((0.05, math.sqrt(0.025), 0.5, 10), abs=1e-6)
    assert res["auv2"]["in_usv_frame"] is False and "usv_aligned" not in res["auv2"]
    assert res["auv2"]["self_aligned"]["rmse"] == pytest.approx(0.0, abs=1e-6)


# --------------------------------------------------------------------------------------- closure truth
def _closure(pose: tuple[float, float, float], accepted: bool = True) -> dict[str, object]:
    return {"robot": "auv1", "auv_stamp": T0 + 1.0, "usv_stamp": T0 + 3.0, "pose": list(pose), "accepted": accepted}


@pytest.fixture()
def closure_world() -> dict[str, list[GroundTruthPose]]:
    """USV at (10, 5) heading north at T0 + 3; AUV at (10, 8) heading north + 0.1 rad at T0 + 1: the AUV seen from
    the USV is 3 m ahead (+x), 0 m to the side, turned by 0.1 rad."""
    usv = [gt(T0 + 2.0, 10.0, 3.0, math.pi / 2), gt(T0 + 4.0, 10.0, 7.0, math.pi / 2)]  # at (10, 5) at T0 + 3
    auv = [gt(T0, 10.0, 7.0, math.pi / 2 + 0.1), gt(T0 + 2.0, 10.0, 9.0, math.pi / 2 + 0.1)]  # at (10, 8) at T0 + 1
    return {"usv": usv, "auv1": auv}


def test_closure_truth_within_the_tolerances(closure_world: dict[str, list[GroundTruthPose]]) -> None:
    assert CLOSURE_TOLERANCE_M == 1.0 and CLOSURE_TOLERANCE_RAD == pytest.approx(math.radians(5.0))
    cases = {
        (3.0, 0.0, 0.1): True,
        (3.9, 0.0, 0.1): True,  # 0.9 m off
        (3.0, -0.7, 0.1 + math.radians(4.5)): True,
        (2.0 - 1e-3, 0.0, 0.1): False,  # just over 1 m off
        (3.6, 0.85, 0.1): False,  # 1.04 m off
        (3.0, 0.0, 0.1 - math.radians(5.5)): False,
        (-3.0, 0.0, 0.1): False,  # the USV in the AUV's frame would read like this: not the convention
        (3.0, 0.0, 0.1 + 2 * math.pi): True,  # angles compared modulo 2 pi
    }
    got = closure_truth([_closure(p) for p in cases], closure_world, "usv")
    assert got == list(cases.values())


def test_closure_scores_by_hand(closure_world: dict[str, list[GroundTruthPose]]) -> None:
    closures = [
        _closure((3.0, 0.0, 0.1)),
        _closure((3.1, 0.2, 0.1)),
        _closure((0.0, 0.0, 0.1)),
        _closure((3.0, 0.0, 0.12), accepted=False),
        _closure((9.0, 0.0, 0.1), accepted=False),
    ]
    s = closure_scores(closures, closure_truth(closures, closure_world, "usv"))
    assert (s["tried"], s["accepted"], s["accepted_correct"], s["accepted_false"], s["correct_tried"]) == (5, 3, 2, 1, 3)
    assert s["precision"] == pytest.approx(2 / 3) and s["recall"] == pytest.approx(2 / 3)
    none = closure_scores([], [])
    assert none["precision"] is None and none["recall"] is None
