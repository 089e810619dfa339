"""The one YAML config: defaults dump and load back, examples validate, bad files give one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from protocol.errors import ConfigError
from tools.cli import app
from tools.config import WaterlineConfig, dump_defaults, load_config
from tools.live_run import load_live_config

EXAMPLES = Path(__file__).parents[1] / "tools" / "examples"


def test_defaults_round_trip_and_cover_every_stage(tmp_path: Path) -> None:
    path = tmp_path / "cfg.yaml"
    r = CliRunner().invoke(app, ["config", "dump", "-o", str(path)])
    assert r.exit_code == 0, r.output
    data = yaml.safe_load(path.read_text())
    assert set(data) == set(WaterlineConfig.model_fields)
    assert {"recording", "frames", "replay", "auv", "usv", "sim", "live", "team"} <= set(data)
    assert {"cfar", "ekf", "keyframes", "depth"} <= set(data["auv"])
    assert {"registration", "pcm", "graph", "odometry", "candidates", "submaps"} <= set(data["usv"])
    assert load_config(path) == WaterlineConfig()
    assert dump_defaults().count("\n") > 100


@pytest.mark.parametrize("name", ["live_auv1.yaml", "live_usv.yaml"])
def test_example_live_configs_validate(name: str) -> None:
    _, live = load_live_config(EXAMPLES / name)
    assert live.robots


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("usv: {registration: {cell_m: -1}}", "usv.registration.cell_m"),
        ("nonsense_section: 3", "nonsense_section"),
        ("[1, 2", "not valid YAML"),
        ("- a\n- b", "mapping"),
    ],
)
def test_bad_configs_name_the_problem(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(path)
    r = CliRunner().invoke(app, ["config", "check", str(path)])
    assert r.exit_code == 2 and match in r.output


def test_keys_renamed_to_carry_their_units_are_still_read_with_a_warning() -> None:
    from onboard_usv.config import UsvConfig

    with pytest.warns(DeprecationWarning, match="cell_m"):
        old = UsvConfig.model_validate({"submaps": {"cell": 0.3}, "odometry": {"voxel_size": 2.0}})  # two warnings
    assert old.submaps.cell_m == 0.3 and old.odometry.voxel_size_m == 2.0
    with pytest.raises(ValueError, match="both 'cell' and its new name 'cell_m'"):
        UsvConfig.model_validate({"registration": {"cell": 0.3, "cell_m": 0.4}})
