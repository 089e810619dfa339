"""A USV ends where an uninterrupted inline run ends: killed and restarted from its own recording, or with loop
closure and the graph in a background thread (live), however long loop closure takes."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from drivers.record import Recorder
from onboard_usv.pipeline import UsvPipeline
from tests.helpers.missions import usv_units
from tools.config import WaterlineConfig
from tools.live_run import resume_from


def _final(pipe: UsvPipeline) -> tuple[int, dict[str, int], np.ndarray]:
    pipe.finish()
    est = pipe.graph.estimate()
    return len(pipe.lidar.keyframes), dict(pipe.auvs.stats.messages), est["usv"].se2


def test_restarted_usv_resumes_from_its_own_recording(short_mission: Path, tmp_path: Path) -> None:
    cfg = WaterlineConfig()
    units, src = usv_units(short_mission, cfg)
    ids = {1: "auv1"}
    whole = UsvPipeline("usv", src.info, cfg.usv, cfg.frames, ids)
    for m in units:
        whole.process(m)
    expected = _final(whole)

    cut = len(units) // 2
    rec_path = tmp_path / "usv_before_kill.mcap"
    with Recorder(rec_path, {"usv": "usv"}, {k: v for k, v in src.info.extrinsics.items() if k.startswith("usv.")}) as rec:
        for m in units[:cut]:
            rec.write(m)
    restarted = UsvPipeline("usv", src.info, cfg.usv, cfg.frames, ids)
    assert resume_from(restarted, [rec_path]) == cut
    for m in units[cut:]:
        restarted.process(m)
    got = _final(restarted)
    assert got[0] == expected[0] and got[1] == expected[1]
    np.testing.assert_allclose(got[2], expected[2], atol=1e-6)
    assert expected[0] >= 2


def test_background_loop_closure_gives_the_inline_result_and_never_holds_up_the_front_end(short_mission: Path) -> None:
    cfg = WaterlineConfig()
    kf = cfg.usv.keyframes.model_copy(update={"translation_m": 0.3, "min_interval_s": 0.2})  # many USV keyframes
    cfg = cfg.model_copy(update={"usv": cfg.usv.model_copy(update={"keyframes": kf})})
    units, src = usv_units(short_mission, cfg)
    ids = {1: "auv1"}
    inline = UsvPipeline("usv", src.info, cfg.usv, cfg.frames, ids)
    for m in units:
        inline.process(m)
    expected = _final(inline)

    live = UsvPipeline("usv", src.info, cfg.usv, cfg.frames, ids, background=True)
    release, entered = threading.Event(), threading.Event()
    add_target = live.closer.add_target

    def stuck(place, now_s):  # type: ignore[no-untyped-def]
        entered.set()
        release.wait()  # loop closure that takes as long as the test wants
        return add_target(place, now_s)

    live.closer.add_target = stuck  # type: ignore[method-assign]
    for m in units:  # every unit is taken while loop closure is stuck on the first keyframe
        live.process(m)
    assert entered.wait(30.0) and not release.is_set()
    n_front = len(live.lidar.keyframes)
    assert n_front >= expected[0] - 1 and n_front >= 3  # the front end kept up (one keyframe may still be buffered)
    assert len(live.graph.estimate()["usv"].index) == 1  # while the graph holds only the first keyframe
    release.set()
    got = _final(live)
    assert got[0] == expected[0] and got[1] == expected[1]
    np.testing.assert_allclose(got[2], expected[2], atol=1e-9)
    assert live.timings.ms["keyframe_latency"] and len(live.timings.ms["keyframe_latency"]) == len(
        inline.timings.ms["keyframe_latency"]
    )
