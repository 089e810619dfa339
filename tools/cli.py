"""The ``waterline`` command line (typer).

Exit codes: 0 success; 2 a data error (a ``WaterlineError``: a file missing, unreadable or breaking its
format, an invalid config), reported as one line ``waterline: error: ...``; 64 a usage error (unknown
command or option, a missing argument, a value outside its choices), reported by click with the usage line;
1 anything unexpected (a bug: a traceback).
"""

from __future__ import annotations

import enum
import functools
import json
import logging
import sys
import time
from collections.abc import Callable, Iterable
from enum import Enum
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from typer.core import TyperGroup
from typer.main import get_command_name

from protocol.errors import WaterlineError
from tools.choices import Environment, Realism, RoleChoice, Sensor, Solver

F = TypeVar("F", bound=Callable[..., Any])

EXIT_DATA_ERROR = 2
EXIT_USAGE_ERROR = 64  # sysexits.h EX_USAGE
# click's UsageError, the base of typer.BadParameter (recent typer releases ship their own copy of click)
_USAGE_ERROR: type[Exception] = typer.BadParameter.__mro__[1]


class _WaterlineGroup(TyperGroup):
    """The top-level command group: usage errors anywhere below it exit with ``EXIT_USAGE_ERROR``."""

    def make_context(self, info_name: str | None, args: list[str], parent: Any = None, **extra: Any) -> Any:
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except _USAGE_ERROR as e:
            e.exit_code = EXIT_USAGE_ERROR  # type: ignore[attr-defined]
            raise

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except _USAGE_ERROR as e:
            e.exit_code = EXIT_USAGE_ERROR  # type: ignore[attr-defined]
            raise


def _choices(e: type[Enum]) -> str:
    return ", ".join(m.value for m in e)


app = typer.Typer(
    cls=_WaterlineGroup,
    name="waterline",
    help="Heterogeneous multi-robot SLAM across the waterline: USV LiDAR + AUV imaging sonar in one GTSAM graph.\n\n"
    f"Environments (sim, ablation): {_choices(Environment)}. Sensors (decode): {_choices(Sensor)}. "
    f"Solvers (replay, demo --solver): {_choices(Solver)}.\n\n"
    f"Exit codes: 0 done, {EXIT_DATA_ERROR} data error (bad file, recording or config), {EXIT_USAGE_ERROR} usage error (bad command line).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Inspect and write the YAML configuration.", no_args_is_help=True)
app.add_typer(config_app, name="config")
frame_app = typer.Typer(help="Encode keyframe messages to fixed-size modem frames, and decode them.", no_args_is_help=True)
app.add_typer(frame_app, name="frame")


def cli_errors(fn: F) -> F:
    """Report a ``WaterlineError`` as ``waterline: error: ...`` on stderr with ``EXIT_DATA_ERROR``, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except WaterlineError as e:
            typer.echo(f"waterline: error: {e}", err=True)
            raise typer.Exit(EXIT_DATA_ERROR) from None

    return wrapper  # type: ignore[return-value]


def _print_version(value: bool) -> None:
    if value:
        from tools.provenance import waterline_version

        typer.echo(f"waterline {waterline_version()}")
        raise typer.Exit()


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log debug messages.")] = False,
    version: Annotated[
        bool, typer.Option("--version", help="Print the version and exit.", callback=_print_version, is_eager=True)
    ] = False,
) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


# the live view's options, shared by `replay` and `usv run`
ViewFlag = Annotated[
    bool,
    typer.Option(
        "--view", help="Serve the growing estimate to Foxglove over a WebSocket (needs the view extra: waterline-slam\\[view])."
    ),
]
ViewPort = Annotated[int, typer.Option("--view-port", help="Port of the live view's WebSocket (0: any free port).")]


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
    sensor: Annotated[Sensor, typer.Argument(help="The sensor whose wire format the capture holds.")],
    file: Annotated[Path, typer.Argument(help="pcap (velodyne), tlog (mavlink), raw byte stream, or an MCAP recording.")],
    out: Annotated[
        Path | None, typer.Option("--out", help="velodyne: scan_NNNN.npy per revolution; oculus: ping_NNNN.npy.")
    ] = None,
    topic: Annotated[str | None, typer.Option("--topic", help="MCAP topic (default: the first /<robot>/<sensor> topic).")] = None,
    calibration: Annotated[
        Path | None, typer.Option("--calibration", help="ROS-velodyne calibration yaml (default: by product byte).")
    ] = None,
) -> None:
    """Decode a capture: one JSON object per record, then a last line {"summary": {"decoded": N, "rejected": M, ...}}."""
    from tools.decode import decode_file

    for rec in decode_file(sensor.value, file, out=out, topic=topic, calibration=calibration):  # type: ignore[arg-type]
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


@app.command()
@cli_errors
def export(
    mission: Annotated[Path, typer.Argument(help="A raw MCAP recording.")],
    out: Annotated[Path, typer.Option("--out", help="The decoded MCAP to write.")],
    config: Annotated[Path | None, typer.Option("--config", help="YAML config (its recording section).")] = None,
) -> None:
    """Decode the raw channels into standard ROS 2 messages (PointCloud2, Image, Imu, TwistWithCovarianceStamped, FluidPressure)."""
    from tools.config import load_config
    from tools.export import export_recording

    stats = export_recording(mission, out, load_config(config).recording)
    typer.echo(
        json.dumps(
            {"out": str(out), "messages": dict(sorted(stats.messages.items())), "skipped": dict(sorted(stats.skipped.items()))},
            indent=2,
        )
    )


@app.command("import")
@cli_errors
def import_(
    bags: Annotated[
        list[Path], typer.Argument(help="ROS 1 .bag files, ROS 2 bag directories, or ROS 2 .db3 / .mcap files (merged by time).")
    ],
    out: Annotated[Path, typer.Option("--out", help="The recording to write.")],
    map_file: Annotated[
        Path | None,
        typer.Option(
            "--map",
            help="YAML: robots (id -> usv|auv), topics (bag topic -> /<robot>/<channel>), extrinsics. Default: the common driver topics (/velodyne_packets -> /usv/velodyne/packets).",
        ),
    ] = None,
    config: Annotated[Path | None, typer.Option("--config", help="YAML config (its recording section).")] = None,
) -> None:
    """Import ROS bags as a recording per the contract: VelodyneScan unpacked into its packets, raw-byte topics passed through."""
    from tools.bag_import import import_bags, load_map
    from tools.config import load_config

    stats = import_bags(bags, out, load_map(map_file), load_config(config).recording)
    typer.echo(
        json.dumps(
            {"out": str(out), "units": dict(sorted(stats.units.items())), "ignored": dict(sorted(stats.ignored.items()))},
            indent=2,
        )
    )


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
    env: Annotated[Environment, typer.Argument(help="The simulated environment.")],
    out: Annotated[Path, typer.Option("--out", help="The mission recording to write.")] = Path("mission.mcap"),
    seed: Annotated[int, typer.Option("--seed", help="Seed: the same seed gives the same mission.")] = 0,
    duration: Annotated[float, typer.Option("--duration", help="Mission length, seconds.")] = 300.0,
    auvs: Annotated[int, typer.Option("--auvs", help="Number of AUVs.")] = 2,
    split: Annotated[
        bool, typer.Option("--split", help="One file per robot (OUT's stem + _<robot>.mcap), as each vehicle records.")
    ] = False,
    config: Annotated[Path | None, typer.Option("--config", help="YAML config (its sim section).")] = None,
    realism: Annotated[
        Realism | None,
        typer.Option(
            "--realism",
            help="Dead reckoning, clocks and worlds like the field's, or the ideal ones (default: the config's sim.realism, field).",
        ),
    ] = None,
) -> None:
    """Simulate a mission and write it as a raw-sensor MCAP recording with ground truth (all five wire formats)."""
    from tools.config import load_config
    from tools.sim.cli import sim as run_sim

    if duration <= 0 or auvs < 0:
        raise WaterlineError("--duration must be > 0 and --auvs >= 0")
    cfg = load_config(config)
    sim_cfg = cfg.sim if realism is None else cfg.sim.model_copy(update={"realism": realism.value})
    for p in _with_progress(
        f"simulating {env}", duration, lambda cb: run_sim(env.value, seed, duration, auvs, out, split, sim_cfg, progress=cb)
    ):
        typer.echo(str(p))


def _with_progress(label: str, total: float, job: Callable[[Callable[[float], None]], Any]) -> Any:
    """Run ``job(progress_callback)`` under a rich progress bar over ``total`` seconds of mission time. The bar is
    redrawn from the callback (at most 10 times a second), not by a thread of its own: the simulator forks its
    render processes only from a process with one thread (tools.sim.stream_process)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=True,
        auto_refresh=False,
        disable=not sys.stderr.isatty(),
    ) as bar:
        task = bar.add_task(label, total=total)
        drawn = [0.0]

        def update(t: float) -> None:
            bar.update(task, completed=min(t, total))
            if time.monotonic() - drawn[0] >= 0.1:
                drawn[0] = time.monotonic()
                bar.refresh()

        return job(update)


class LinkFrom(enum.StrEnum):
    """Where ``replay`` takes the USV's modem frames from (tools.mission_replay)."""

    auto = "auto"
    recorded = "recorded"
    simulated = "simulated"


@app.command()
@cli_errors
def replay(
    files: Annotated[list[Path], typer.Argument(help="MCAP recordings of one mission (any number, merged by log time).")],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("replay_out"),
    config: Annotated[Path | None, typer.Option("--config", help="YAML config.")] = None,
    link_loss: Annotated[float | None, typer.Option("--link-loss", help="Frame loss probability.")] = None,
    link_dup: Annotated[float | None, typer.Option("--link-dup", help="Frame duplication probability.")] = None,
    link_reorder: Annotated[float | None, typer.Option("--link-reorder", help="Frame reordering probability.")] = None,
    link_bitflip: Annotated[
        float | None, typer.Option("--link-bitflip", help="Probability a frame arrives with bit errors.")
    ] = None,
    follow: Annotated[
        float | None,
        typer.Option(
            "--follow",
            help="Files are still being written: wait for new chunks; end at the footer or after this many seconds without growth.",
        ),
    ] = None,
    solver: Annotated[
        Solver | None, typer.Option("--solver", help="Merged-graph solver (default: usv.graph.solver of the config).")
    ] = None,
    link_from: Annotated[
        LinkFrom,
        typer.Option(
            "--link",
            help="The USV hears the /<usv>/modem/rx frames as recorded, or a link simulated from the AUV recordings; auto: recorded when the files hold them.",
        ),
    ] = LinkFrom.auto,
    view: ViewFlag = False,
    view_port: ViewPort = 8765,
) -> None:
    """Run every AUV half and the USV half from recordings, the acoustic link as recorded or simulated.

    Writes trajectories/<robot>.tum, metrics.json, closures.json, map.png and results.mcap under OUT.
    """
    from tools.config import load_config
    from tools.mission_replay import mission_duration, run_replay

    cfg = load_config(config)
    faults = {"loss": link_loss, "dup": link_dup, "reorder": link_reorder, "bitflip": link_bitflip}
    link = cfg.replay.link.model_copy(update={k: v for k, v in faults.items() if v is not None})
    follow_s = cfg.replay.follow_s if follow is None else follow
    cfg = cfg.model_copy(update={"replay": cfg.replay.model_copy(update={"link": link, "follow_s": follow_s})})
    cfg = _with_solver(cfg, solver)
    outs = _live_view(view, view_port)
    res = _with_progress(
        "replaying", mission_duration(files), lambda cb: run_replay(files, out, cfg, progress=cb, link=link_from.value, view=outs)
    )  # type: ignore[arg-type]
    _provenance(out, "replay", cfg, [*files, *([config] if config else [])])
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "link_source": res.metrics["link_source"],
                "realtime_factor": round(res.metrics["realtime_factor"], 2),
                "keyframes": res.metrics["keyframes"],
                "unmerged_auvs": res.unmerged,
            }
        )
    )


def _with_solver(cfg: Any, solver: Solver | None) -> Any:
    """``cfg`` with ``usv.graph.solver`` set from ``--solver`` (unchanged without it)."""
    if solver is None:
        return cfg
    graph = cfg.usv.graph.model_copy(update={"solver": solver.value})
    return cfg.model_copy(update={"usv": cfg.usv.model_copy(update={"graph": graph})})


def _provenance(out: Path, step: str, cfg: Any, inputs: list[Path]) -> None:
    """``config.yaml`` and ``waterline.json`` (this command line, version, inputs hashed) into ``out``."""
    from tools.provenance import write_provenance

    write_provenance(out, step, cfg, inputs)


@app.command("eval")
@cli_errors
def eval_(
    out_dir: Annotated[Path, typer.Argument(help="A replay's output folder.")],
    missions: Annotated[list[Path], typer.Argument(help="The mission recordings with ground truth.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the whole evaluation as JSON instead of the table.")] = False,
) -> None:
    """MAE/RMSE against ground truth (USV-aligned, self-aligned, final error) and loop-closure precision/recall.

    Prints a table (JSON with --json); writes eval.json, truth/<robot>.tum, eval_<auv>.png and eval_<auv>_error.png.
    """
    from rich.console import Console

    from tools.evaluate import eval_table, evaluate_run

    result = evaluate_run(out_dir, missions)
    _provenance(out_dir, "eval", None, list(missions))
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        Console(width=None if sys.stdout.isatty() else 120).print(eval_table(result))


@app.command()
@cli_errors
def calibrate(
    runs: Annotated[list[Path], typer.Argument(help="Evaluated replay folders of train missions (closures.json, eval.json).")],
    precision: Annotated[
        float, typer.Option("--precision", min=0.0, max=1.0, help="Fraction of gated registrations that must be correct.")
    ] = 0.9,
    out: Annotated[Path | None, typer.Option("--out", help="Write the chosen gates as a YAML config here.")] = None,
) -> None:
    """Choose the registration gates (overlap, target overlap, ambiguity, conditioning) on train runs.

    Prints the loosest gates whose passed registrations are correct at --precision or better (PCM then keeps the
    consistent ones), the correct registrations' error spread (accuracy_sigmas), the overlap gate of registrations
    around the estimate by the same rule under the chosen other gates (guided_overlap_min, when some AUV joined a
    frame) and the AUVs' dead-reckoning error per keyframe step (graph.min_odometry_sigmas). Use train seeds only
    and report test seeds.
    """
    import yaml

    from tools.gate_calibration import accuracy_sigmas, dead_reckoning_step_sigmas, guided_overlap_min, load_attempts
    from tools.gate_calibration import calibrate as choose

    attempts = load_attempts(runs)
    chosen = choose(attempts, precision)
    sigmas = [round(s, 4) for s in accuracy_sigmas(attempts)]
    guided = load_attempts(runs, guided=True)
    guided_gate = guided_overlap_min(guided, precision, chosen)
    typer.echo(
        f"{len(attempts.correct)} global registrations, {int(attempts.correct.sum())} correct; chosen gates pass "
        f"{chosen.passed_correct} correct and {chosen.passed_wrong} wrong (precision {chosen.precision:.3f}, "
        f"recall {chosen.recall:.3f}); {len(guided.correct)} guided registrations, {int(guided.correct.sum())} correct"
    )
    registration = chosen.as_config() | {"accuracy_sigmas": sigmas}
    if guided_gate is not None:
        registration["guided_overlap_min"] = guided_gate
    step = [round(s, 4) for s in dead_reckoning_step_sigmas(runs)]
    text = yaml.safe_dump({"usv": {"registration": registration, "graph": {"min_odometry_sigmas": step}}}, sort_keys=False)
    typer.echo(text)
    if out is not None:
        out.write_text(text)


@app.command()
@cli_errors
def demo(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("demo_out"),
    config: Annotated[Path | None, typer.Option("--config", help="YAML config.")] = None,
    solver: Annotated[
        Solver | None, typer.Option("--solver", help="Merged-graph solver (default: usv.graph.solver of the config).")
    ] = None,
) -> None:
    """Simulate the bundled default mission (deterministic), replay it end to end, evaluate, print the error table."""
    from tools.config import load_config
    from tools.demo import default_mission_path, run_demo

    cfg = _with_solver(load_config(config), solver)
    run_demo(out, cfg, _with_progress)
    _provenance(out, "demo", cfg, [default_mission_path(out / "mission"), *([config] if config else [])])


@app.command()
@cli_errors
def ablation(
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Output folder: missions are cached under OUT/missions, and a case already evaluated there with the "
            "same config, mission and version is reused (delete its folder to re-run it after changing the code).",
        ),
    ] = Path("ablation_out"),
    envs: Annotated[list[Environment] | None, typer.Option("--env", help="Environments (repeatable); default all three.")] = None,
    train_seeds: Annotated[
        str, typer.Option("--train-seeds", help="Seeds A-B the configuration may be tuned on (reported beside).")
    ] = "0-0",
    test_seeds: Annotated[
        str, typer.Option("--test-seeds", help="Seeds C-D the tables report (disjoint from the train seeds).")
    ] = "1-1",
    duration: Annotated[float, typer.Option("--duration", help="Mission length, seconds.")] = 300.0,
    auvs: Annotated[int, typer.Option("--auvs")] = 2,
    config: Annotated[Path | None, typer.Option("--config", help="YAML config (one for all environments).")] = None,
    readme: Annotated[
        Path | None, typer.Option("--readme", help="Write the tables into this README between the ablation markers.")
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", help="Missions in parallel on a local dask cluster of this many workers (1 = serial).")
    ] = 1,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Address of an existing dask scheduler to run the missions on.")
    ] = None,
) -> None:
    """Reproduce the paper's Table I grid (cases 1-4 + baselines) and Table II message sizes on simulated missions."""
    from tools.ablation import parse_seeds, run_ablation, write_into_readme
    from tools.config import load_config

    chosen = [e.value for e in envs or list(Environment)]
    md = run_ablation(
        out,
        chosen,
        parse_seeds(train_seeds),
        parse_seeds(test_seeds),
        duration,
        auvs,
        load_config(config),
        log=lambda m: typer.echo(m, err=True),
        workers=workers,
        scheduler=scheduler,
    )
    typer.echo(md)
    if readme is not None:
        write_into_readme(readme, md)


@app.command()
@cli_errors
def record(
    config: Annotated[Path, typer.Option("--config", help="YAML config with a live: section naming the robot's sensors.")],
    out: Annotated[Path, typer.Option("--out", help="The MCAP recording to write.")],
    robot: Annotated[str, typer.Option("--robot", help="Robot id (a key of live.robots).")],
    role: Annotated[RoleChoice, typer.Option("--role", help="The robot's role.")],
    duration: Annotated[
        float | None, typer.Option("--duration", help="Stop after this many seconds (default: until Ctrl-C / SIGTERM).")
    ] = None,
    idle_timeout: Annotated[float | None, typer.Option("--idle-timeout", help="Stop after this long without any unit.")] = None,
) -> None:
    """Record every unit of the robot's live sensors per the recording contract; Ctrl-C / SIGTERM closes the file cleanly."""
    from tools.live_run import record_live

    cfg, live = _live_config(config, idle_timeout)
    res = record_live(cfg, live, robot, role.value, out, duration_s=duration, ready=_ready)  # type: ignore[arg-type]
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
    resume: Annotated[
        list[Path] | None,
        typer.Option("--resume", help="Recording(s) of an earlier, killed run of this USV: replayed first, then live goes on."),
    ] = None,
    view: ViewFlag = False,
    view_port: ViewPort = 8765,
) -> None:
    """Live VLP-32C, IMU and AUV modem frames -> LiDAR odometry, loop closures, PCM, merged graph."""
    from tools.live_run import run_usv

    cfg, live = _live_config(config, idle_timeout)
    outs = _live_view(view, view_port)
    res = run_usv(
        cfg, live, robot, record=record_to, out_dir=out, duration_s=duration, ready=_ready, resume=resume or (), view=outs
    )
    if out is not None:
        _provenance(out, "usv run", cfg, [config, *(resume or ())])
    typer.echo(json.dumps(res))


def _live_view(view: bool, port: int) -> list[Any]:
    """The Foxglove WebSocket of ``--view`` on all interfaces (none without ``--view``)."""
    if not view:
        return []
    from tools.live_view import LiveView

    lv = LiveView("0.0.0.0", port)
    typer.echo(json.dumps({"view": f"ws://0.0.0.0:{lv.port}"}), err=True)
    return [lv]


@app.command()
@cli_errors
def play(
    files: Annotated[list[Path], typer.Argument(help="MCAP recordings to play (merged by log time).")],
    speed: Annotated[float, typer.Option("--speed", help="Playback speed factor (2 = twice as fast).")] = 1.0,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="Send where this config's live: section listens (ptys linked at its serial paths)."),
    ] = None,
    robots: Annotated[list[str] | None, typer.Option("--robot", help="Play only these robots (repeatable).")] = None,
    host: Annotated[
        str, typer.Option("--host", help="Destination of UDP channels, address of TCP servers (without --config).")
    ] = "127.0.0.1",
    velodyne_port: Annotated[int, typer.Option("--velodyne-port")] = 2368,
    oculus_port: Annotated[int, typer.Option("--oculus-port", help="Oculus TCP server port.")] = 52100,
    mavlink_port: Annotated[int, typer.Option("--mavlink-port")] = 14550,
    modem_port: Annotated[int | None, typer.Option("--modem-port", help="Send recorded modem/rx frames here (UDP).")] = None,
    wait: Annotated[
        float, typer.Option("--wait", help="Wait this long for TCP clients (the sonar's) before starting the clock.")
    ] = 10.0,
    hold: Annotated[
        bool, typer.Option("--hold", help="After opening every endpoint, start only on SIGUSR1 (once readers opened the ptys).")
    ] = False,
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
        targets = {
            r: RobotTargets(
                velodyne=(host, velodyne_port),
                oculus=(host, oculus_port),
                mavlink=(host, mavlink_port),
                modem_rx=(host, modem_port) if modem_port else None,
            )
            for r in names
        }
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


PLUGIN_GROUP = "waterline.commands"


def add_plugin_commands(target: typer.Typer, plugins: Iterable[EntryPoint] | None = None) -> list[str]:
    """Add the commands that installed packages declare in the ``waterline.commands`` entry-point group (name:
    the command, value: ``module:function`` for typer) to ``target``; ``plugins`` replaces the installed ones.
    A command name already taken is kept; a plugin that does not load is logged and skipped, so one broken
    plugin never takes the other commands down. Returns the names added."""
    taken = {c.name for c in target.registered_commands if c.name}
    taken |= {get_command_name(c.callback.__name__) for c in target.registered_commands if not c.name and c.callback}
    added = []
    for ep in entry_points(group=PLUGIN_GROUP) if plugins is None else plugins:
        if ep.name in taken:
            continue
        try:
            fn = ep.load()
        except (ImportError, AttributeError) as e:
            logging.getLogger(__name__).warning("command %r (%s) does not load: %s", ep.name, ep.value, e)
            continue
        target.command(name=ep.name)(fn)
        taken.add(ep.name)
        added.append(ep.name)
    return added


def main() -> None:
    """Console-script entry point."""
    add_plugin_commands(app)
    app()


if __name__ == "__main__":
    main()
