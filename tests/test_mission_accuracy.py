"""Accuracy on a fixed simulated mission where an AUV merges (``tests.helpers.missions.MERGING_MISSION``): the
merged AUV's error in the USV's frame and the precision of the accepted loop closures, from ``waterline eval``.

Unlike the short end-to-end mission (one AUV keyframe, which any SE(2) fit places exactly), the AUV here has
15 keyframes over 90 s, placed by the USV's own alignment (not fitted to the AUV's truth), so the bounds fail if
the merge or the closures go wrong.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.helpers.missions import merging_config
from tools.cli import app
from tools.mission_replay import run_replay

# measured on this mission: auv1 RMSE 0.36 m over 15 keyframes in the USV's frame, 18 of 18 accepted closures correct
RMSE_BOUND_M = 0.6
MIN_PRECISION = 0.95
MIN_KEYFRAMES = 10


@pytest.mark.slow
def test_merged_auv_rmse_and_closure_precision_on_a_fixed_mission(merging_mission: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    run_replay([merging_mission], out, merging_config())
    r = CliRunner().invoke(app, ["eval", str(out), str(merging_mission), "--json"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.stdout)
    auv = ev["multi_robot"]["auv1"]
    print(json.dumps({"auv1": auv, "usv": ev["multi_robot"]["usv"], "closures": ev["loop_closures"]}, indent=1))
    assert auv["in_usv_frame"], "auv1 should merge into the USV's frame on this mission"
    assert auv["usv_aligned"]["n"] >= MIN_KEYFRAMES
    assert auv["usv_aligned"]["rmse"] < RMSE_BOUND_M
    assert auv["usv_aligned"]["mae"] <= auv["usv_aligned"]["rmse"]
    # every closer (the USV's with the AUV, each robot's revisits) spends one budget, reported in metrics.json
    metrics = json.loads((out / "metrics.json").read_text())
    reg = merging_config().usv.registration
    assert 0.0 < metrics["registration_cost_ms"] <= reg.budget_ms_per_s * (metrics["duration_s"] + reg.budget_burst_s) + 1e3
    # the DVL scale is estimated only with graph.dvl_scale estimated: none is reported with the default
    assert metrics["dvl_scale"] == {}
    closures = ev["loop_closures"]
    assert closures["accepted"] >= 5
    assert closures["precision"] >= MIN_PRECISION
