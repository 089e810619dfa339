"""``waterline bench``: the benchmark suite as a command of the ``waterline`` CLI.

Declared in the ``waterline.commands`` entry-point group (``pyproject.toml``), which ``tools.cli`` loads, so that
``tools`` never imports ``benchmarks``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from benchmarks.suite import MODULES, format_table, machine, run_suite, write_json
from tools.cli import cli_errors


@cli_errors
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="Small sizes: the whole suite in under 2 minutes.")] = False,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the rows and the machine as JSON here.")] = None,
    only: Annotated[
        list[str] | None, typer.Option("--only", help=f"Run only this module (repeatable): {', '.join(MODULES)}.")
    ] = None,
) -> None:
    """Benchmark every real-time module on this computer: calls, median / p90 / max ms, budget and margin, targets."""
    rows = run_suite(quick, only, progress=lambda name: typer.echo(f"running {name} ...", err=True))
    m = machine()
    typer.echo(f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}{' (quick)' if quick else ''}\n")
    typer.echo(format_table(rows))
    if json_out is not None:
        write_json(rows, json_out, quick)
