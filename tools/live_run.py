"""On the vehicle: record the live sensors, and run the AUV or USV half on them (the objects replay uses).

Every command stops cleanly on SIGINT/SIGTERM, after ``duration`` seconds, or when the live source goes idle;
the recording is then closed with its summary (a SIGKILL leaves every complete chunk readable).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from drivers.live import LiveSource
from drivers.live_config import LiveConfig
from drivers.modem import ModemSink
from drivers.record import Recorder
from drivers.replay import ReplaySource
from drivers.source import RobotInfo, Role
from protocol.errors import ConfigError
from onboard_usv.pipeline import UsvPipeline
from tools.config import WaterlineConfig, load_config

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


def _recorder(path: Path | None, info: RobotInfo, cfg: WaterlineConfig) -> Recorder | None:
    if path is None:
        return None
    return Recorder(path, info.roles, info.extrinsics, config=cfg.recording)


def _announce(ready: Ready | None, source: LiveSource, **extra: Any) -> None:
    if ready is not None:
        ready({"topics": source.topics, **extra})


def record_live(cfg: WaterlineConfig, live: LiveConfig, robot: str, role: Role, out: Path, *, duration_s: float | None = None, ready: Ready | None = None) -> dict[str, Any]:
    """Record every unit of ``robot``'s configured sensors to ``out`` until stopped; the source's statistics."""
    source = LiveSource(live, {robot: role}, cfg.frames.frame_size)
    rec = _recorder(out, source.info, cfg)
    assert rec is not None
    try:
        with stopping(source, duration_s):
            _announce(ready, source, out=str(out))
            for msg in source:
                rec.write(msg)
    finally:
        rec.close()
    return {"out": str(out), "messages": rec.messages, "topics": source.stats()}


def run_auv(cfg: WaterlineConfig, live: LiveConfig, robot: str, *, record: Path | None = None, duration_s: float | None = None, ready: Ready | None = None) -> dict[str, Any]:
    """The AUV half live: sensors -> ``AuvPipeline`` -> frames to the modem; everything recorded."""
    from onboard_auv.pipeline import AuvPipeline
    from tools.mission_replay import robot_ids

    rc = live.robot(robot)
    source = LiveSource(live, {robot: "auv"}, cfg.frames.frame_size)
    sink = None
    try:
        if rc.modem is not None and (rc.modem.transport == "serial" or rc.modem.send_port is not None):
            sink = ModemSink(rc.modem, cfg.frames.frame_size)
        else:
            log.warning("%s: no modem to send on: frames are only recorded", robot)
        pipe = AuvPipeline(robot, robot_ids([robot], cfg.team.robot_ids)[robot], source.info, cfg.auv, cfg.frames)
        rec = _recorder(record, source.info, cfg)
    except BaseException:
        source.close()
        if sink is not None:
            sink.close()
        raise
    try:
        with stopping(source, duration_s):
            _announce(ready, source, robot=robot)
            for msg in source:
                frames = pipe.process(msg)
                if rec is not None:
                    rec.write(msg)
                for f in frames:
                    if sink is not None:
                        sink.write(f)
                    if rec is not None:
                        rec.write(f)
    finally:
        if rec is not None:
            rec.close()
        if sink is not None:
            sink.close()
    st = pipe.stats
    return {"robot": robot, "keyframes": st.keyframes, "frames_sent": st.frames_sent, "units": st.units, "rejected": st.rejected, "topics": source.stats()}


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


def run_usv(cfg: WaterlineConfig, live: LiveConfig, usv: str = "usv", *, record: Path | None = None, out_dir: Path | None = None, duration_s: float | None = None, ready: Ready | None = None, resume: Sequence[Path] = ()) -> dict[str, Any]:
    """The USV half live: LiDAR, IMU and modem frames -> ``UsvPipeline``; on exit the replay's outputs.
    ``resume``: the USV's own recordings of an earlier run that was killed; replayed first, then live goes on."""
    from tools.mission_replay import robot_ids, write_outputs

    auvs = team_auvs(cfg, live, usv)
    ids = robot_ids(auvs, cfg.team.robot_ids)
    source = LiveSource(live, {usv: "usv"}, cfg.frames.frame_size)
    try:
        info = RobotInfo({usv: "usv", **{a: "auv" for a in auvs}}, source.info.extrinsics)
        pipe = UsvPipeline(usv, info, cfg.usv, cfg.frames, {i: r for r, i in ids.items()})
        resumed = resume_from(pipe, resume) if resume else 0
        rec = _recorder(record, source.info, cfg)
    except BaseException:
        source.close()
        raise
    wall0 = 0.0
    t_first = t_last = None
    try:
        with stopping(source, duration_s):
            _announce(ready, source, auvs=ids)
            for msg in source:
                if t_first is None:
                    t_first, wall0 = msg.log_time, time.perf_counter()
                t_last = msg.log_time
                if rec is not None:
                    rec.write(msg)
                pipe.process(msg)
    finally:
        if rec is not None:
            rec.close()
    pipe.finish()
    result: dict[str, Any] = {"robot": usv, "resumed_units": resumed, "scans": pipe.stats.scans, "messages": dict(pipe.stats.messages), "topics": source.stats()}
    if out_dir is not None:
        duration = (t_last - t_first) * 1e-9 if t_first is not None and t_last is not None else 0.0
        res = write_outputs(out_dir, pipe, time.perf_counter() - wall0 if t_first is not None else 0.0, duration)
        result |= {"out": str(out_dir), "keyframes": res.metrics["keyframes"], "unmerged_auvs": res.unmerged}
    return result
