#!/usr/bin/env python3
"""Run the README's two install commands in a fresh venv of every supported interpreter pyenv has.

For each interpreter (``pyenv root``/versions/3.X.Y with 3.X allowed by ``requires-python``) this copies the
tracked files of the working tree to a scratch folder, creates a fresh venv, runs the install part of each
README command (everything before its last ``&&``: the demo and the suite are not run) and then
``waterline --version``, an import of the compiled dependencies (their versions printed) and a smoke test, and prints one line per interpreter and command with the time it
took. Needs the network to PyPI (or a warm pip cache); takes minutes per interpreter.

    python .ci/check_install.py [--python 3.12] [--keep]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SMOKE = "python -m pytest -q -p no:cacheprovider tests/test_config.py tests/test_frames.py"
IMPORTS = (
    'python -c "import importlib.metadata as m, gtsam, kiss_icp, cv2, numpy, scipy, mcap, rosbags; '
    "print(*(f'{d} {m.version(d)}' for d in ('gtsam', 'kiss-icp', 'opencv-python-headless', 'numpy', 'setuptools')), sep=', ')\""
)


def readme_install_commands(readme: Path) -> list[str]:
    """The install part (before the last ``&&``) of each bash block in the README's 'Two commands' section."""
    text = readme.read_text()
    section = text.split("## Two commands", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)\n```", section, flags=re.S)
    if len(blocks) != 2:
        raise SystemExit(f"expected 2 commands under 'Two commands' in {readme}, found {len(blocks)}")
    return [b.strip().rsplit("&&", 1)[0].strip() for b in blocks]


def supported_minors(pyproject: Path) -> int:
    """The lowest 3.X minor ``requires-python`` allows (a ``>=3.X`` bound)."""
    spec = tomllib.loads(pyproject.read_text())["project"]["requires-python"]
    match = re.fullmatch(r">=\s*3\.(\d+)", spec.strip())
    if match is None:
        raise SystemExit(f"cannot read requires-python {spec!r}")
    return int(match.group(1))


def pyenv_interpreters(min_minor: int) -> dict[str, Path]:
    """Newest pyenv-installed interpreter per supported 3.X, keyed '3.X'."""
    root = Path(subprocess.run(["pyenv", "root"], capture_output=True, text=True, check=True).stdout.strip())
    found: dict[str, tuple[tuple[int, ...], Path]] = {}
    for d in (root / "versions").iterdir():
        m = re.fullmatch(r"3\.(\d+)\.(\d+)", d.name)
        if m is None or int(m.group(1)) < min_minor or not (d / "bin" / "python").exists():
            continue
        key, ver = f"3.{m.group(1)}", (int(m.group(1)), int(m.group(2)))
        if key not in found or found[key][0] < ver:
            found[key] = (ver, d / "bin" / "python")
    return {k: v[1] for k, v in sorted(found.items(), key=lambda kv: kv[1][0])}


def copy_tree(dest: Path) -> None:
    """The tracked and untracked-but-not-ignored files of the working tree (what a fresh clone would hold)."""
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for name in filter(None, files):
        src = ROOT / os.fsdecode(name)
        if src.is_file():
            (dest / src.relative_to(ROOT)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / src.relative_to(ROOT))


def run(cmd: str, cwd: Path, venv: Path) -> tuple[bool, float, str]:
    """Run ``cmd`` in bash with ``venv`` activated; (ok, seconds, last lines of output)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYENV_VERSION")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    t0 = time.monotonic()
    proc = subprocess.run(["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True)
    tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-5:])
    return proc.returncode == 0, time.monotonic() - t0, tail


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", action="append", help="only these 3.X (repeatable)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch folders")
    args = ap.parse_args()
    commands = readme_install_commands(ROOT / "README.md")
    interpreters = pyenv_interpreters(supported_minors(ROOT / "pyproject.toml"))
    if args.python:
        interpreters = {k: v for k, v in interpreters.items() if k in args.python}
    if not interpreters:
        print("no supported interpreter found under pyenv", file=sys.stderr)
        return 1
    failures = 0
    for minor, python in interpreters.items():
        for i, cmd in enumerate(commands, 1):
            scratch = Path(tempfile.mkdtemp(prefix=f"waterline-install-{minor}-"))
            tree, venv = scratch / "waterline", scratch / "venv"
            tree.mkdir()
            copy_tree(tree)
            t0 = time.monotonic()
            subprocess.run([str(python), "-m", "venv", str(venv)], check=True)
            steps = [cmd, "waterline --version", IMPORTS] + ([SMOKE] if i == 2 else [])
            for step in steps:
                ok, secs, tail = run(step, tree, venv)
                print(f"python {minor} command {i}: {'ok  ' if ok else 'FAIL'} {secs:7.1f} s  {step}", flush=True)
                if ok and step == IMPORTS:
                    print("    " + tail, flush=True)
                if not ok:
                    print("    " + tail.replace("\n", "\n    "), flush=True)
                    failures += 1
                    break
            print(f"python {minor} command {i}: total {time.monotonic() - t0:.1f} s", flush=True)
            if not args.keep:
                shutil.rmtree(scratch, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
