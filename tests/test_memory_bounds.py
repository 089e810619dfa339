"""What the USV keeps per keyframe is bounded: full-resolution LiDAR slices only for the submap window.

The long variant (a 1-hour, 1 USV + 4 AUV mission, RSS sampled) is ``python -m benchmarks.long_mission``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.loop_closer import LoopCloser
from onboard_usv.pipeline import UsvPipeline
from tools.config import WaterlineConfig


def test_usv_keeps_voxelised_slices_and_only_a_window_of_full_ones(short_mission: Path) -> None:
    cfg = WaterlineConfig()
    # a keyframe every 0.3 m so that the 4 s mission makes many more keyframes than the window holds
    usv_cfg = cfg.usv.model_copy(
        update={"keyframes": cfg.usv.keyframes.model_copy(update={"translation_m": 0.3, "min_interval_s": 0.2})}
    )
    src = ReplaySource([short_mission])
    pipe = UsvPipeline("usv", src.info, usv_cfg, cfg.frames, {1: "auv1"})
    full_sizes = []
    for msg in src:
        if msg.robot == "usv":
            before = len(pipe.lidar.keyframes)
            pipe.process(msg)
            if len(pipe.lidar.keyframes) > before:
                full_sizes.append(len(pipe.lidar._recent_slices[-1]))
    pipe.finish()
    window = usv_cfg.submaps.lidar_window
    n = len(pipe.lidar.keyframes)
    assert n >= window + 4, n
    assert len(pipe.lidar._recent_slices) == window + 1  # the window, not every keyframe
    assert all(
        kf.submap.points.ndim == 2 and kf.submap.points.shape[1] == 2 for kf in pipe.lidar.keyframes
    )  # each keyframe has its submap (a match target)
    assert sum(len(kf.submap.points) for kf in pipe.lidar.keyframes) > 0
    assert pipe.usv_revisits is not None and len(pipe.usv_revisits.places["usv"]) == n  # each offered for the USV's revisits
    closers = [pipe.closer, pipe.usv_revisits, *pipe.revisits.values()]
    assert len(closers) == 3 and all(c.scheduler.budget is pipe.budget for c in closers)  # one budget for all
    cell = usv_cfg.submaps.cell_m
    kept = 0
    for kf in pipe.lidar.keyframes:
        cells = np.floor(kf.map_points / cell).astype(np.int64)
        assert len(np.unique(cells, axis=0)) == len(kf.map_points)  # one point per occupied cell
        kept += len(kf.map_points)
    assert kept < 0.5 * sum(full_sizes)  # a real reduction over the full slices


def test_auv_submaps_beyond_the_cache_are_rebuilt_identically(short_mission: Path) -> None:
    cfg = WaterlineConfig()
    auv_cfg = cfg.auv.model_copy(
        update={"keyframes": cfg.auv.keyframes.model_copy(update={"translation_m": 0.3, "min_interval_s": 0.3})}
    )
    src = ReplaySource([short_mission])
    auv = AuvPipeline("auv1", 1, src.info, auv_cfg, cfg.frames)
    frames = [f for m in src if m.robot == "auv1" for f in auv.process(m)]
    small = cfg.usv.model_copy(update={"submaps": cfg.usv.submaps.model_copy(update={"sonar_cache": 2})})
    pipes = {n: UsvPipeline("usv", src.info, c, cfg.frames, {1: "auv1"}) for n, c in (("small", small), ("large", cfg.usv))}
    for pipe in pipes.values():
        for f in frames:
            pipe.process(RawMessage("/usv/modem/rx", f.data, f.log_time))
    n = len(pipes["small"].auvs.chains["auv1"])
    assert n >= 6 and len(pipes["small"].auvs._submaps) == 2 and len(pipes["large"].auvs._submaps) == n
    for pos in range(n):  # evicted ones come back the same
        small, large = pipes["small"].auvs.submap("auv1", pos), pipes["large"].auvs.submap("auv1", pos)
        np.testing.assert_array_equal(small.points, large.points)
        np.testing.assert_array_equal(small.views, large.views)
    held = pipes["small"].held_bytes()
    assert held["auv_submap_cache"] < pipes["large"].held_bytes()["auv_submap_cache"] and held["auv_points"] > 0


def test_auv_keyframes_share_one_bearing_table_while_the_sonar_setup_is_unchanged(short_mission: Path) -> None:
    cfg = WaterlineConfig()
    auv_cfg = cfg.auv.model_copy(
        update={"keyframes": cfg.auv.keyframes.model_copy(update={"translation_m": 0.3, "min_interval_s": 0.3})}
    )
    src = ReplaySource([short_mission])
    auv = AuvPipeline("auv1", 1, src.info, auv_cfg, cfg.frames)
    for m in src:
        if m.robot == "auv1":
            auv.process(m)
    with_sonar = [k.message.sonar for k in auv.keyframes if k.message.sonar.n_ranges]
    assert len(with_sonar) >= 4 and len({id(g) for g in with_sonar}) == 1


def test_every_robots_revisits_are_served_before_the_search_between_robots(short_mission: Path) -> None:
    """One budget: at a keyframe of any robot, every self-closer (the USV's and each AUV's) takes what the budget
    releases before the LiDAR-to-sonar search does."""
    cfg = WaterlineConfig()
    dense = {"translation_m": 0.3, "min_interval_s": 0.3}  # many keyframes in the 4 s mission
    auv_cfg = cfg.auv.model_copy(update={"keyframes": cfg.auv.keyframes.model_copy(update=dense)})
    usv_cfg = cfg.usv.model_copy(update={"keyframes": cfg.usv.keyframes.model_copy(update=dense)})
    src = ReplaySource([short_mission])
    pipe = UsvPipeline("usv", src.info, usv_cfg, cfg.frames, {1: "auv1"})
    calls: list[str] = []

    def recorded(name: str, closer: LoopCloser) -> None:
        run_due = closer.run_due

        def run(now_s: float) -> bool:
            calls.append(name)
            return run_due(now_s)

        closer.run_due = run  # type: ignore[method-assign]

    auvs = AuvPipeline("auv1", 1, src.info, auv_cfg, cfg.frames)
    hooked = False
    for msg in src:
        if msg.robot == "usv":
            pipe.process(msg)
        else:
            for frame in auvs.process(msg):
                pipe.process(RawMessage("/usv/modem/rx", frame.data, frame.log_time))
        if pipe.usv_revisits is not None and pipe.revisits and not hooked:
            hooked = True
            recorded("usv", pipe.usv_revisits)
            for segment, closer in pipe.revisits.items():
                recorded(segment, closer)
            recorded("search", pipe.closer)
    pipe.finish()
    searches = [i for i, name in enumerate(calls) if name == "search"]
    assert len(searches) >= 3, calls
    previous = -1
    for i in searches:
        assert {"usv", *pipe.revisits} <= set(calls[previous + 1 : i]), calls[previous + 1 : i + 1]
        previous = i
