"""On the vehicle: record the live sensors, and run the AUV or USV half on them (the objects replay uses).

Every command stops cleanly on SIGINT/SIGTERM, after ``duration`` seconds, or when the live source goes idle;
the recording is then closed with its summary (a SIGKILL leaves every complete chunk readable).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from drivers.live import LiveSource
from drivers.live_config import LiveConfig
from drivers.modem import ModemSink
from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RobotInfo, Role, Sink
from onboard_usv.config import UsvConfig
from onboard_usv.pipeline import UsvPipeline
from protocol.errors import ConfigError
from tools.config import WaterlineConfig, load_config
from tools.results_mcap import MessageOut, ResultsMcap, SnapshotPublisher, Snapshots
from tools.run_loop import run
from tools.run_outputs import write_outputs
from tools.team import robot_ids

log = logging.getLogger(__name__)
LIVE_SECTION = "live"
Ready = Callable[[dict[str, Any]], None]


def load_live_config(path: Path) -> tuple[WaterlineConfig, LiveConfig]:
    """The whole config, and its ``live:`` section, which must name at least one robot's sensors."""
    cfg = load_config(path)
    if not cfg.live.robots:
        raise ConfigError(f"{path}: needs a '{LIVE_SECTION}:' section naming each robot's sensors")
    return cfg, cfg.live


@contextlib.contextmanager
def stopping(source: LiveSource, duration_s: float | None) -> Iterator[None]:
    """Close ``source`` on SIGINT/SIGTERM (main thread only) or after ``duration_s``; restore handlers after."""
    timer = threading.Timer(duration_s, source.close) if duration_s is not None else None
    old: dict[int, Any] = {}

    def handler(signum: int, frame: FrameType | None) -> None:
        log.warning("signal %d: stopping", signum)
        source.close()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)
    if timer is not None:
        timer.daemon = True
        timer.start()
    try:
        yield
    finally:
        if timer is not None:
            timer.cancel()
        for sig, h in old.items():
            signal.signal(sig, h)
        source.close()


def _recorder(path: Path | None, info: RobotInfo, cfg: WaterlineConfig) -> list[Sink]:
    """A recorder of every unit to ``path`` (none without a path)."""
    if path is None:
        return []
    return [Recorder(path, info.roles, info.extrinsics, config=cfg.recording)]


def _close(sinks: Sequence[Sink]) -> None:
    for s in sinks:
        s.close()


def _announce(ready: Ready | None, source: LiveSource, **extra: Any) -> None:
    if ready is not None:
        ready({"topics": source.topics, **extra})


def record_live(
    cfg: WaterlineConfig,
    live: LiveConfig,
    robot: str,
    role: Role,
    out: Path,
    *,
    duration_s: float | None = None,
    ready: Ready | None = None,
) -> dict[str, Any]:
    """Record every unit of ``robot``'s configured sensors to ``out`` until stopped; the source's statistics."""
    source = LiveSource(live, {robot: role}, cfg.frames.frame_size)
    sinks = _recorder(out, source.info, cfg)
    try:
        with stopping(source, duration_s):
            _announce(ready, source, out=str(out))
            stats = run(source, {}, sinks)
    finally:
        _close(sinks)
    return {"out": str(out), "messages": stats.units, "topics": source.stats()}


def run_auv(
    cfg: WaterlineConfig,
    live: LiveConfig,
    robot: str,
    *,
    record: Path | None = None,
    duration_s: float | None = None,
    ready: Ready | None = None,
) -> dict[str, Any]:
    """The AUV half live: sensors -> ``AuvPipeline`` -> frames to the modem; everything recorded."""
    from onboard_auv.pipeline import AuvPipeline

    rc = live.robot(robot)
    source = LiveSource(live, {robot: "auv"}, cfg.frames.frame_size)
    sinks: list[Sink] = []
    try:
        if rc.modem is not None and (rc.modem.transport == "serial" or rc.modem.send_port is not None):
            sinks.append(ModemSink(rc.modem, cfg.frames.frame_size))
        else:
            log.warning("%s: no modem to send on: frames are only recorded", robot)
        pipe = AuvPipeline(robot, robot_ids([robot], cfg.team.robot_ids)[robot], source.info, cfg.auv, cfg.frames)
        sinks += _recorder(record, source.info, cfg)
    except BaseException:
        source.close()
        _close(sinks)
        raise
    try:
        with stopping(source, duration_s):
            _announce(ready, source, robot=robot)
            run(source, {robot: pipe}, sinks)
    finally:
        _close(sinks)
    st = pipe.stats
    return {
        "robot": robot,
        "keyframes": st.keyframes,
        "frames_sent": st.frames_sent,
        "units": st.units,
        "rejected": st.rejected,
        "topics": source.stats(),
    }


def team_auvs(cfg: WaterlineConfig, live: LiveConfig, usv: str) -> list[str]:
    """The AUVs the USV listens for: those in ``team.robot_ids``, else every other robot of the live config."""
    return sorted(cfg.team.robot_ids) if cfg.team.robot_ids else sorted(r for r in live.robots if r != usv)


def resume_from(pipe: UsvPipeline, recordings: Sequence[Path]) -> int:
    """Bring a fresh USV pipeline back to where a killed run was: feed it the units of its own recordings
    (VLP packets, IMU, received modem frames), exactly as the live run processed them. Returns the count."""
    n = 0
    for msg in ReplaySource(recordings):
        if msg.robot == pipe.robot:
            pipe.process(msg)
            n += 1
    log.info("%s: resumed from %d recorded units", pipe.robot, n)
    return n


def _wall_clock_budget(cfg: UsvConfig) -> UsvConfig:
    """Live, the registration budget is charged in measured time unless the config chose a cost mode."""
    reg = cfg.registration
    if "cost_mode" in reg.model_fields_set:
        return cfg
    return cfg.model_copy(update={"registration": reg.model_copy(update={"cost_mode": "wall"})})


def run_usv(
    cfg: WaterlineConfig,
    live: LiveConfig,
    usv: str = "usv",
    *,
    record: Path | None = None,
    out_dir: Path | None = None,
    duration_s: float | None = None,
    ready: Ready | None = None,
    resume: Sequence[Path] = (),
    view: Sequence[MessageOut] = (),
) -> dict[str, Any]:
    """The USV half live: LiDAR, IMU and modem frames -> ``UsvPipeline``; on exit the replay's outputs.
    ``resume``: the USV's own recordings of an earlier run that was killed; replayed first, then live goes on.
    ``view``: live outputs (tools.live_view) of the estimate's snapshots, which also go to ``out_dir``'s
    ``results.mcap``. The recording names the team's AUVs in ``waterline.robots``, so a replay of it knows
    whom the received frames come from."""
    auvs = team_auvs(cfg, live, usv)
    ids = robot_ids(auvs, cfg.team.robot_ids)
    source = LiveSource(live, {usv: "usv"}, cfg.frames.frame_size)
    try:
        info = RobotInfo({usv: "usv", **{a: "auv" for a in auvs}}, source.info.extrinsics)
        pipe = UsvPipeline(usv, info, _wall_clock_budget(cfg.usv), cfg.frames, {i: r for r, i in ids.items()}, background=True)
        resumed = resume_from(pipe, resume) if resume else 0
        sinks = _recorder(record, info, cfg)
        outs: list[MessageOut] = [*view, *([ResultsMcap(out_dir / "results.mcap")] if out_dir is not None else [])]
        snaps = Snapshots(usv, pipe.result, SnapshotPublisher(info, cfg.outputs, outs)) if outs else None
    except BaseException:
        source.close()
        raise
    try:
        with stopping(source, duration_s):
            _announce(ready, source, auvs=ids)
            stats = run(source, {usv: pipe}, [*sinks, *([snaps] if snaps is not None else [])])
    finally:
        _close(sinks)
    res = pipe.result()
    result: dict[str, Any] = {
        "robot": usv,
        "resumed_units": resumed,
        "scans": res.scans,
        "messages": dict(res.chains.messages),
        "topics": source.stats(),
    }
    if out_dir is None and snaps is not None:
        snaps.finish(res, stats.last_ns or 0)
    if out_dir is not None:
        out = write_outputs(out_dir, res, stats, cfg, snapshots=snaps, link_source="recorded")
        result |= {"out": str(out_dir), "keyframes": out.metrics["keyframes"], "unmerged_auvs": out.unmerged}
    return result
