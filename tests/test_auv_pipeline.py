"""The AUV half from a recording: units in, modem frames out, and the frames decode to what was encoded."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.replay import ReplaySource
from onboard_auv.pipeline import AuvPipeline
from protocol.contacts import decode_contacts
from protocol.frames import Reassembler
from protocol.message import decode_message
from tools.config import WaterlineConfig


def test_recording_replays_into_frames_that_decode_to_the_sent_messages(short_mission: Path) -> None:
    cfg = WaterlineConfig()
    src = ReplaySource([short_mission], topics=["/auv1/dvl/raw", "/auv1/imu/raw", "/auv1/mavlink/raw", "/auv1/oculus/raw"])
    pipe = AuvPipeline("auv1", 1, src.info, cfg.auv, cfg.frames)
    frames = [f for msg in src for f in pipe.process(msg)]
    assert pipe.keyframes and all(f.topic == "/auv1/modem/tx" for f in frames)
    assert all(len(f.data) == cfg.frames.frame_size for f in frames)
    assert len(frames) == sum(k.frames for k in pipe.keyframes)
    rx = Reassembler(cfg.frames)
    got = [decode_message(payload) for f in frames for _, _, payload in rx.feed(f.data, f.log_time * 1e-9)]
    assert got == [k.message for k in pipe.keyframes]
    # the pose is the EKF's, the contacts decode to the CFAR cells of a real ping
    with_sonar = [m for m in got if m.sonar.n_ranges > 0]
    assert with_sonar
    for m in with_sonar:
        cells, shape = decode_contacts(m.contacts)
        assert shape == (m.sonar.n_ranges, m.sonar.n_beams)
        assert len(cells) == 0 or (cells.min() >= 0 and np.all(cells.max(axis=0) < np.array(shape)))
    assert pipe.stats.rejected == {} and pipe.stats.units["dvl"] > 0 and pipe.stats.units["oculus"] > 0
