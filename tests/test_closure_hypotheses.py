"""The closure-hypothesis diagnostic on a synthetic evaluated run: errors that are one world-frame offset whatever
the AUV's heading form one hypothesis, the truth another, counted by distinct source keyframes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.closure_hypotheses import TrackAgreement, clusters, frame_offset, hypotheses, track_agreement, world_errors
from onboard_usv.icp2d import TargetModel
from onboard_usv.outputs import write_tum
from protocol.errors import WaterlineError
from protocol.geometry import se2_compose, se2_inverse
from protocol.trajectory import Trajectory


def _truth(n: int) -> Trajectory:
    # the AUV turns a quarter turn every 10 keyframes
    yaw = np.array([(k // 10) * math.pi / 2 for k in range(n)])
    return Trajectory.from_se2(100.0 + np.arange(n), np.column_stack([np.arange(n), np.zeros(n), yaw]))


def _error_in_body(world: tuple[float, float], yaw: float) -> list[float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return [c * world[0] + s * world[1], -s * world[0] + c * world[1], 0.01]


def test_world_errors_undo_the_heading() -> None:
    truth = _truth(40)
    closures = [{"auv_stamp": 100.0 + k} for k in range(40)]
    errors = [_error_in_body((10.0, -2.0), float(truth.yaw[k])) for k in range(40)]
    assert world_errors(closures, errors, truth) == pytest.approx(np.tile([10.0, -2.0], (40, 1)))


def test_clusters_take_the_densest_first() -> None:
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [10.0, 0.0], [10.4, 0.0], [50.0, 50.0]])
    got = clusters(pts, 1.0)
    assert [sorted(c.tolist()) for c in got] == [[0, 1, 2], [3, 4], [5]]


def test_hypotheses_of_a_run(tmp_path: Path) -> None:
    truth = _truth(40)
    write_tum(tmp_path / "truth" / "auv1.tum", truth)
    closures, errors = [], []
    # an alias 10 m east matched from 30 source keyframes (twice each), the truth from 13 (keyframes 0, 10, 20
    # and 30-39), one guided closure (not counted)
    for k in range(40):
        offsets = [(10.0, 0.0)] * 2 if k < 30 else [(0.2, -0.1)]
        if k % 10 == 0:
            offsets.append((0.1, 0.1))
        for off in offsets:
            closures.append(
                {
                    "robot": "auv1",
                    "auv_index": k,
                    "auv_stamp": 100.0 + k,
                    "guided": False,
                    "gate": off[0] < 1.0,
                    "overlap": 0.6,
                    "ambiguity": 0.9,
                }
            )
            errors.append(_error_in_body(off, float(truth.yaw[k])))
    closures.append(
        {"robot": "auv1", "auv_index": 5, "auv_stamp": 105.0, "guided": True, "gate": True, "overlap": 1.0, "ambiguity": 0.0}
    )
    errors.append([0.0, 0.0, 0.0])
    (tmp_path / "closures.json").write_text(json.dumps(closures))
    (tmp_path / "eval.json").write_text(json.dumps({"loop_closures": {"errors": errors}}))
    alias, true = hypotheses(tmp_path)["auv1"]
    assert (alias.sources, alias.registrations, alias.gated, alias.truth) == (30, 60, 0, False)
    assert alias.offset_m == pytest.approx((10.0, 0.0))
    assert (true.sources, true.registrations, true.gated, true.truth) == (13, 14, 14, True)


def _wall(x0: float, x1: float, y0: float, y1: float, step: float = 0.1) -> np.ndarray:
    n = int(round(max(abs(x1 - x0), abs(y1 - y0)) / step)) + 1
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)])


def test_frame_offset_is_the_median_of_what_the_registrations_imply() -> None:
    frame = (30.0, -12.0, 0.4)  # the AUV's frame in the USV's
    usv = Trajectory.from_se2(np.arange(10.0), np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)]))
    auv = Trajectory.from_se2(np.arange(10.0) + 0.5, np.column_stack([np.zeros(10), np.arange(10.0), np.full(10, 0.3)]))
    closures = []
    for k in range(10):
        usv_pose, auv_pose = tuple(usv.se2[k]), tuple(auv.se2[k])
        exact = se2_compose(se2_compose(se2_inverse(usv_pose), frame), auv_pose)
        pose = (exact[0] + 50.0, exact[1], exact[2]) if k == 3 else exact  # one alias among them
        closures.append({"usv_stamp": float(usv.stamp[k]), "auv_stamp": float(auv.stamp[k]), "pose": list(pose)})
    assert frame_offset(closures, usv, auv) == pytest.approx(frame, abs=1e-9)
    with pytest.raises(WaterlineError, match="no keyframe"):
        frame_offset([{**closures[0], "auv_stamp": 0.2}], usv, auv)


def test_the_whole_track_tells_the_truth_from_an_alias_of_the_stretch_it_saw() -> None:
    """The AUV saw wall A; wall B, 100 m east, looks the same but has a stub in front of it. Both offsets put the
    sonar map on a wall; only the alias leaves LiDAR structure inside the sonar's fans unseen. A truth offset
    40 cm off the wall (more than the 30 cm that counts as agreeing) is refined onto it first."""
    lidar = np.vstack([_wall(0, 20, 0, 0), _wall(100, 120, 0, 0), _wall(112, 112, -4, 0)])
    sonar = _wall(0, 20, 0, 0)  # the AUV's frame is the USV's
    track = np.column_stack([np.arange(0.0, 21.0, 2.0), np.full(11, -8.0), np.zeros(11)])
    half_fan = math.radians(65.0)
    model = TargetModel.build(lidar, 8, 0.6)
    true = track_agreement(sonar, model, track, (0.0, -0.4, 0.01), 0.3, 30.0, half_fan)
    alias = track_agreement(sonar, model, track, (100.0, 0.0, 0.0), 0.3, 30.0, half_fan)
    assert true.sonar_on_lidar == pytest.approx(1.0) and alias.sonar_on_lidar == pytest.approx(1.0)
    assert true.lidar_seen == pytest.approx(1.0) and 150 < true.lidar_in_fans < 201  # wall A's start is abeam of it
    stub = 41
    assert alias.lidar_in_fans == true.lidar_in_fans + stub
    unseen = stub - 4  # the stub's last 4 points lie within 30 cm of the wall's sonar points
    assert alias.lidar_seen == pytest.approx(1.0 - unseen / alias.lidar_in_fans)
    assert true.f_score > alias.f_score
    assert track_agreement(sonar[:2], model, track, (0.0, 0.0, 0.0), 0.3, 30.0, half_fan) == TrackAgreement(0.0, 0.0, 0)
