"""The link-fault criterion on a mission where the AUV merges: with 30 % frame loss plus duplicates,
reordering and bit flips, each merged AUV's RMSE stays within 1.5x its lossless value (default frames:
erasure-coded, ``parity: 1.0``). The long variant is ``python -m benchmarks.link_faults`` on the demo mission."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.link_faults import compare
from tests.helpers.missions import FAULTS, merging_config

pytestmark = pytest.mark.slow


def test_rmse_under_link_faults_within_1_5x_of_lossless(merging_mission: Path, tmp_path: Path) -> None:
    rows = compare(merging_mission, tmp_path, FAULTS, base=merging_config())
    (row,) = rows
    print(row)
    assert row["rmse_lossless"] is not None, "the AUV should merge on this mission"
    assert row["rmse_lossy"] is not None, "the AUV no longer merges under link faults"
    assert row["ratio"] <= 1.5, row
    link = row["link"]
    assert link["lost"] > 0.2 * link["sent"] and link["corrupted"] > 0 and link["duplicated"] > 0
    assert 0 < row["keyframes_received"] <= row["keyframes_sent"]
