"""The closure-hypothesis diagnostic on a synthetic evaluated run: errors that are one world-frame offset whatever
the AUV's heading form one hypothesis, the truth another, counted by distinct source keyframes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.closure_hypotheses import clusters, hypotheses, world_errors
from onboard_usv.outputs import write_tum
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
