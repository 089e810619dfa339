"""An AUV that reboots mid-mission (keyframe counter and own frame start again): the USV starts a new segment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.pipeline import UsvPipeline
from onboard_usv.segments import base_robot, segment_name
from tools.config import WaterlineConfig
from tools.evaluate import evaluate_run
from tools.run_loop import RunStats
from tools.run_outputs import write_outputs


def test_segment_names_round_trip() -> None:
    assert segment_name("auv1", 0) == "auv1" and base_robot("auv1") == "auv1"
    assert segment_name("auv1", 2) == "auv1.boot2" and base_robot("auv1.boot2") == "auv1"
    assert base_robot("sub.boot0") == "sub.boot0"  # not a segment name


def test_rebooted_auv_starts_a_new_segment_and_late_frames_of_the_old_one_are_dropped(
    short_mission: Path, tmp_path: Path
) -> None:
    base = WaterlineConfig()
    # a keyframe every second (the 1-s interval the frames' sequence numbers rely on across reboots)
    auv_cfg = base.auv.model_copy(update={"keyframes": base.auv.keyframes.model_copy(update={"translation_m": 0.3})})
    src = ReplaySource([short_mission])
    msgs = list(src)
    auv_times = [m.log_time for m in msgs if m.robot == "auv1"]
    reboot_at = auv_times[len(auv_times) // 2]
    before = AuvPipeline("auv1", 1, src.info, auv_cfg, base.frames)
    after = AuvPipeline("auv1", 1, src.info, auv_cfg, base.frames)  # the same vehicle after a reboot
    units: list[RawMessage] = []
    old_messages: list[list[RawMessage]] = []  # the frames of each keyframe message sent before the reboot
    for m in msgs:
        if m.robot == "usv":
            units.append(m)
        elif m.robot == "auv1":
            frames = (before if m.log_time < reboot_at else after).process(m)
            rx = [RawMessage("/usv/modem/rx", f.data, f.log_time + 200_000_000) for f in frames]
            if m.log_time >= reboot_at:
                units += rx
            elif rx:
                old_messages.append(rx)
    late = old_messages.pop()  # the old segment's last keyframe reaches the USV only after the reboot
    units += [f for rx in old_messages for f in rx] + [RawMessage(f.topic, f.data, reboot_at + 2_500_000_000) for f in late]
    units.sort(key=lambda m: m.log_time)
    n_before, n_after = len(before.keyframes), len(after.keyframes)
    assert n_before >= 2 and n_after >= 2, (n_before, n_after)
    print("keyframes before and after the reboot:", n_before, n_after)

    pipe = UsvPipeline("usv", src.info, base.usv, base.frames, {1: "auv1"})
    for m in units:
        pipe.process(m)
    pipe.finish()
    assert pipe.auvs.stats.auv_restarts == {"auv1": 1}
    assert pipe.auvs.stats.keyframes_dropped == {"auv1": 1}  # the late keyframe of the old segment, not the new ones
    assert [k.index for k in pipe.auvs.chains["auv1"]] == list(range(n_before - 1))
    assert [k.index for k in pipe.auvs.chains["auv1.boot1"]] == list(range(n_after))
    # the new segment is its own robot in the graph: its own frame, not chained to the old segment
    est = pipe.graph.estimate()
    assert {"usv", "auv1", "auv1.boot1"} <= set(est)
    own = np.array([k.own for k in pipe.auvs.chains["auv1.boot1"]])
    np.testing.assert_allclose(est["auv1.boot1"].xy, own[:, :2], atol=1e-6)

    out = tmp_path / "out"
    write_outputs(
        out, pipe.result(), RunStats(units=len(units), first_ns=units[0].log_time, last_ns=units[-1].log_time, wall_s=1.0), base
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["auv_restarts"] == {"auv1": 1}
    assert metrics["keyframes"]["auv1.boot1"] == n_after
    assert (out / "trajectories" / "auv1.boot1.tum").is_file()
    result = evaluate_run(out, [short_mission])  # the segment is scored against auv1's ground truth
    assert result["multi_robot"]["auv1.boot1"]["self_aligned"]["rmse"] < 0.5
