"""A replay's AUV halves and LiDAR front end in child processes: the same results as inline, errors reported,
the children reaped."""

from __future__ import annotations

import json
import logging
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from drivers.replay import ReplaySource
from onboard_usv.lidar_frontend import LidarFrontEnd, UsvKeyframe
from protocol.errors import WaterlineError
from protocol.timings import Timings
from tools.auv_halves import PROCESS_NAME, AuvHalves
from tools.clocks import ClockModel
from tools.config import WaterlineConfig
from tools.lidar_process import LidarFrontEndProcess
from tools.merge_order import Key, keyed_units, robot_streams
from tools.mission_replay import run_replay
from tools.sim.cli import sim
from tools.sim.config import SimConfig

T = TypeVar("T")


def _config(auv_halves: str, lidar_front_end: str) -> WaterlineConfig:
    cfg = WaterlineConfig()
    odometry = cfg.usv.odometry.model_copy(update={"max_num_threads": 1})  # KISS-ICP's sums in one order
    return cfg.model_copy(
        update={
            "usv": cfg.usv.model_copy(update={"odometry": odometry}),
            "replay": cfg.replay.model_copy(update={"auv_halves": auv_halves, "lidar_front_end": lidar_front_end}),
        }
    )


def _fresh(fn: Callable[..., T], *args: object) -> T:
    """``fn(*args)`` in a fresh interpreter. KISS-ICP fixes its thread count for a process at its first use (an
    earlier test's default of every core would make the sums' order vary), so runs compared bit for bit each
    start in one, as the replay's children do."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def _replay(mission: Path, out: Path, auv_halves: str, lidar_front_end: str) -> dict[str, object]:
    """What the equality test compares of one replay (the whole result does not cross processes)."""
    res = run_replay([mission], out, _config(auv_halves, lidar_front_end))
    return {
        "auvs": {r: (p.stats.units, p.stats.frames_sent, p.trajectory().se2) for r, p in res.auv_pipes.items()},
        "trajectories": {r: tr.se2 for r, tr in res.trajectories.items()},
        "metrics": res.metrics,
    }


@pytest.mark.slow
def test_the_children_give_the_inline_results(tmp_path: Path) -> None:
    """A field mission with robot clocks and two AUVs on the simulated channel: every frame reaches the channel
    at the same time with the same range and every LiDAR keyframe reaches the USV half at the same point of the
    run, so the USV hears and sees the same and the outputs are the same."""
    mission = sim("harbor", 6, 14, 2, tmp_path / "m.mcap", cfg=SimConfig(realism="field"))[0]
    inline = _fresh(_replay, mission, tmp_path / "inline", "inline", "inline")
    process = _fresh(_replay, mission, tmp_path / "process", "process", "process")
    assert inline["auvs"].keys() == process["auvs"].keys() and len(inline["auvs"]) == 2
    for robot, (units, frames, se2) in inline["auvs"].items():
        other = process["auvs"][robot]
        assert units == other[0] and sum(units.values()) > 0 and frames == other[1] > 0
        np.testing.assert_array_equal(se2, other[2])
    for robot, se2 in inline["trajectories"].items():
        np.testing.assert_array_equal(se2, process["trajectories"][robot])
    skip = {"wall_s", "realtime_factor", "timings", "keyframe_latency_ms", "process_cpu_s"}
    a, b = ({k: v for k, v in r["metrics"].items() if k not in skip} for r in (inline, process))
    assert a == b
    assert inline["metrics"]["process_cpu_s"].keys() == {"main"}  # each process's CPU seconds, the children's too
    cpu = process["metrics"]["process_cpu_s"]
    assert cpu.keys() == {"main", "auv_halves", "lidar_front_end"} and min(cpu.values()) > 0.0
    assert any(auv["link"]["delivered"] for auv in a["auvs"].values()) and a["scans"] > 50
    calls = [r["metrics"]["timings"]["lidar_odometry"]["calls"] for r in (inline, process)]
    assert calls[0] == calls[1] > 0
    for name in ("closures.json", "revisit_closures.json"):
        assert json.loads((tmp_path / "inline" / name).read_text()) == json.loads((tmp_path / "process" / name).read_text())


@pytest.mark.parametrize("what", ["AUV halves", "LiDAR front end"])
def test_a_failing_child_is_a_clear_error(tmp_path: Path, what: str) -> None:
    gone = [tmp_path / "gone.mcap"]
    child = (
        AuvHalves(gone, WaterlineConfig(), {"auv1": 1}, truth=False)
        if what == "AUV halves"
        else LidarFrontEndProcess(gone, "usv", WaterlineConfig(), 0)
    )
    try:
        with pytest.raises(WaterlineError, match=f"process running the {what} failed") as err:
            list(child.items())
        assert "gone.mcap" in str(err.value)
    finally:
        child.close()
    assert not child.child.process.is_alive()


def test_a_run_that_stops_early_stops_the_child(short_mission: Path) -> None:
    halves = AuvHalves([short_mission], WaterlineConfig(), {"auv1": 1}, truth=True)
    try:
        kind, key, _ = next(iter(halves.items()))
        assert kind in ("unit", "truth") and key[1] >= -1
    finally:
        halves.close()
    assert not halves.child.process.is_alive() and halves.child.process.exitcode is not None


def test_the_child_s_log_reaches_the_parent_s_loggers(short_mission: Path, tmp_path: Path, caplog) -> None:
    """A truncated recording: the child's reader warns of it, and the warning is the parent's to print."""
    cut = tmp_path / "cut.mcap"
    data = short_mission.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    halves = AuvHalves([cut], WaterlineConfig(), {"auv1": 1}, truth=False)
    try:
        with caplog.at_level(logging.WARNING):
            assert any(kind == "unit" for kind, _, _ in halves.items())
    finally:
        halves.close()
    mine = [r for r in caplog.records if r.processName == PROCESS_NAME]
    assert any("truncated" in r.getMessage() and r.name == "drivers.replay" for r in mine), caplog.text


def _front_end_inline(mission: Path, stream: int) -> tuple[list[tuple[Key, UsvKeyframe]], list[UsvKeyframe], int, dict[str, int]]:
    """The LiDAR front end inline over the USV's units of ``mission``: keyed keyframes, the last ones, scans, bytes."""
    src = ReplaySource([mission])
    clocks = ClockModel.from_files(src.files)
    front_end, made = LidarFrontEnd("usv", src.info, _config("inline", "inline").usv, Timings()), []
    for key, m in keyed_units(src, clocks, {"usv": stream}):
        made += [(key, kf) for kf in front_end.feed(m)]
    return made, front_end.finish(), front_end.scans, front_end.held_bytes()


@pytest.mark.slow
def test_the_lidar_front_end_s_units_turn_back_into_its_keyframes(tmp_path: Path) -> None:
    """The child's keyframe units, fed to it as the USV half's front end, are the keyframes the front end makes
    inline from the same units, keyed by the packet that completed each; the last ones come at the end."""
    mission = sim("harbor", 3, 6, 1, tmp_path / "m.mcap", cfg=SimConfig(realism="field"))[0]
    stream = robot_streams(ReplaySource([mission]))["usv"]
    made, last, scans, held = _fresh(_front_end_inline, mission, stream)
    child = LidarFrontEndProcess([mission], "usv", _config("inline", "inline"), stream)
    try:
        with pytest.raises(WaterlineError, match="not sent its last keyframe unit"):
            child.finish()  # the end comes after every unit
        got = [(key, kf) for kind, key, m in child.items() if kind == "unit" for kf in child.feed(m)]
        tail = child.finish()
    finally:
        child.close()
    assert [k for k, _ in got] == [k for k, _ in made] and len(made) >= 3
    for a, b in zip([kf for _, kf in made] + last, [kf for _, kf in got] + tail, strict=True):
        assert (a.index, a.stamp, a.odom, a.heading, a.step_sigmas) == (b.index, b.stamp, b.odom, b.heading, b.step_sigmas)
        np.testing.assert_array_equal(a.submap.points, b.submap.points)
        np.testing.assert_array_equal(a.submap.views, b.submap.views)
        np.testing.assert_array_equal(a.map_points, b.map_points)
    assert child.scans == scans and child.keyframes == [kf for _, kf in got] + tail
    assert child.held_bytes() == held and len(child.timings.ms["lidar_odometry"]) == scans
    assert child.sent == len(got) and child.span.units > 0 and not child.child.process.is_alive()


def test_the_lidar_front_end_s_process_runs_kiss_icp_on_one_thread_unless_told() -> None:
    from onboard_usv.config import UsvConfig
    from tools.lidar_process import kiss_on_one_thread

    assert kiss_on_one_thread(UsvConfig()).odometry.max_num_threads == 1  # the default, every core
    told = UsvConfig().model_copy(update={"odometry": UsvConfig().odometry.model_copy(update={"max_num_threads": 2})})
    assert kiss_on_one_thread(told) is told


@pytest.mark.parametrize("work", ["endless", "endless_logging"])
def test_a_child_whose_replay_is_killed_outright_ends(tmp_path: Path, work: str) -> None:
    """A replay killed with SIGKILL runs no clean-up; its child, its queue full of items or of log records, finds
    it gone and ends."""
    import os
    import subprocess
    import sys
    import time

    script = (
        f"from tests.helpers.endless_work import {work} as endless\n"
        "from tools.child_stream import ChildStream\n"
        "if __name__ == '__main__':\n"
        "    c = ChildStream(endless, (), name='endless', what='endless work')\n"
        "    print(c.process.pid, flush=True)\n"
        "    import time; time.sleep(60)\n"
    )
    path = tmp_path / "starter.py"
    path.write_text(script)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd()), os.environ.get("PYTHONPATH", "")])}
    starter = subprocess.Popen([sys.executable, str(path)], stdout=subprocess.PIPE, text=True, env=env, cwd=Path.cwd())
    try:
        assert starter.stdout is not None
        child = int(starter.stdout.readline())
        time.sleep(2.0)  # the child fills its queue and waits
        assert Path(f"/proc/{child}").exists()
        starter.kill()
        starter.wait()
        deadline = time.monotonic() + 20.0
        while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
            try:  # reap it if it became ours (it is init's once orphaned)
                os.waitpid(child, os.WNOHANG)
            except ChildProcessError:
                pass
        state = Path(f"/proc/{child}/status").read_text() if Path(f"/proc/{child}").exists() else ""
        assert not state or "State:\tZ" in state, state
    finally:
        starter.kill()
