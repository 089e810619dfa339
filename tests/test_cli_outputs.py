"""CLI basics users expect: --version, typed choices, exit codes, provenance files, the eval table and truth files."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import get_args

import numpy as np
import yaml
from typer.testing import CliRunner

from drivers.record import Recorder
from drivers.source import Role
from onboard_usv.graph_config import GraphConfig
from onboard_usv.outputs import read_tum, write_tum
from protocol.trajectory import Trajectory
from tools.choices import Environment, RoleChoice, Sensor, Solver
from tools.cli import EXIT_DATA_ERROR, EXIT_USAGE_ERROR, app
from tools.config import WaterlineConfig, load_config
from tools.decode import CHANNEL
from tools.provenance import waterline_version, write_provenance
from tools.sim.worlds import ENVIRONMENTS

runner = CliRunner()
T0 = 1_765_000_000_000_000_000


def test_version() -> None:
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == f"waterline {waterline_version()}"


def test_choices_follow_their_sources_and_help_lists_them() -> None:
    assert [e.value for e in Environment] == list(ENVIRONMENTS)
    assert [s.value for s in Sensor] == list(CHANNEL)
    assert [s.value for s in Solver] == list(get_args(GraphConfig.model_fields["solver"].annotation))
    assert [r.value for r in RoleChoice] == list(get_args(Role))
    text = runner.invoke(app, ["--help"]).stdout
    for name in [*ENVIRONMENTS, *CHANNEL, "isam2", "batch"]:
        assert name in text, name


def test_usage_and_data_errors_have_different_exit_codes(tmp_path: Path) -> None:
    assert EXIT_USAGE_ERROR != EXIT_DATA_ERROR
    assert runner.invoke(app, ["no-such-command"]).exit_code == EXIT_USAGE_ERROR
    assert runner.invoke(app, ["sim", "lake"]).exit_code == EXIT_USAGE_ERROR
    assert runner.invoke(app, ["replay", "x.mcap", "--solver", "gauss"]).exit_code == EXIT_USAGE_ERROR
    assert runner.invoke(app, ["config", "dump", "--bogus"]).exit_code == EXIT_USAGE_ERROR
    assert runner.invoke(app, ["info", str(tmp_path / "missing.mcap")]).exit_code == EXIT_DATA_ERROR
    (tmp_path / "bad.yaml").write_text("usv: {graph: {solver: gauss}}\n")
    assert runner.invoke(app, ["config", "check", str(tmp_path / "bad.yaml")]).exit_code == EXIT_DATA_ERROR


def test_provenance_records_config_version_command_and_hashed_inputs(tmp_path: Path) -> None:
    data = tmp_path / "in.mcap"
    data.write_bytes(b"x" * 3_000_000)
    cfg = WaterlineConfig().model_copy(update={"replay": WaterlineConfig().replay.model_copy(update={"seed": 7})})
    out = tmp_path / "out"
    write_provenance(out, "replay", cfg, [data], argv=["waterline", "replay", str(data)])
    write_provenance(out, "eval", None, [data], argv=["waterline", "eval", str(out), str(data)])
    assert load_config(out / "config.yaml") == cfg
    rec = json.loads((out / "waterline.json").read_text())
    assert set(rec) == {"replay", "eval"}
    assert rec["replay"]["command"] == ["waterline", "replay", str(data)] and rec["eval"]["command"][1] == "eval"
    assert rec["replay"]["waterline"] == waterline_version()
    (inp,) = rec["replay"]["inputs"]
    assert inp == {"path": str(data.resolve()), "bytes": 3_000_000, "sha256": hashlib.sha256(data.read_bytes()).hexdigest()}


def _mission_and_run(tmp_path: Path) -> tuple[Path, Path]:
    """A recording with ground truth of a USV and an AUV, and a run folder whose estimates are truth + offsets."""
    mission = tmp_path / "mission.mcap"
    truth = {
        r: [(T0 + k * 100_000_000, (float(k), 0.5 * k, -2.0 if r == "auv1" else 0.0), 0.1 * k) for k in range(50)]
        for r in ("usv", "auv1")
    }
    with Recorder(mission, {"usv": "usv", "auv1": "auv"}) as rec:
        for robot, poses in truth.items():
            for t, xyz, yaw in poses:
                rec.write_ground_truth(robot, t, xyz, (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    run = tmp_path / "run"
    for robot, poses in truth.items():
        shift = 0.0 if robot == "usv" else 0.3  # the AUV's estimate is off by 0.3 m in y in the USV's frame
        t = np.array([p[0] * 1e-9 for p in poses[::5]])
        xyz = np.array([p[1] for p in poses[::5]], dtype=float)
        yaw = np.array([p[2] for p in poses[::5]], dtype=float)
        write_tum(run / "trajectories" / f"{robot}.tum", Trajectory(t, xyz + [0.0, shift, 0.0], yaw))
        write_tum(run / "baselines" / f"{robot}.dead_reckoning.tum", Trajectory(t, xyz, yaw))
    return mission, run


def test_eval_prints_a_table_or_json_and_writes_truth_and_plots(tmp_path: Path) -> None:
    mission, run = _mission_and_run(tmp_path)
    r = runner.invoke(app, ["eval", str(run), str(mission)])
    assert r.exit_code == 0, r.output
    assert "MAE (m)" in r.stdout and "dead reckoning" in r.stdout and "auv1" in r.stdout
    r = runner.invoke(app, ["eval", str(run), str(mission), "--json"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.stdout)
    assert math.isclose(ev["multi_robot"]["auv1"]["usv_aligned"]["rmse"], 0.3, abs_tol=1e-9)
    assert ev["multi_robot"]["auv1"]["self_aligned"]["rmse"] < 1e-9
    truth = read_tum(run / "truth" / "auv1.tum")
    assert len(truth) == 50 and truth.stamp[10] == (T0 + 10 * 100_000_000) * 1e-9 and math.isclose(truth.yaw[10], 1.0)
    assert (run / "truth" / "usv.tum").is_file()
    for name in ("eval_auv1.png", "eval_auv1_error.png"):
        assert (run / name).stat().st_size > 10_000, name
    assert set(json.loads((run / "waterline.json").read_text())) == {"eval"}
    assert yaml.safe_load((run / "truth" / "usv.tum").read_text().splitlines()[0].split()[0]) == (T0 * 1e-9)


def test_eval_rows_name_an_unmerged_auvs_own_frame_row() -> None:
    from tools.evaluate import eval_rows

    stats = {"mae": 1.0, "rmse": 1.0, "final": 1.0, "n": 3}
    result = {
        "multi_robot": {"auv1": {"self_aligned": stats, "in_usv_frame": False}},
        "dead_reckoning": {"auv1": {"self_aligned": stats}},
        "single_robot": {},
    }
    assert [(r["method"], r["alignment"]) for r in eval_rows(result)] == [
        ("not merged (own frame)", "own SE(2) fit"),
        ("dead reckoning", "own SE(2) fit"),
    ]
