"""Shared fixtures: the real captures shipped with the tests."""

from __future__ import annotations

from pathlib import Path

import pytest

TESTS = Path(__file__).parent
REAL = TESTS / "data" / "real"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    """Folder of the real captures (copied from shared/data/real; see its SOURCES.md)."""
    return REAL
