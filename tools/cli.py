"""The ``waterline`` command line (typer). Every command turns a ``WaterlineError`` into one line and exit 2."""

from __future__ import annotations

import functools
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from protocol.errors import WaterlineError

F = TypeVar("F", bound=Callable[..., Any])

app = typer.Typer(
    name="waterline",
    help="Heterogeneous multi-robot SLAM across the waterline: USV LiDAR + AUV imaging sonar in one GTSAM graph.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Inspect and write the YAML configuration.", no_args_is_help=True)
app.add_typer(config_app, name="config")
frame_app = typer.Typer(help="Encode keyframe messages to fixed-size modem frames, and decode them.", no_args_is_help=True)
app.add_typer(frame_app, name="frame")


def cli_errors(fn: F) -> F:
    """Report a ``WaterlineError`` as ``waterline: error: ...`` on stderr with exit code 2, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except WaterlineError as e:
            typer.echo(f"waterline: error: {e}", err=True)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


@app.callback()
def _main(verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log debug messages.")] = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


@app.command()
@cli_errors
def info(files: Annotated[list[Path], typer.Argument(help="MCAP recordings (any number).")]) -> None:
    """Summarise recordings: robots and roles, extrinsics, topics with message counts, recovery of truncated files."""
    from drivers.replay import ReplaySource

    src = ReplaySource(files)
    counts = src.topic_counts()
    out = {
        "robots": dict(src.info.roles),
        "extrinsics": {k: e.format() for k, e in src.info.extrinsics.items()},
        "topics": dict(sorted(counts.items())),
        "files": [
            {"path": str(r.path), "complete": r.complete, "messages": r.messages, "skipped_bytes": r.skipped_bytes}
            for r in src.reports
        ],
    }
    typer.echo(json.dumps(out, indent=2))


@app.command()
@cli_errors
def decode(
    sensor: Annotated[str, typer.Argument(help="velodyne | oculus | dvl | imu | mavlink")],
    file: Annotated[Path, typer.Argument(help="pcap (velodyne), tlog (mavlink), raw byte stream, or an MCAP recording.")],
    out: Annotated[Path | None, typer.Option("--out", help="velodyne: scan_NNNN.npy per revolution; oculus: ping_NNNN.npy.")] = None,
    topic: Annotated[str | None, typer.Option("--topic", help="MCAP topic (default: the first /<robot>/<sensor> topic).")] = None,
    calibration: Annotated[Path | None, typer.Option("--calibration", help="ROS-velodyne calibration yaml (default: by product byte).")] = None,
) -> None:
    """Decode a capture: one JSON object per record, then a last line {"summary": {"decoded": N, "rejected": M, ...}}."""
    from tools.decode import CHANNEL, decode_file

    if sensor not in CHANNEL:
        raise WaterlineError(f"unknown sensor {sensor!r}: want one of {', '.join(CHANNEL)}")
    for rec in decode_file(sensor, file, out=out, topic=topic, calibration=calibration):  # type: ignore[arg-type]
        sys.stdout.write(json.dumps(rec, default=_json_default) + "\n")


def _json_default(o: object) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, bytes | bytearray):
        return o.hex()
    return str(o)


@config_app.command("dump")
@cli_errors
def config_dump(out: Annotated[Path | None, typer.Option("--out", "-o", help="Write here instead of stdout.")] = None) -> None:
    """Write every parameter of every stage, with its default, as YAML."""
    from tools.config import dump_defaults

    text = dump_defaults()
    if out is None:
        sys.stdout.write(text)
    else:
        out.write_text(text)


@config_app.command("check")
@cli_errors
def config_check(path: Annotated[Path, typer.Argument(help="A waterline YAML config.")]) -> None:
    """Validate a config file; print the effective configuration."""
    from tools.config import dump_config, load_config

    sys.stdout.write(dump_config(load_config(path)))


def _register_frame_commands() -> None:
    from tools.frame_commands import frame_decode, frame_encode

    frame_app.command("encode")(cli_errors(frame_encode))
    frame_app.command("decode")(cli_errors(frame_decode))


_register_frame_commands()


@app.command()
@cli_errors
def sim(
    env: Annotated[str, typer.Argument(help="bridge | waterfront | harbor")],
    out: Annotated[Path, typer.Option("--out", help="The mission recording to write.")] = Path("mission.mcap"),
    seed: Annotated[int, typer.Option("--seed", help="Seed: the same seed gives the same mission.")] = 0,
    duration: Annotated[float, typer.Option("--duration", help="Mission length, seconds.")] = 300.0,
    auvs: Annotated[int, typer.Option("--auvs", help="Number of AUVs.")] = 2,
    split: Annotated[bool, typer.Option("--split", help="One file per robot (OUT's stem + _<robot>.mcap), as each vehicle records.")] = False,
    config: Annotated[Path | None, typer.Option("--config", help="YAML config (its sim section).")] = None,
    realism: Annotated[str | None, typer.Option("--realism", help="field | ideal (default: the config's sim.realism, field).")] = None,
) -> None:
    """Simulate a mission and write it as a raw-sensor MCAP recording with ground truth (all five wire formats)."""
    from tools.config import load_config
    from tools.sim.cli import sim as run_sim
    from tools.sim.worlds import ENVIRONMENTS

    if env not in ENVIRONMENTS:
        raise WaterlineError(f"unknown environment {env!r}: want one of {', '.join(ENVIRONMENTS)}")
    if duration <= 0 or auvs < 0:
        raise WaterlineError("--duration must be > 0 and --auvs >= 0")
    if realism not in (None, "field", "ideal"):
        raise WaterlineError(f"--realism must be field or ideal, got {realism!r}")
    cfg = load_config(config)
    sim_cfg = cfg.sim if realism is None else cfg.sim.model_copy(update={"realism": realism})
    for p in _with_progress(f"simulating {env}", duration, lambda cb: run_sim(env, seed, duration, auvs, out, split, sim_cfg, progress=cb)):
        typer.echo(str(p))


def _with_progress(label: str, total: float, job: Callable[[Callable[[float], None]], Any]) -> Any:
    """Run ``job(progress_callback)`` under a rich progress bar over ``total`` seconds of mission time."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} s"), TimeElapsedColumn(), TimeRemainingColumn(), transient=True, disable=not sys.stderr.isatty()) as bar:
        task = bar.add_task(label, total=total)
        return job(lambda t: bar.update(task, completed=min(t, total)))


@app.command()
@cli_errors
def replay(
    files: Annotated[list[Path], typer.Argument(help="MCAP recordings of one mission (any number, merged by log time).")],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("replay_out"),
    config: Annotated[Path | None, typer.Option("--config", help="YAML config.")] = None,
    link_loss: Annotated[float | None, typer.Option("--link-loss", help="Frame loss probability.")] = None,
    link_dup: Annotated[float | None, typer.Option("--link-dup", help="Frame duplication probability.")] = None,
    link_reorder: Annotated[float | None, typer.Option("--link-reorder", help="Frame reordering probability.")] = None,
    link_bitflip: Annotated[float | None, typer.Option("--link-bitflip", help="Probability a frame arrives with bit errors.")] = None,
    follow: Annotated[float | None, typer.Option("--follow", help="Files are still being written: wait for new chunks; end at the footer or after this many seconds without growth.")] = None,
) -> None:
    """Run every AUV half and the USV half from raw recordings, the acoustic link simulated between them.

    Writes trajectories/<robot>.tum, metrics.json, closures.json, map.png and results.mcap under OUT.
    """
    from tools.config import load_config
    from tools.mission_replay import mission_duration, run_replay

    cfg = load_config(config)
    faults = {"loss": link_loss, "dup": link_dup, "reorder": link_reorder, "bitflip": link_bitflip}
    link = cfg.replay.link.model_copy(update={k: v for k, v in faults.items() if v is not None})
    follow_s = cfg.replay.follow_s if follow is None else follow
    cfg = cfg.model_copy(update={"replay": cfg.replay.model_copy(update={"link": link, "follow_s": follow_s})})
    res = _with_progress("replaying", mission_duration(files), lambda cb: run_replay(files, out, cfg, progress=cb))
    typer.echo(json.dumps({"out": str(out), "realtime_factor": round(res.metrics["realtime_factor"], 2), "keyframes": res.metrics["keyframes"], "unmerged_auvs": res.unmerged}))


@app.command("eval")
@cli_errors
def eval_(
    out_dir: Annotated[Path, typer.Argument(help="A replay's output folder.")],
    missions: Annotated[list[Path], typer.Argument(help="The mission recordings with ground truth.")],
) -> None:
    """MAE/RMSE against ground truth (USV-aligned, self-aligned, final error) and loop-closure precision/recall; writes eval.json and plots."""
    from tools.evaluate import evaluate_run

    typer.echo(json.dumps(evaluate_run(out_dir, missions), indent=2))


@app.command()
@cli_errors
def demo(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("demo_out"),
    config: Annotated[Path | None, typer.Option("--config", help="YAML config.")] = None,
) -> None:
    """Simulate the bundled default mission (deterministic), replay it end to end, evaluate, print a table per AUV."""
    from tools.config import load_config
    from tools.demo import run_demo

    run_demo(out, load_config(config), _with_progress)


@app.command()
@cli_errors
def ablation(
    out: Annotated[Path, typer.Option("--out", help="Output folder (missions are cached under OUT/missions).")] = Path("ablation_out"),
    envs: Annotated[list[str] | None, typer.Option("--env", help="Environments (repeatable); default all three.")] = None,
    train_seeds: Annotated[str, typer.Option("--train-seeds", help="Seeds A-B the configuration may be tuned on (reported beside).")] = "0-0",
    test_seeds: Annotated[str, typer.Option("--test-seeds", help="Seeds C-D the tables report (disjoint from the train seeds).")] = "1-1",
    duration: Annotated[float, typer.Option("--duration", help="Mission length, seconds.")] = 300.0,
    auvs: Annotated[int, typer.Option("--auvs")] = 2,
    config: Annotated[Path | None, typer.Option("--config", help="YAML config (one for all environments).")] = None,
    readme: Annotated[Path | None, typer.Option("--readme", help="Write the tables into this README between the ablation markers.")] = None,
    workers: Annotated[int, typer.Option("--workers", help="Missions in parallel on a local dask cluster of this many workers (1 = serial).")] = 1,
    scheduler: Annotated[str | None, typer.Option("--scheduler", help="Address of an existing dask scheduler to run the missions on.")] = None,
) -> None:
    """Reproduce the paper's Table I grid (cases 1-4 + baselines) and Table II message sizes on simulated missions."""
    from tools.ablation import parse_seeds, run_ablation, write_into_readme
    from tools.config import load_config
    from tools.sim.worlds import ENVIRONMENTS

    chosen = envs or list(ENVIRONMENTS)
    bad = [e for e in chosen if e not in ENVIRONMENTS]
    if bad:
        raise WaterlineError(f"unknown environment(s) {bad}: want {', '.join(ENVIRONMENTS)}")
    md = run_ablation(out, chosen, parse_seeds(train_seeds), parse_seeds(test_seeds), duration, auvs, load_config(config),
                      log=lambda m: typer.echo(m, err=True), workers=workers, scheduler=scheduler)
    typer.echo(md)
    if readme is not None:
        write_into_readme(readme, md)


@app.command()
@cli_errors
def record(
    config: Annotated[Path, typer.Option("--config", help="YAML config with a live: section naming the robot's sensors.")],
    out: Annotated[Path, typer.Option("--out", help="The MCAP recording to write.")],
    robot: Annotated[str, typer.Option("--robot", help="Robot id (a key of live.robots).")],
    role: Annotated[str, typer.Option("--role", help="usv | auv")],
    duration: Annotated[float | None, typer.Option("--duration", help="Stop after this many seconds (default: until Ctrl-C / SIGTERM).")] = None,
    idle_timeout: Annotated[float | None, typer.Option("--idle-timeout", help="Stop after this long without any unit.")] = None,
) -> None:
    """Record every unit of the robot's live sensors per the recording contract; Ctrl-C / SIGTERM closes the file cleanly."""
    from tools.live_run import record_live

    if role not in ("usv", "auv"):
        raise WaterlineError(f"--role {role!r}: want usv or auv")
    cfg, live = _live_config(config, idle_timeout)
    res = record_live(cfg, live, robot, role, out, duration_s=duration, ready=_ready)  # type: ignore[arg-type]
    typer.echo(json.dumps(res))


def _ready(info: dict[str, Any]) -> None:
    """Tell whoever waits (a test, a launch script) that every transport is open: one JSON line on stderr."""
    sys.stderr.write(json.dumps({"ready": info}) + "\n")
    sys.stderr.flush()


def _live_config(config: Path, idle_timeout: float | None) -> tuple[Any, Any]:
    """The config and its live: section, with --idle-timeout applied."""
    from tools.live_run import load_live_config

    cfg, live = load_live_config(config)
    if idle_timeout is not None:
        live = live.model_copy(update={"idle_timeout_s": idle_timeout})
    return cfg, live


auv_app = typer.Typer(help="The AUV half on the vehicle.", no_args_is_help=True)
app.add_typer(auv_app, name="auv")
usv_app = typer.Typer(help="The USV half on the vehicle.", no_args_is_help=True)
app.add_typer(usv_app, name="usv")


@auv_app.command("run")
@cli_errors
def auv_run(
    config: Annotated[Path, typer.Option("--config", help="YAML config with a live: section.")],
    robot: Annotated[str, typer.Option("--robot", help="This AUV's id (a key of live.robots).")] = "auv1",
    record_to: Annotated[Path | None, typer.Option("--record", help="Record every unit and every sent frame here.")] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Stop after this many seconds.")] = None,
    idle_timeout: Annotated[float | None, typer.Option("--idle-timeout", help="Stop after this long without any unit.")] = None,
) -> None:
    """Live sensors -> EKF -> keyframes -> CFAR -> compression -> fixed-size frames to the modem."""
    from tools.live_run import run_auv

    cfg, live = _live_config(config, idle_timeout)
    typer.echo(json.dumps(run_auv(cfg, live, robot, record=record_to, duration_s=duration, ready=_ready)))


@usv_app.command("run")
@cli_errors
def usv_run(
    config: Annotated[Path, typer.Option("--config", help="YAML config with a live: section.")],
    robot: Annotated[str, typer.Option("--robot", help="The USV's id (a key of live.robots).")] = "usv",
    record_to: Annotated[Path | None, typer.Option("--record", help="Record every unit (modem frames included) here.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="On exit, write the replay's outputs here.")] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Stop after this many seconds.")] = None,
    idle_timeout: Annotated[float | None, typer.Option("--idle-timeout", help="Stop after this long without any unit.")] = None,
    resume: Annotated[list[Path] | None, typer.Option("--resume", help="Recording(s) of an earlier, killed run of this USV: replayed first, then live goes on.")] = None,
) -> None:
    """Live VLP-32C, IMU and AUV modem frames -> LiDAR odometry, loop closures, PCM, merged graph."""
    from tools.live_run import run_usv

    cfg, live = _live_config(config, idle_timeout)
    typer.echo(json.dumps(run_usv(cfg, live, robot, record=record_to, out_dir=out, duration_s=duration, ready=_ready, resume=resume or ())))


@app.command()
@cli_errors
def play(
    files: Annotated[list[Path], typer.Argument(help="MCAP recordings to play (merged by log time).")],
    speed: Annotated[float, typer.Option("--speed", help="Playback speed factor (2 = twice as fast).")] = 1.0,
    config: Annotated[Path | None, typer.Option("--config", help="Send where this config's live: section listens (ptys linked at its serial paths).")] = None,
    robots: Annotated[list[str] | None, typer.Option("--robot", help="Play only these robots (repeatable).")] = None,
    host: Annotated[str, typer.Option("--host", help="Destination of UDP channels, address of TCP servers (without --config).")] = "127.0.0.1",
    velodyne_port: Annotated[int, typer.Option("--velodyne-port")] = 2368,
    oculus_port: Annotated[int, typer.Option("--oculus-port", help="Oculus TCP server port.")] = 52100,
    mavlink_port: Annotated[int, typer.Option("--mavlink-port")] = 14550,
    modem_port: Annotated[int | None, typer.Option("--modem-port", help="Send recorded modem/rx frames here (UDP).")] = None,
    wait: Annotated[float, typer.Option("--wait", help="Wait this long for TCP clients (the sonar's) before starting the clock.")] = 10.0,
    hold: Annotated[bool, typer.Option("--hold", help="After opening every endpoint, start only on SIGUSR1 (once readers opened the ptys).")] = False,
) -> None:
    """Send a recording's raw channels out as the real sensors would, with the original timing.

    Velodyne and MAVLink over UDP, the Oculus from a TCP server, DVL and VN-100 on pseudo-terminals (their
    /dev/pts paths are printed first, as one JSON line), then a JSON summary when done.
    """
    import signal
    import time

    from drivers.replay import ReplaySource
    from tools.live_run import load_live_config
    from tools.play import Player, RobotTargets, targets_from_config

    names = robots or sorted(ReplaySource(files).info.roles)
    if config is not None:
        live = load_live_config(config)[1]
        targets = {r: targets_from_config(live, r) for r in names if r in live.robots}
    else:
        targets = {r: RobotTargets(velodyne=(host, velodyne_port), oculus=(host, oculus_port), mavlink=(host, mavlink_port), modem_rx=(host, modem_port) if modem_port else None) for r in names}
    player = Player(files, targets, speed=speed)
    try:
        go = [not hold]
        signal.signal(signal.SIGUSR1, lambda *_: go.__setitem__(0, True))
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: (player.stop(), go.__setitem__(0, True)))
        typer.echo(json.dumps({"endpoints": player.endpoints()}))
        sys.stdout.flush()
        while not go[0]:
            time.sleep(0.05)
        st = player.run(wait_s=wait)
    finally:
        player.close()
    typer.echo(json.dumps({"sent": st.sent, "dropped": st.dropped, "max_lag_s": round(st.max_lag_s, 3)}))


@app.command()
@cli_errors
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="Small sizes: the whole suite in under 2 minutes.")] = False,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the rows and the machine as JSON here.")] = None,
    only: Annotated[list[str] | None, typer.Option("--only", help="Run only this module (repeatable): velodyne, lidar, cfar, compression, candidates, registration, pcm, graph, replay.")] = None,
) -> None:
    """Benchmark every real-time module on this computer: calls, median / p90 / max ms, budget and margin, targets."""
    from benchmarks.suite import format_table, machine, run_suite, write_json

    rows = run_suite(quick, only, progress=lambda name: typer.echo(f"running {name} ...", err=True))
    m = machine()
    typer.echo(f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}{' (quick)' if quick else ''}\n")
    typer.echo(format_table(rows))
    if json_out is not None:
        write_json(rows, json_out, quick)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
