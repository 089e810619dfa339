"""Sonar-to-sonar closures between AUVs (usv.inter_auv): an AUV that never sees the USV's structures joins the merged
frame through another AUV that did, and stays in its own frame while that one is not merged."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from drivers.replay import GroundTruthPose
from onboard_usv.candidates import Place
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.loop_closer import LoopCloser
from onboard_usv.submaps import Submap
from protocol.timings import Timings
from tests.helpers.scenes import scene_points, submap_at
from tools.evaluate import closure_scores, closure_verdicts, pair_closure_errors

N = 12  # keyframes per AUV
OWN_OFFSETS = {"auv1": gtsam.Pose2(-30.0, 12.0, 0.0), "auv2": gtsam.Pose2(55.0, -20.0, 0.0)}  # north-aligned own frames


def _truth(robot: str) -> list[gtsam.Pose2]:
    """Both AUVs pass the same stretch of the scene a few metres apart, on headings 17 degrees apart, 3 m per keyframe."""
    start, yaw = ((-18.0, -8.0), 0.3) if robot == "auv1" else ((-21.0, -13.0), 0.6)
    return [gtsam.Pose2(start[0] + 3.0 * k * math.cos(yaw), start[1] + 3.0 * k * math.sin(yaw), yaw) for k in range(N)]


def _mission(auv1_merged: bool) -> tuple[MergedGraph, LoopCloser, dict[str, list[gtsam.Pose2]]]:
    cfg = UsvConfig(inter_auv=True)
    cfg = cfg.model_copy(update={"submaps": cfg.submaps.model_copy(update={"sonar_window": 2})})
    world = scene_points()
    truth = {r: _truth(r) for r in OWN_OFFSETS}
    graph = MergedGraph(cfg.graph, anchor="usv")
    for k in range(3):
        graph.add_usv_keyframe(k, float(k), (0.0, 2.0 * k, 0.0))
    submaps: dict[tuple[str, int], Submap] = {}
    closer = LoopCloser.between_auvs("auv1", cfg, graph, lambda r, pos: submaps[(r, pos)], Timings())
    closer.add_robot("auv2")
    for k in range(N):
        for robot in ("auv1", "auv2"):
            own = OWN_OFFSETS[robot].inverse().compose(truth[robot][k])
            graph.add_auv_keyframe(robot, k, 10.0 * k, (own.x(), own.y(), own.theta()), np.diag([0.01, 0.01, 1e-4]))
            submaps[(robot, k)] = submap_at(world, truth[robot][k])
            place = Place(robot, k, 10.0 * k, own.theta())
            if robot == "auv1":
                closer.add_target(place, 10.0 * k)
            else:
                closer.add_source(place, 10.0 * k)
        if k == 1 and auv1_merged:  # auv1 seen by the USV's LiDAR (the USV's keyframe 0 is the world origin)
            graph.set_inter_robot("auv1", [(0, 0, truth["auv1"][0], None)])
        graph.update()
    return graph, closer, truth


@pytest.mark.slow
def test_an_auv_joins_the_frame_through_another_auv() -> None:
    graph, closer, truth = _mission(auv1_merged=True)
    assert graph.is_merged("auv1") and graph.is_merged("auv2")
    assert len(closer.kept["auv2"]) >= 2 and closer.stats.compass_window > 0
    est = graph.estimate()["auv2"].xy
    err = np.hypot(*(est - np.array([[p.x(), p.y()] for p in truth["auv2"]])).T)
    assert err.max() < 0.5, err  # in the USV's frame, not its own (offset by 59 m)
    kept = closer.kept["auv2"]
    gt = {r: [_gt(10.0 * k, p) for k, p in enumerate(truth[r])] for r in truth}
    rows = [
        {"robot_a": "auv1", "stamp_a": a.target.stamp, "robot_b": "auv2", "stamp_b": a.source.stamp, "pose": a.pose} for a in kept
    ]
    errors = pair_closure_errors(rows, gt)
    assert np.all(np.hypot(errors[:, 0], errors[:, 1]) < 0.5) and np.all(np.abs(errors[:, 2]) < math.radians(2.0))


def test_auvs_closed_with_each_other_stay_apart_from_the_usv() -> None:
    graph, closer, _ = _mission(auv1_merged=False)
    assert closer.kept["auv2"]  # the two AUVs agree with each other ...
    assert not graph.is_merged("auv1") and not graph.is_merged("auv2")  # ... but neither is in the USV's frame
    own = OWN_OFFSETS["auv2"].inverse().compose(_truth("auv2")[-1])
    np.testing.assert_allclose(graph.estimate()["auv2"].se2[-1], [own.x(), own.y(), own.theta()], atol=1e-9)


def test_eval_scores_closures_between_auvs() -> None:
    back = gtsam.Pose2(1.5, 0.0, 0.5).inverse()  # auv1 at the origin in the frame of auv2 at (1.5, 0, 0.5)
    back_pose = [back.x(), back.y(), back.theta()]
    rows = [
        {"robot_a": "auv1", "stamp_a": 0.0, "robot_b": "auv2", "stamp_b": 5.0, "pose": [1.5, 0.0, 0.5], "accepted": True},
        {"robot_a": "auv1", "stamp_a": 0.0, "robot_b": "auv2", "stamp_b": 5.0, "pose": [4.0, 0.0, 0.5], "accepted": True},
        {"robot_a": "auv2", "stamp_a": 5.0, "robot_b": "auv1", "stamp_b": 0.0, "pose": back_pose, "accepted": False},
    ]
    gt = {
        "auv1": [_gt(t, gtsam.Pose2(0.0, 0.0, 0.0)) for t in (0.0, 10.0)],
        "auv2": [_gt(t, gtsam.Pose2(1.0 + 0.1 * t, 0.0, 0.1 * t)) for t in (0.0, 10.0)],  # (1.5, 0, 0.5) at 5 s
    }
    errors = pair_closure_errors(rows, gt)
    np.testing.assert_allclose(errors[[0, 2]], 0.0, atol=1e-9)  # either robot may be the target
    assert errors[1][0] > 2.0
    correct = closure_verdicts(errors)
    assert correct == [True, False, True]
    scores = closure_scores(rows, correct)
    assert scores["accepted"] == 2 and scores["accepted_correct"] == 1 and scores["precision"] == 0.5


def _gt(t_s: float, p: gtsam.Pose2) -> GroundTruthPose:
    return GroundTruthPose(int(t_s * 1e9), (p.x(), p.y(), 0.0), (0.0, 0.0, math.sin(p.theta() / 2), math.cos(p.theta() / 2)))
