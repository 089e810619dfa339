"""The offline acceptance sweep on a synthetic never-merge run: a true frame offset and an alias backed by the
same source places, the rival test keeping them apart, and a false merge reported as one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from benchmarks.acceptance_sweep import outcomes
from onboard_usv.config import UsvConfig
from onboard_usv.outputs import write_tum
from protocol.geometry import se2_between, se2_compose
from protocol.trajectory import Trajectory


def _run(folder: Path, true_sources: list[int], alias_sources: list[int]) -> Path:
    """USV keyframes 0..9 along x (1 m apart), AUV dead reckoning 0..99 along y; the AUV's frame lies at (5, 0, 0)
    in the USV's (truth) and at (15, 0, 0) for the alias. Each source keyframe is registered to USV keyframes 2 and 7."""
    usv = [(float(i), 0.0, 0.0) for i in range(10)]
    auv = [(0.0, 0.5 * i, 0.0) for i in range(100)]
    write_tum(folder / "trajectories" / "usv.tum", Trajectory.from_se2(np.arange(10.0), usv))
    write_tum(folder / "baselines" / "auv1.dead_reckoning.tum", Trajectory.from_se2(100.0 + np.arange(100.0), auv))
    closures, correct = [], []
    for offset, sources, ok in (((5.0, 0.0, 0.0), true_sources, True), ((15.0, 0.0, 0.0), alias_sources, False)):
        for s in sources:
            for u in (2, 7):
                pose = se2_between(usv[u], se2_compose(offset, auv[s]))
                closures.append(
                    {
                        "robot": "auv1",
                        "gate": True,
                        "guided": False,
                        "overlap": 0.95,
                        "ambiguity": 0.5,
                        "pose": list(pose),
                        "usv_stamp": float(u),
                        "auv_stamp": 100.0 + s,
                        "auv_index": s,
                        "usv_index": u,
                    }
                )
                correct.append(ok)
    order = np.random.default_rng(0).permutation(len(closures))  # arrival order mixes the two offsets
    (folder / "closures.json").write_text(json.dumps([closures[i] for i in order]))
    (folder / "eval.json").write_text(json.dumps({"loop_closures": {"correct": [correct[i] for i in order]}}))
    (folder / "metrics.json").write_text(json.dumps({"usv": "usv"}))
    return folder


def test_the_sweep_merges_on_the_truth_and_the_rival_test_holds_back_an_alias(tmp_path: Path) -> None:
    cfg = UsvConfig()
    run = _run(tmp_path / "tie", [0, 40, 80], [0, 40, 80])
    plain = outcomes(run, cfg, 0.9, 0.92, None, every=2)["auv1"]
    assert plain.gated == 12 and plain.correct == 6
    guarded = outcomes(run, cfg, 0.9, 0.92, 2.0, every=2)["auv1"]
    assert not guarded.merged_at_end and guarded.verdict() == "-"
    # ties in size go to the clique found first, so without the rival test a merge can be on either offset
    assert plain.merged_at_end and plain.kept_at_end == 6
    lone = outcomes(_run(tmp_path / "lone", [0, 40, 80], [40]), cfg, 0.9, 0.92, 2.0)["auv1"]
    assert lone.merged_at_end and not lone.false_merge and lone.kept_correct_at_end == lone.kept_at_end == 6
    alias = outcomes(_run(tmp_path / "alias", [40], [0, 40, 80]), cfg, 0.9, 0.92, None)["auv1"]
    assert alias.false_merge and alias.verdict().startswith("FALSE")
    assert outcomes(run, cfg, 0.99, 0.92, None)["auv1"].gated == 0  # the overlap gate applies
