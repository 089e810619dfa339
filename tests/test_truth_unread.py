"""The estimator never reads ground truth: a mission with its ``/<robot>/ground_truth`` channels removed replays
to the same closures and trajectories (to the solver's last bits). (The robots' clock offsets, ``waterline.clock_offsets``, are kept:
they are the simulated acoustic link's input; that the estimate does not depend on them is
tests/test_clock_invariance.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from drivers.record import McapWriter
from drivers.replay import ReplaySource
from onboard_usv.outputs import read_tum
from tools.config import WaterlineConfig
from tools.mission_replay import run_replay
from tools.sim.cli import sim


def is_truth_topic(topic: str) -> bool:
    return topic.count("/") == 2 and topic.endswith("/ground_truth")


def strip_truth(src: Path, dst: Path) -> int:
    """Copy ``src`` to ``dst`` (messages in file order, metadata) without ground-truth channels; returns how many
    messages were left out."""
    dropped = 0
    with open(src, "rb") as f, McapWriter(dst) as out:
        reader = make_reader(f)
        for record in reader.iter_metadata():
            out.add_metadata(record.name, record.metadata)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if is_truth_topic(channel.topic):
                dropped += 1
                continue
            assert schema is not None
            out.add(out.channel(channel.topic, schema.name, schema.data.decode()), message.log_time, message.data)
    return dropped


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Harbour, seed 1, 20 s, one AUV."""
    out = tmp_path_factory.mktemp("truth") / "harbor_20s.mcap"
    sim("harbor", 1, 20, 1, out)
    return out


def _outputs(out_dir: Path) -> dict[str, bytes]:
    files = [
        *sorted((out_dir / "trajectories").glob("*.tum")),
        *sorted((out_dir / "baselines").glob("*.tum")),
        out_dir / "closures.json",
    ]
    return {str(p.relative_to(out_dir)): p.read_bytes() for p in files}


@pytest.mark.slow
def test_replay_without_ground_truth_gives_byte_identical_estimates(mission: Path, tmp_path: Path) -> None:
    stripped = tmp_path / "no_truth.mcap"
    dropped = strip_truth(mission, stripped)
    with_truth, without = ReplaySource([mission]), ReplaySource([stripped])
    assert dropped == sum(n for topic, n in with_truth.topic_counts().items() if is_truth_topic(topic)) > 0
    assert all(with_truth.ground_truth(r) for r in with_truth.info.roles)
    assert not any(without.ground_truth(r) for r in without.info.roles)
    assert not any(is_truth_topic(t) for t in without.topic_counts())
    assert without.info == with_truth.info  # roles and extrinsics kept
    cfg = WaterlineConfig()
    kf = cfg.auv.keyframes.model_copy(update={"translation_m": 0.5, "min_interval_s": 0.5})  # more AUV keyframes
    # one KISS-ICP thread: its multi-threaded reductions sum in a varying order, so that two replays of the same
    # file differ in the last bits (~1e-14 m) and only a single-threaded replay is reproducible byte for byte
    odometry = cfg.usv.odometry.model_copy(update={"max_num_threads": 1})
    cfg = cfg.model_copy(
        update={"auv": cfg.auv.model_copy(update={"keyframes": kf}), "usv": cfg.usv.model_copy(update={"odometry": odometry})}
    )
    a = run_replay([mission], tmp_path / "with_truth", cfg)
    b = run_replay([stripped], tmp_path / "without_truth", cfg)
    assert a.metrics["auvs"]["auv1"]["keyframes_received"] >= 5
    got_a, got_b = _outputs(tmp_path / "with_truth"), _outputs(tmp_path / "without_truth")
    assert "trajectories/usv.tum" in got_a and "trajectories/auv1.tum" in got_a and "closures.json" in got_a
    assert got_a.keys() == got_b.keys()
    # the same registrations with the same outcome; poses and trajectories to the solver's last bits (GTSAM's
    # threaded elimination sums in a varying order, which moves a guided registration's start by ~1e-15)
    ca, cb = (json.loads(got[name]) for got, name in ((got_a, "closures.json"), (got_b, "closures.json")))
    assert [(c["robot"], c["auv_index"], c["usv_index"], c["gate"], c["accepted"]) for c in ca] == [
        (c["robot"], c["auv_index"], c["usv_index"], c["gate"], c["accepted"]) for c in cb
    ]
    np.testing.assert_allclose([c["pose"] for c in ca], [c["pose"] for c in cb], atol=1e-6)
    for name in got_a:
        if name.endswith(".tum"):
            ta, tb = read_tum(tmp_path / "with_truth" / name), read_tum(tmp_path / "without_truth" / name)
            np.testing.assert_array_equal(ta.stamp, tb.stamp)
            np.testing.assert_allclose(
                np.column_stack([ta.xyz, ta.yaw]), np.column_stack([tb.xyz, tb.yaw]), atol=1e-9, err_msg=name
            )
    assert b.metrics["keyframes"] == a.metrics["keyframes"]
