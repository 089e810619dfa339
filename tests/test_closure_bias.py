"""``benchmarks.closure_bias``: the mean error of an AUV's accepted correct closures, in its keyframe's frame."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from benchmarks.closure_bias import closure_bias


def test_only_accepted_correct_closures_make_an_auvs_bias(tmp_path: Path) -> None:
    closures = [
        {"robot": "auv1", "accepted": True},
        {"robot": "auv1", "accepted": True},
        {"robot": "auv1", "accepted": False},  # tried, not kept
        {"robot": "auv1", "accepted": True},  # kept, but wrong
        {"robot": "auv2", "accepted": False},
    ]
    errors = [[0.1, -0.2, 0.01], [0.3, 0.0, -0.03], [5.0, 5.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    correct = [True, True, True, False, True]
    (tmp_path / "closures.json").write_text(json.dumps(closures))
    (tmp_path / "eval.json").write_text(json.dumps({"loop_closures": {"errors": errors, "correct": correct}}))
    for folder, name, step_m in (("truth", "auv1.tum", 1.0), ("baselines", "auv1.dead_reckoning.tum", 0.98)):
        (tmp_path / folder).mkdir()
        rows = [f"{k}.0 {step_m * k} 0.0 -2.0 0.0 0.0 0.0 1.0" for k in range(11)]
        (tmp_path / folder / name).write_text("\n".join(rows) + "\n")
    (b,) = closure_bias(tmp_path)
    assert (b.robot, b.closures) == ("auv1", 2)
    assert (b.forward_m, b.left_m) == pytest.approx((0.2, -0.1))
    assert b.heading_deg == pytest.approx(math.degrees(-0.01))
    assert b.spread_m == pytest.approx((0.1, 0.1))
    assert b.dead_reckoning_scale_pct == pytest.approx(-2.0)  # its dead reckoning 2 % short of the true path
