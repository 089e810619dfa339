"""The simulator's heavy streams in their own processes (``sim.parallel_streams``): the same mission, errors kept."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import sys
from collections.abc import Iterator

import numpy as np
import pytest

import tools.sim.mission as mission
from protocol.errors import WaterlineError
from tools.sim.config import SimConfig
from tools.sim.stream_process import can_fork_children, in_process


def _pids(n: int) -> Iterator[tuple[int, int]]:
    for k in range(n):
        yield k, os.getpid()


def _fails_after(n: int) -> Iterator[int]:
    yield from range(n)
    raise ValueError("the stream broke")


def test_items_come_in_order_from_another_process() -> None:
    got = list(in_process(_pids, (25,), "pids", batch=4, ahead=2))
    assert [k for k, _ in got] == list(range(25))
    assert {pid for _, pid in got} != {os.getpid()} and len({pid for _, pid in got}) == 1


def test_an_error_in_the_child_is_raised_in_the_caller() -> None:
    got = []
    with pytest.raises(WaterlineError, match=r"(?s)stream broken failed.*ValueError: the stream broke"):
        for k in in_process(_fails_after, (7,), "broken", batch=3):
            got.append(k)
    assert got == [0, 1, 2, 3, 4, 5]  # the full batches before the error


def _report(out: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    out.put(can_fork_children())


def test_a_daemonic_process_renders_in_one_process() -> None:
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    p = ctx.Process(target=_report, args=(out,), daemon=True)
    p.start()
    assert out.get(timeout=30) is False
    p.join()


def test_the_mission_is_the_same_in_one_process_or_several(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mission, "can_fork_children", lambda: True)  # whatever threads the test session runs
    calls = []
    real = mission.in_process
    monkeypatch.setattr(mission, "in_process", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    one = list(mission.simulate("harbor", 2, 1.5, 2, SimConfig(parallel_streams=False)))
    assert calls == []
    several = list(mission.simulate("harbor", 2, 1.5, 2, SimConfig()))
    assert sorted(calls) == ["auv1.oculus", "auv2.oculus", "usv.velodyne"]
    assert len(one) == len(several) > 1000
    assert [(e.t, e.robot, e.sensor, e.t_sensor) for e in one] == [(e.t, e.robot, e.sensor, e.t_sensor) for e in several]
    for a, b in zip(one, several, strict=True):
        for f in dataclasses.fields(a.data):
            assert np.array_equal(np.asarray(getattr(a.data, f.name)), np.asarray(getattr(b.data, f.name))), (a.sensor, f.name)


def test_the_clis_progress_bar_starts_no_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    import io
    import threading

    from tools.cli import _with_progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stderr", Tty())
    before = threading.active_count()
    seen = _with_progress("simulating", 10.0, lambda cb: [cb(t) or threading.active_count() for t in (1.0, 5.0, 10.0)])
    assert seen == [before] * 3  # an enabled bar that redraws itself runs a thread; this one may fork renderers
