"""``waterline ablation``'s train / test seed split."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.errors import ConfigError
from tools.ablation import parse_seeds, run_ablation
from tools.config import WaterlineConfig


def test_seed_ranges_parse_and_bad_ones_are_clear_errors() -> None:
    assert parse_seeds("0-3") == [0, 1, 2, 3] and parse_seeds("7") == [7] and parse_seeds(" 2 - 2 ") == [2]
    for bad in ("3-1", "a-b", "-1", "1-", ""):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_train_and_test_seeds_must_be_disjoint(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="disjoint"):
        run_ablation(tmp_path, ["harbor"], [0, 1], [1, 2], 10.0, 1, WaterlineConfig(), log=lambda _: None)
    assert not (tmp_path / "missions").exists()  # refused before simulating anything
