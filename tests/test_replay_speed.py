"""The replay-speed benchmark on a short mission: the real-time factor, the stages, and the registration time
the budget charged beside the time it took."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from benchmarks.replay_speed import main


def test_replay_speed_prints_rate_stages_and_charged_cost(
    short_mission: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    main([str(short_mission), "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    rate = re.search(r"real-time factor (\d+\.\d+)", out)
    assert rate is not None and float(rate.group(1)) == pytest.approx(metrics["realtime_factor"], abs=0.006)
    assert "lidar_odometry" in out
    charged = re.search(r"registration charged to the budget (\d+\.\d+) s \(model cost\), measured (\d+\.\d+) s", out)
    assert charged is not None
    assert float(charged.group(1)) == pytest.approx(metrics["registration_cost_ms"] / 1e3, abs=0.06)
    json.loads(out.strip().splitlines()[-1])  # the scheduler's counts, as JSON
