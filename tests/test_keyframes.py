"""Keyframe rule: distance, rotation, minimum interval, angle wrap."""

from __future__ import annotations

import math

import numpy as np

from protocol.keyframes import KeyframeConfig, KeyframeSelector


def test_lineage_defaults() -> None:
    c = KeyframeConfig()
    assert (c.translation_m, round(math.degrees(c.rotation_rad), 9), c.min_interval_s) == (3.0, 30.0, 1.0)


def test_straight_run_gives_a_keyframe_every_3_m() -> None:
    sel = KeyframeSelector(KeyframeConfig())
    t = np.arange(0, 60, 0.1)
    picks = [ti for ti in t if sel.offer(ti, (ti * 1.0, 0.0, 0.0))]
    assert picks[0] == 0.0 and len(picks) == 20
    np.testing.assert_allclose(np.diff(picks), 3.0, atol=0.11)
    assert sel.count == 20


def test_turning_in_place_and_wrap_around() -> None:
    sel = KeyframeSelector(KeyframeConfig())
    assert sel.offer(0.0, (0, 0, math.radians(170)))
    assert not sel.offer(2.0, (0, 0, math.radians(-170)))  # 20 deg across the wrap
    assert sel.offer(3.0, (0, 0, math.radians(-159)))  # 31 deg
    assert not sel.offer(4.0, (2.9, 0, math.radians(-159)))


def test_at_most_one_per_interval() -> None:
    sel = KeyframeSelector(KeyframeConfig(min_interval_s=1.0))
    assert sel.offer(0.0, (0, 0, 0))
    assert not sel.offer(0.5, (100, 0, 0))
    assert sel.offer(1.0, (100, 0, 0))
    assert not sel.offer(1.5, (0, 0, 3.0))
    assert not sel.offer(0.2, (500, 0, 0))  # a time before the last keyframe never makes one
