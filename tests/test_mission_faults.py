"""A short simulated mission under faults: a lossy, corrupting link with authenticated frames, strangers' frames,
and ``waterline replay`` killed with SIGKILL. One simulated mission (harbor, 6 s, 1 AUV) serves every test.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_usv.pipeline import UsvPipeline
from onboard_usv.sonar import sonar_points
from protocol.config import FrameConfig
from protocol.frames import fragment
from protocol.message import decode_message, encode_message
from tests.helpers.missions import FAULTS
from tools.config import WaterlineConfig
from tools.mission_replay import ReplayResult, run_replay
from tools.sim.cli import sim

ROOT = Path(__file__).parents[1]
KEY = "harbor-team-key-1"


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("faults") / "harbor.mcap"
    sim("harbor", 3, 6, 1, out)
    return out


def _cfg(key: str | None = None, **link: float) -> WaterlineConfig:
    """Defaults, with keyframes every 0.2 m / 0.3 s so that 6 s give a dozen keyframe messages, and 256-byte frames
    without erasure coding (``parity: 0``): a message is two or three frames, so the link loses some messages
    for these tests to count and delivers others whole."""
    cfg = WaterlineConfig()
    kf = cfg.auv.keyframes.model_copy(update={"translation_m": 0.2, "min_interval_s": 0.3})
    return cfg.model_copy(
        update={
            "replay": cfg.replay.model_copy(update={"link": cfg.replay.link.model_copy(update=link)}),
            "auv": cfg.auv.model_copy(update={"keyframes": kf}),
            "frames": FrameConfig(key=key, parity=0.0, frame_size=256),
        }
    )


@pytest.fixture(scope="module")
def faulty(mission: Path, tmp_path_factory: pytest.TempPathFactory) -> ReplayResult:
    return run_replay([mission], tmp_path_factory.mktemp("faulty"), _cfg(KEY, **FAULTS))


@pytest.mark.slow
def test_lossy_link_with_a_key_completes_and_accepts_only_what_was_sent(faulty: ReplayResult) -> None:
    ((robot, auv),) = faulty.auv_pipes.items()
    sent = {k.message.keyframe_index: decode_message(encode_message(k.message)) for k in auv.keyframes}
    got = faulty.result.auv_keyframes[robot]
    assert len(sent) >= 8 and 1 <= len(got) < len(sent)  # 30 % frame loss loses most multi-frame messages
    for kf in got:  # every accepted keyframe is exactly one the AUV sent (pose, covariance, contacts)
        m = sent[kf.index]
        assert kf.stamp == m.stamp and kf.own == (m.pose[0], m.pose[1], m.pose[5]) and kf.z == m.pose[2]
        np.testing.assert_array_equal(kf.covariance, m.covariance_matrix())
        np.testing.assert_array_equal(kf.points, sonar_points(m, WaterlineConfig().usv.submaps))
    assert [k.index for k in got] == sorted({k.index for k in got})
    # metrics count what the link did and what the frame layer dropped
    link, frames = faulty.metrics["auvs"][robot]["link"], faulty.metrics["frames"]
    assert link["sent"] == auv.stats.frames_sent and link["lost"] > 0 and link["duplicated"] > 0 and link["corrupted"] > 0
    assert frames["frames"] == link["delivered"] == link["sent"] - link["lost"] + link["duplicated"]
    assert frames["rejected_crc"] == link["corrupted"]  # 1-3 flipped bits never pass the CRC-16
    assert frames["rejected_auth"] == frames["rejected_message"] == 0
    assert frames["accepted"] + frames["rejected"] == frames["frames"] and frames["duplicates"] > 0
    assert frames["messages"] == faulty.metrics["messages_received"][robot] + faulty.metrics["messages_rejected"]
    assert frames["incomplete"] > 0 and faulty.result.frames_pending == 0  # counted at the end of the run
    assert (faulty.out_dir / "metrics.json").is_file()


@pytest.mark.slow
def test_usv_with_a_key_rejects_and_counts_strangers_frames(mission: Path, faulty: ReplayResult) -> None:
    ((robot, auv),) = faulty.auv_pipes.items()
    robot_id = auv.robot_id
    payloads = [encode_message(k.message) for k in auv.keyframes]
    usv = UsvPipeline(faulty.usv, ReplaySource([mission]).info, _cfg().usv, FrameConfig(key=KEY), {robot_id: robot})

    n = 0
    for sender in (FrameConfig(), FrameConfig(key="another-team-key")):  # no key; another team's key
        for seq, p in enumerate(payloads):
            for f in fragment(p, robot_id, 1000 + seq, sender):
                usv.process(RawMessage(f"/{faulty.usv}/modem/rx", f, 10**18 + n))
                n += 1
    st = usv.auvs.reassembler.stats
    assert n > 0 and st.rejected_auth == n and st.accepted == st.messages == 0
    assert usv.auvs.chains[robot] == []
    # the right key still gets in after the strangers
    for f in fragment(payloads[0], robot_id, 5000, FrameConfig(key=KEY)):
        usv.process(RawMessage(f"/{faulty.usv}/modem/rx", f, 10**18 + n))
    assert [k.index for k in usv.auvs.chains[robot]] == [0] and st.messages == 1


@pytest.mark.slow
def test_sigkill_of_waterline_replay_leaves_the_input_intact(mission: Path, tmp_path: Path) -> None:
    before = hashlib.sha256(mission.read_bytes()).hexdigest()
    n_before = sum(1 for _ in ReplaySource([mission]))
    rng = np.random.default_rng(int(time.time()))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for k, delay in enumerate(rng.uniform([1.0, 3.0], [3.0, 6.0])):
        proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from tools.cli import main; main()",
                "replay",
                str(mission),
                "--out",
                str(tmp_path / f"run{k}"),
            ],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            time.sleep(float(delay))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        assert proc.returncode in (-signal.SIGKILL, 0), f"replay killed after {delay:.1f} s exited {proc.returncode}"
    assert hashlib.sha256(mission.read_bytes()).hexdigest() == before
    src = ReplaySource([mission])
    assert sum(1 for _ in src) == n_before and [r.error for r in src.reports] == [""]
