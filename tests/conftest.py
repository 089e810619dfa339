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
    """A 4 s simulated harbour mission with one AUV (raw sensors + ground truth), shared by the end-to-end tests:
    the ideal world, where every robot stamps with one clock (tests that build a USV's recording from the AUV's
    frames rely on it; field realism, robot clocks included, has its own tests)."""
    from tools.cli import app

    out = tmp_path_factory.mktemp("short_mission") / "harbor.mcap"
    r = CliRunner().invoke(
        app, ["sim", "harbor", "--seed", "2", "--duration", "4", "--auvs", "1", "--out", str(out), "--realism", "ideal"]
    )
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="session")
def merging_mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The mission of ``tests.helpers.missions.MERGING_MISSION`` (90 s harbour, one AUV that merges after about
    80 s), simulated once per session for every slow test that needs an AUV merged into the USV's frame. The
    ideal world: the bounds of those tests were measured there."""
    from tests.helpers.missions import MERGING_MISSION as M
    from tools.sim.cli import sim
    from tools.sim.config import SimConfig

    out = tmp_path_factory.mktemp("merging") / M.file_name()
    sim(M.env, M.seed, M.duration_s, M.auvs, out, cfg=SimConfig(realism="ideal"))
    return out
