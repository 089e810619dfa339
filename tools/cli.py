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


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
