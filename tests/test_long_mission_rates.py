"""The long-mission benchmark's measures: the real-time factor of each span of mission time, the memory of the
replay's child processes."""

from __future__ import annotations

import math

import pytest

from benchmarks.long_mission import window_rates


def test_window_rates_read_each_span_of_mission_time() -> None:
    # 2x real time for the first 100 mission seconds, then 0.5x for the next 100
    mission = [0.0, 50.0, 100.0, 150.0, 200.0]
    wall = [0.0, 25.0, 50.0, 150.0, 250.0]
    assert window_rates(mission, wall, 2) == pytest.approx([2.0, 0.5])
    # a span's ends fall between samples: interpolated
    assert window_rates(mission, wall, 4) == pytest.approx([2.0, 2.0, 0.5, 0.5])
    assert window_rates(mission, wall, 1) == pytest.approx([200.0 / 250.0])


def test_window_rates_without_elapsed_mission_time_are_nan() -> None:
    assert all(math.isnan(r) for r in window_rates([5.0], [1.0], 3))
    assert all(math.isnan(r) for r in window_rates([5.0, 5.0], [1.0, 2.0], 2))


def test_the_children_s_memory_is_read_from_each_child_process() -> None:
    import multiprocessing
    import time

    from benchmarks.long_mission import children_rss_mb

    assert children_rss_mb() == 0.0
    ctx = multiprocessing.get_context("spawn")
    child = ctx.Process(target=time.sleep, args=(30.0,))
    child.start()
    try:
        deadline = time.monotonic() + 20.0
        while not children_rss_mb() > 1.0 and time.monotonic() < deadline:  # the interpreter starting up
            time.sleep(0.05)
        assert children_rss_mb() > 1.0
    finally:
        child.terminate()
        child.join()
    assert children_rss_mb() == 0.0
