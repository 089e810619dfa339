"""Choosing the registration gates on evaluated runs: the loosest gates at the wanted precision, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from onboard_usv.outputs import write_tum
from onboard_usv.registration_config import RegistrationConfig
from protocol.errors import WaterlineError
from protocol.trajectory import Trajectory
from tools.cli import EXIT_DATA_ERROR, app
from tools.gate_calibration import Gates, calibrate, dead_reckoning_step_sigmas, guided_overlap_min, load_attempts, sweep


def _run(folder: Path, rows: list[tuple[float, float, float, float, bool, bool]]) -> Path:
    """A replay folder with closures.json (overlap, target overlap, ambiguity, conditioning, guided) and the
    eval.json labels."""
    folder.mkdir(parents=True)
    closures = [
        {"overlap": o, "target_overlap": t, "ambiguity": a, "conditioning": c, "guided": g, "robot": "auv1"}
        for o, t, a, c, _, g in rows
    ]
    (folder / "closures.json").write_text(json.dumps(closures))
    errors = [[0.3, -0.2, 0.02] if ok else [5.0, 1.0, 0.3] for *_, ok, _ in rows]
    labels = {"correct": [ok for *_, ok, _ in rows], "errors": errors}
    (folder / "eval.json").write_text(json.dumps({"loop_closures": labels}))
    _dead_reckoning(folder)
    return folder


def _dead_reckoning(folder: Path) -> None:
    """auv1 on a straight line at 3 m per keyframe; its dead reckoning has the true positions but a heading off by
    +-0.01 rad in turn, so each step's heading is off by 0.02 rad and its sideways motion by 3 sin(0.01) m."""
    n = 20
    truth = Trajectory.from_se2(np.arange(n) * 6.0, np.column_stack([3.0 * np.arange(n), np.zeros(n), np.zeros(n)]))
    yaw = np.where(np.arange(n) % 2 == 0, 0.01, -0.01)
    dr = Trajectory.from_se2(np.arange(n) * 6.0, np.column_stack([3.0 * np.arange(n), np.zeros(n), yaw]))
    write_tum(folder / "truth" / "auv1.tum", truth)
    write_tum(folder / "baselines" / "auv1.dead_reckoning.tum", dr)


def _mixed(tmp_path: Path) -> list[Path]:
    """Correct registrations are unambiguous and well conditioned at any overlap; wrong ones reach high overlaps
    but are ambiguous or degenerate; guided ones are left out of the calibration."""
    rng = np.random.default_rng(1)
    good = [(float(rng.uniform(0.4, 0.8)), 0.6, float(rng.uniform(0.6, 0.8)), 0.4, True, False) for _ in range(40)]
    aliased = [(float(rng.uniform(0.4, 0.9)), 0.7, float(rng.uniform(0.9, 1.0)), 0.4, False, False) for _ in range(60)]
    degenerate = [(float(rng.uniform(0.5, 0.9)), 0.7, 0.7, float(rng.uniform(0.0, 0.04)), False, False) for _ in range(30)]
    guided = [(0.99, 1.0, 0.1, 0.9, False, True)] * 10
    return [_run(tmp_path / "a", good[:20] + aliased[:30] + guided), _run(tmp_path / "b", good[20:] + aliased[30:] + degenerate)]


def test_the_chosen_gates_pass_every_correct_registration_and_no_wrong_one(tmp_path: Path) -> None:
    attempts = load_attempts(_mixed(tmp_path))
    assert len(attempts.correct) == 130 and int(attempts.correct.sum()) == 40
    chosen = calibrate(attempts, precision=1.0)
    assert chosen.passed_correct == 40 and chosen.passed_wrong == 0
    assert 0.8 <= chosen.ambiguity_max < 0.9 and chosen.conditioning_min >= 0.05
    assert chosen.overlap_min <= 0.4  # the loosest overlap gate: correct ones reach only 0.4
    RegistrationConfig(**chosen.as_config())  # valid config values
    # an overlap gate alone cannot separate them
    alone = [g for g in sweep(attempts) if g.ambiguity_max == 1.0 and g.conditioning_min == 0.0 and g.target_overlap_min == 0.0]
    assert all(g.precision < 0.5 for g in alone if g.passed_correct == 40)


def test_calibrate_command_writes_the_gates_as_config(tmp_path: Path) -> None:
    runs = _mixed(tmp_path)
    out = tmp_path / "gates.yaml"
    r = CliRunner().invoke(app, ["calibrate", *map(str, runs), "--precision", "0.99", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "40 correct" in r.output
    gates = yaml.safe_load(out.read_text())["usv"]["registration"]
    assert set(gates) == {"overlap_min", "ambiguity_max", "conditioning_min", "target_overlap_min", "accuracy_sigmas"}
    assert gates["accuracy_sigmas"] == pytest.approx([0.3, 0.2, 0.02])
    step = yaml.safe_load(out.read_text())["usv"]["graph"]["min_odometry_sigmas"]
    assert step == pytest.approx([0.0, 3.0 * np.sin(0.01), 0.02], abs=2e-4)


def test_the_guided_gate_is_the_loosest_at_the_wanted_precision(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    right = [(float(rng.uniform(0.72, 0.95)), 0.8, 0.9, 0.5, True, True) for _ in range(30)]
    near_misses = [(float(rng.uniform(0.3, 0.62)), 0.8, 0.9, 0.5, False, True) for _ in range(30)]
    guided = load_attempts([_run(tmp_path / "g", right + near_misses)], guided=True)
    assert len(guided.correct) == 60
    gate = guided_overlap_min(guided, 0.99)
    assert gate is not None and max(o for o, *_ in near_misses) < gate <= min(o for o, *_ in right)
    assert guided_overlap_min(load_attempts([_run(tmp_path / "w", near_misses)], guided=True), 0.99) is None
    assert dead_reckoning_step_sigmas([tmp_path / "g"])[2] == pytest.approx(0.02, abs=1e-9)


def test_the_guided_overlap_gate_counts_only_what_the_other_gates_pass(tmp_path: Path) -> None:
    """Around a guess the ambiguity gate applies too: wrong fits that it refuses do not push the overlap gate up."""
    rng = np.random.default_rng(3)
    right = [(float(rng.uniform(0.5, 0.95)), 0.8, 0.7, 0.5, True, True) for _ in range(30)]
    ambiguous = [(float(rng.uniform(0.5, 0.8)), 0.8, 0.99, 0.5, False, True) for _ in range(30)]
    guided = load_attempts([_run(tmp_path / "g", right + ambiguous)], guided=True)
    alone = guided_overlap_min(guided, 0.99)
    gates = Gates(0.9, 0.92, 0.0, 0.0, 0, 0, 0)
    with_others = guided_overlap_min(guided, 0.99, gates)
    assert alone is not None and alone > max(o for o, *_ in ambiguous)
    assert with_others is not None and with_others <= min(o for o, *_ in right) < alone
    assert guided_overlap_min(guided, 0.99, Gates(0.9, 0.6, 0.0, 0.0, 0, 0, 0)) is None  # nothing correct passes


def test_runs_without_labels_or_features_are_refused(tmp_path: Path) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "closures.json").write_text("[]")
    with pytest.raises(WaterlineError, match="waterline eval"):
        load_attempts([bare])
    old = _run(tmp_path / "old", [(0.9, 0.9, 0.5, 0.5, True, False)])
    entries = json.loads((old / "closures.json").read_text())
    del entries[0]["ambiguity"]
    (old / "closures.json").write_text(json.dumps(entries))
    with pytest.raises(WaterlineError, match="older replay"):
        load_attempts([old])
    wrong_only = _run(tmp_path / "wrong", [(0.9, 0.9, 0.5, 0.5, False, False)])
    with pytest.raises(WaterlineError, match="no correct registration"):
        calibrate(load_attempts([wrong_only]), 0.9)
    r = CliRunner().invoke(app, ["calibrate", str(bare)])
    assert r.exit_code == EXIT_DATA_ERROR
