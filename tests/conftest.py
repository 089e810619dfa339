"""Shared fixtures: the real captures shipped with the tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

TESTS = Path(__file__).parent
REAL = TESTS / "data" / "real"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    """Folder of the real captures (listed, with sources and licences, in its SOURCES.md)."""
    return REAL


@pytest.fixture(scope="session")
def short_mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s simulated harbour mission with one AUV (raw sensors + ground truth), shared by the end-to-end tests."""
    from tools.cli import app

    out = tmp_path_factory.mktemp("short_mission") / "harbor.mcap"
    r = CliRunner().invoke(app, ["sim", "harbor", "--seed", "2", "--duration", "4", "--auvs", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out
