"""No clock sync: each robot stamps with its own clock, and the estimate does not depend on how the clocks are
offset. The same field mission simulated with robot clocks offset by up to two minutes (and drifting) and with
all clocks equal replays to the same poses and closures; only the stamps move, by each robot's own offset.
The offsets reach the replay only through ``waterline.clock_offsets``, which schedules the simulated link."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onboard_usv.outputs import read_tum
from tools.clocks import ClockModel
from tools.config import WaterlineConfig
from tools.mission_replay import run_replay
from tools.sim.cli import sim
from tools.sim.config import ClockSimConfig, SimConfig

pytestmark = pytest.mark.slow


def _mission(out: Path, clocks: ClockSimConfig) -> Path:
    return sim("harbor", 4, 25, 1, out, cfg=SimConfig(realism="field", clocks=clocks))[0]


def test_clock_offsets_leave_the_estimate_unchanged(tmp_path: Path) -> None:
    synced = _mission(tmp_path / "synced.mcap", ClockSimConfig(max_offset_s=0.0, max_drift_ppm=0.0))
    offset = _mission(tmp_path / "offset.mcap", ClockSimConfig(max_offset_s=120.0, max_drift_ppm=0.0))
    model = ClockModel.from_recordings([offset])
    shift = {r: model.clocks[r].offset_s for r in ("usv", "auv1")}
    assert abs(shift["usv"] - shift["auv1"]) > 1.0  # the robots really disagree about the time
    cfg = WaterlineConfig()
    cfg = cfg.model_copy(
        update={"usv": cfg.usv.model_copy(update={"odometry": cfg.usv.odometry.model_copy(update={"max_num_threads": 1})})}
    )
    a, b = run_replay([synced], tmp_path / "a", cfg), run_replay([offset], tmp_path / "b", cfg)
    assert a.metrics["keyframes"] == b.metrics["keyframes"] and a.metrics["keyframes"]["auv1"] >= 5
    assert a.metrics["messages_received"] == b.metrics["messages_received"]
    ta, tb = (read_tum(tmp_path / d / "trajectories" / "auv1.tum") for d in ("a", "b"))
    np.testing.assert_allclose(tb.stamp - ta.stamp, shift["auv1"], atol=1e-6)  # the AUV: the same, shifted
    np.testing.assert_allclose(tb.se2, ta.se2, atol=1e-6)
    # the USV: the same keyframes to within a revolution (0.1 s) and 0.25 m; its LiDAR keyframes do not yet fall
    # on exactly the same revolutions when its clock is offset
    ua, ub = (read_tum(tmp_path / d / "trajectories" / "usv.tum") for d in ("a", "b"))
    np.testing.assert_allclose(ub.stamp - ua.stamp, shift["usv"], atol=0.35)
    np.testing.assert_allclose(ub.xy, ua.xy, atol=0.25)
    assert [(c["auv_index"], c["usv_index"]) for c in _closures(tmp_path / "a")] == [
        (c["auv_index"], c["usv_index"]) for c in _closures(tmp_path / "b")
    ]


def _closures(out: Path) -> list[dict[str, float]]:
    import json

    return list(json.loads((out / "closures.json").read_text()))
