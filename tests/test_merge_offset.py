"""The merged-AUV placement diagnostic on a synthetic evaluated run: a USV estimate off its truth by a rigid
transform and a local bump, an AUV placed 0.2 m east and 0.4 m north of its truth, closures carrying that bias."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.merge_offset import placements
from onboard_usv.outputs import write_tum
from protocol.geometry import transform_points_2d
from protocol.trajectory import Trajectory

_FRAME = (5.0, -3.0, 0.1)  # where the estimates' frame sits in the world


def _estimate(stamps: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> Trajectory:
    return Trajectory.from_se2(stamps, np.column_stack([transform_points_2d(_FRAME, xy), yaw + _FRAME[2]]))


def test_placement_splits_a_merged_auvs_offset_into_closure_bias_and_the_usvs_local_error(tmp_path: Path) -> None:
    n = 50
    stamps = 100.0 + np.arange(n, dtype=float)
    usv_xy = np.column_stack([np.arange(n) * 2.0, np.zeros(n)])
    auv_xy = np.column_stack([np.arange(n) * 2.0, np.full(n, 15.0)])
    yaw = np.zeros(n)
    write_tum(tmp_path / "truth" / "usv.tum", Trajectory.from_se2(stamps, np.column_stack([usv_xy, yaw])))
    write_tum(tmp_path / "truth" / "auv1.tum", Trajectory.from_se2(stamps, np.column_stack([auv_xy, yaw])))
    bumped = usv_xy.copy()
    bumped[20:25, 1] += 0.5  # the USV's local error where the closures attach
    write_tum(tmp_path / "trajectories" / "usv.tum", _estimate(stamps, bumped, yaw))
    write_tum(tmp_path / "trajectories" / "auv1.tum", _estimate(stamps, auv_xy + [0.2, 0.4], yaw))
    write_tum(tmp_path / "trajectories" / "auv2.tum", _estimate(stamps, auv_xy, yaw))
    closures, correct, errors = [], [], []
    for k, (accepted, right) in enumerate([(True, True)] * 3 + [(True, False), (False, True)]):
        closures.append({"robot": "auv1", "auv_stamp": 110.0 + k, "usv_stamp": 120.0 + k, "accepted": accepted})
        correct.append(right)
        errors.append([0.2, 0.4, 0.0] if right else [9.0, 0.0, 0.0])
    (tmp_path / "closures.json").write_text(json.dumps(closures))
    rmse = {"rmse": 0.5}
    multi = {
        "usv": {"self_aligned": rmse, "usv_aligned": rmse, "in_usv_frame": True},
        "auv1": {"self_aligned": {"rmse": 0.1}, "usv_aligned": rmse, "in_usv_frame": True},
        "auv2": {"self_aligned": rmse, "in_usv_frame": False},
    }
    (tmp_path / "eval.json").write_text(
        json.dumps({"multi_robot": multi, "loop_closures": {"correct": correct, "errors": errors}})
    )
    got = placements(tmp_path)
    assert list(got) == ["auv1"]  # auv2 is not in the USV's frame
    p = got["auv1"]
    assert (p.usv_aligned_rmse_m, p.self_aligned_rmse_m, p.closures) == (0.5, 0.1, 3)
    assert p.closure_bias_m == pytest.approx((0.2, 0.4))
    # the bump moves the USV's fit by a tenth of itself: 0.05 m north, a rotation of under 0.05 degrees
    assert p.usv_local_m == pytest.approx((0.0, 0.45), abs=0.02)
    assert p.offset_m == pytest.approx((0.2, 0.35), abs=0.03)
    assert p.at_closures_m == pytest.approx((0.2, 0.35), abs=0.03)
    assert abs(p.rotation_deg) < 0.05 and not math.isnan(p.rotation_deg)
