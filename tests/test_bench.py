"""``waterline bench``: the suite runs on a subset of modules and writes rows of one shape (speed is not checked)."""

from __future__ import annotations

import ast
import json
import logging
import math
import tomllib
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from benchmarks.suite import MODULES, BenchRow, format_table, run_suite, timed_row
from protocol.errors import ConfigError
from tools.cli import PLUGIN_GROUP, add_plugin_commands, app

ROOT = Path(__file__).parents[1]
ROW_KEYS = {
    "module",
    "case",
    "calls",
    "median_ms",
    "p90_ms",
    "max_ms",
    "budget_ms",
    "target_ms",
    "extra",
    "margin",
    "meets_target",
}


def _declared_commands() -> list[EntryPoint]:
    """The ``waterline.commands`` entry points as pyproject.toml declares them (what an install registers)."""
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"][PLUGIN_GROUP]
    return [EntryPoint(name=name, value=value, group=PLUGIN_GROUP) for name, value in declared.items()]


@pytest.fixture(scope="module", autouse=True)
def _bench_command() -> None:
    add_plugin_commands(app, _declared_commands())


def test_bench_is_a_declared_plugin_command_and_tools_never_import_benchmarks() -> None:
    assert "bench" in {ep.name for ep in _declared_commands()}
    for path in sorted((ROOT / "tools").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            assert not any(n == "benchmarks" or n.startswith("benchmarks.") for n in names), f"{path} imports {names}"


def test_plugin_loader_adds_loadable_commands_once_and_skips_broken_ones(caplog: pytest.LogCaptureFixture) -> None:
    target = typer.Typer()
    target.command(name="info")(lambda: None)

    @target.command()
    def frame_decode() -> None:  # named by typer from the function: frame-decode
        """Taken."""

    plugins = [
        EntryPoint(name="bench", value="benchmarks.cli:bench", group=PLUGIN_GROUP),
        EntryPoint(name="info", value="benchmarks.cli:bench", group=PLUGIN_GROUP),  # taken: kept as it is
        EntryPoint(name="frame-decode", value="benchmarks.cli:bench", group=PLUGIN_GROUP),
        EntryPoint(name="gone", value="benchmarks.no_such_module:cmd", group=PLUGIN_GROUP),
        EntryPoint(name="typo", value="benchmarks.cli:no_such_function", group=PLUGIN_GROUP),
    ]
    with caplog.at_level(logging.WARNING):
        assert add_plugin_commands(target, plugins) == ["bench"]
    assert "'gone'" in caplog.text and "'typo'" in caplog.text
    assert add_plugin_commands(target, plugins) == []
    assert [c.name for c in target.registered_commands] == ["info", None, "bench"]
    r = CliRunner().invoke(target, ["bench", "--help"])
    assert r.exit_code == 0 and "--quick" in r.output and "--json" in r.output and "--only" in r.output


def test_cli_bench_quick_subset_prints_a_table_and_writes_json_rows(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    r = CliRunner().invoke(app, ["bench", "--quick", "--only", "compression", "--only", "candidates", "--json", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["quick"] is True and doc["machine"]["cores"] >= 1 and doc["machine"]["python"]
    rows = doc["rows"]
    assert [row["module"] for row in rows] == ["compression", "compression+framing"] * 2 + ["candidates"]
    for row in rows:
        assert set(row) == ROW_KEYS
        assert isinstance(row["calls"], int) and row["calls"] > 0
        assert 0 < row["median_ms"] <= row["p90_ms"] <= row["max_ms"]
        assert math.isclose(row["margin"], row["budget_ms"] / row["median_ms"])
        assert row["meets_target"] == (None if row["target_ms"] is None else row["median_ms"] <= row["target_ms"])
        assert f"| {row['module']} | {row['case']} | {row['calls']} |" in r.output
    assert [row["target_ms"] for row in rows if row["module"] == "compression"] == [1.0, 1.0]


def test_run_suite_keeps_the_order_asked_for_and_rejects_unknown_modules() -> None:
    rows = run_suite(quick=True, only=["cfar", "compression"])
    assert [r.module for r in rows][0] == "cfar" and {r.module for r in rows[1:]} == {"compression", "compression+framing"}
    assert all(isinstance(r, BenchRow) for r in rows)
    with pytest.raises(ConfigError, match="registraton"):
        run_suite(quick=True, only=["registraton"])
    r = CliRunner().invoke(app, ["bench", "--only", "nope"])
    assert r.exit_code == 2 and "unknown benchmark module" in r.output


def test_rows_from_timings_and_the_table() -> None:
    row = timed_row("m", "case", [3.0, 1.0, 2.0, 10.0], budget_ms=100.0, target_ms=2.0, hits=3)
    assert (row.calls, row.median_ms, row.max_ms) == (4, 2.5, 10.0)
    assert row.p90_ms == pytest.approx(7.9)
    assert row.margin == 40.0 and row.meets_target is False
    assert timed_row("m", "c", [1.0], 10.0).meets_target is None
    table = format_table([row])
    assert table.splitlines()[2] == "| m | case | 4 | 2.5 | 7.9 | 10 | 100 | 40x | 2 MISSED | hits=3 |"
    assert set(MODULES) == {"velodyne", "lidar", "cfar", "compression", "candidates", "registration", "pcm", "graph", "replay"}


def test_field_table_rows_from_an_evaluated_run(tmp_path, capsys) -> None:
    import json

    from benchmarks import field_table

    stats = {"mae": 1.0, "rmse": 1.25, "final": 2.0, "n": 10}
    ev = {
        "multi_robot": {
            "usv": {"self_aligned": stats | {"rmse": 0.5}, "usv_aligned": stats | {"rmse": 0.5}, "in_usv_frame": True},
            "auv1": {"self_aligned": stats, "usv_aligned": stats | {"rmse": 0.75}, "in_usv_frame": True},
            "auv2": {"self_aligned": stats, "in_usv_frame": False},
        },
        "dead_reckoning": {"auv1": {"self_aligned": stats | {"rmse": 1.5}}, "auv2": {"self_aligned": stats}},
        "single_robot": {"auv1": {"self_aligned": stats | {"rmse": 1.4}}},
        "loop_closures": {"per_robot": {"auv1": {"accepted_correct": 9, "accepted": 10}}},
        "inter_auv_closures": {"correct": [True, False, True]},
    }
    pair = {"robot_a": "auv1", "robot_b": "auv2"}
    between = [pair | {"accepted": True}, pair | {"accepted": True}, pair | {"accepted": False}]
    (tmp_path / "inter_auv_closures.json").write_text(json.dumps(between))
    metrics = {"keyframes": {}, "merges": {"auv1": 2}, "unmerges": {"auv1": 1}, "realtime_factor": 0.5}
    (tmp_path / "eval.json").write_text(json.dumps(ev))
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    field_table.main([f"harbour s1={tmp_path}"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[2] == "| harbour s1 | auv1 | yes | 0.75 | 1.50 | 1.40 | 9/10 | 1/2 | 0.50 | 2 / 1 | 0.50 |"
    assert lines[3] == "| harbour s1 | auv2 | no | 1.25 own | 1.25 | - | 0/0 | 1/2 | 0.50 | 0 / 0 | 0.50 |"
    assert lines[-1].startswith("printed on: ")
    (tmp_path / "eval.json").unlink()
    with pytest.raises(SystemExit, match="has no eval.json"):
        field_table.main([f"harbour s1={tmp_path}"])


def test_the_graph_benchmark_mission_merges_its_auvs() -> None:
    from benchmarks.bench_graph import run_mission

    res = run_mission(2, 240.0)
    assert res["merged"] == 2 and res["closures"] >= 2
    assert len(res["update_ms"]) == res["keyframes"]
    assert 0.0 < res["usv_rmse_m"] < 5.0 and 0.0 < res["auv_rmse_m"] < 5.0  # merged keyframes against the truth


def test_the_incremental_graph_ends_at_the_batch_optimum_of_the_benchmark_mission() -> None:
    from benchmarks.bench_graph import run_mission

    res = run_mission(2, 600.0, seed=1)  # at GTSAM's relinearisation threshold 0.1 its error ends 1.24x the optimum's
    assert 1.0 <= res["error_ratio"] < 1.02
