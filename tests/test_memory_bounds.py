"""What the USV keeps per keyframe is bounded: full-resolution LiDAR slices only for the submap window.

The long variant (a 1-hour, 1 USV + 4 AUV mission, RSS sampled) is ``python -m benchmarks.long_mission``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.replay import ReplaySource
from onboard_usv.pipeline import UsvPipeline
from tools.config import WaterlineConfig


def test_usv_keeps_voxelised_slices_and_only_a_window_of_full_ones(short_mission: Path) -> None:
    cfg = WaterlineConfig()
    # a keyframe every 0.3 m so that the 4 s mission makes many more keyframes than the window holds
    usv_cfg = cfg.usv.model_copy(update={"keyframes": cfg.usv.keyframes.model_copy(update={"translation_m": 0.3, "min_interval_s": 0.2})})
    src = ReplaySource([short_mission])
    pipe = UsvPipeline("usv", src.info, usv_cfg, cfg.frames, {1: "auv1"})
    full_sizes = []
    for msg in src:
        if msg.robot == "usv":
            before = pipe.stats.usv_keyframes
            pipe.process(msg)
            if pipe.stats.usv_keyframes > before:
                full_sizes.append(len(pipe._recent_slices[-1]))
    pipe.finish()
    window = usv_cfg.submaps.lidar_window
    n = pipe.stats.usv_keyframes
    assert n >= window + 4, n
    assert len(pipe._recent_slices) == window + 1  # the window, not every keyframe
    assert sorted(pipe._usv_submaps) == list(range(n))  # every keyframe's submap was built (a match target)
    cell = usv_cfg.submaps.cell
    kept = 0
    for kf in pipe.usv:
        cells = np.floor(kf.map_points / cell).astype(np.int64)
        assert len(np.unique(cells, axis=0)) == len(kf.map_points)  # one point per occupied cell
        kept += len(kf.map_points)
    assert kept < 0.5 * sum(full_sizes)  # a real reduction over the full slices
