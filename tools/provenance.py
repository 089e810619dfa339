"""What made an output folder: ``config.yaml`` (the effective config) and ``waterline.json`` (version, command, inputs).

``waterline.json`` holds one entry per step that wrote into the folder (``replay``, ``eval``, ``demo``,
``usv run``), so evaluating a replay's folder adds to the replay's record instead of replacing it.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from tools.config import WaterlineConfig, dump_config

DISTRIBUTION = "waterline-slam"
CONFIG_FILE = "config.yaml"
PROVENANCE_FILE = "waterline.json"
_HASH_BLOCK_BYTES = 1 << 20


def waterline_version() -> str:
    """The installed distribution's version; ``unknown`` when run from a source tree that was never installed."""
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown"


def file_digest(path: Path) -> dict[str, Any]:
    """Path, size in bytes and SHA-256 (hex) of one input file."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(_HASH_BLOCK_BYTES):
            h.update(block)
    return {"path": str(path.resolve()), "bytes": path.stat().st_size, "sha256": h.hexdigest()}


def provenance(inputs: Sequence[Path], argv: Sequence[str]) -> dict[str, Any]:
    """The content of ``waterline.json``: version, command line, interpreter, time written, every input file hashed."""
    return {
        "waterline": waterline_version(),
        "command": list(argv),
        "cwd": str(Path.cwd()),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "written_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "inputs": [file_digest(p) for p in inputs if p.is_file()],
    }


def write_provenance(
    out_dir: Path, step: str, cfg: WaterlineConfig | None, inputs: Sequence[Path], argv: Sequence[str] | None = None
) -> None:
    """Write ``config.yaml`` (the text ``waterline config check`` prints; only for steps that take a config) and
    set ``step``'s entry of ``waterline.json`` in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg is not None:
        (out_dir / CONFIG_FILE).write_text(dump_config(cfg))
    path = out_dir / PROVENANCE_FILE
    try:
        steps = json.loads(path.read_text()) if path.is_file() else {}
    except json.JSONDecodeError:
        steps = {}
    if not isinstance(steps, dict):
        steps = {}
    steps[step] = provenance(inputs, sys.argv if argv is None else argv)
    path.write_text(json.dumps(steps, indent=2) + "\n")
