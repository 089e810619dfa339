"""atheris (libFuzzer) harness over the decoders of ``tests/helpers/fuzz_strategies.py``: one target per run.

    python tests/fuzz/fuzz_decoders.py --list
    python tests/fuzz/fuzz_decoders.py TARGET [CORPUS_DIR] [libFuzzer flags, e.g. -max_total_time=600]
    python tests/fuzz/fuzz_decoders.py TARGET --seed CORPUS_DIR     # write the real-capture seed into CORPUS_DIR
    python tests/fuzz/fuzz_decoders.py TARGET --run FILE...        # re-run inputs (crash-*) without atheris

A finding is any exception other than the target's documented ``WaterlineError``s. Not collected by pytest
(its name does not match ``test_*.py``); imports cleanly without atheris, which only fuzzing needs.
See tests/fuzz/README.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _targets():  # type: ignore[no-untyped-def]
    from tests.helpers.fuzz_strategies import TARGETS

    return TARGETS


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[1] in ("-h", "--help"):
        print(__doc__)
        return 0
    if argv[1] == "--list":
        print("\n".join(sorted(_targets())))
        return 0
    name, rest = argv[1], argv[2:]
    if rest[:1] == ["--seed"]:
        out = Path(rest[1])
        out.mkdir(parents=True, exist_ok=True)
        (out / "seed").write_bytes(_targets()[name].seed())
        return 0
    if rest[:1] == ["--run"]:
        from tests.helpers.fuzz_strategies import run_target

        for f in rest[1:]:
            run_target(_targets()[name], Path(f).read_bytes())
            print(f"{f}: ok")
        return 0
    try:
        import atheris
    except ImportError:
        print("atheris is not installed (pip install atheris; Linux x86-64 wheels for CPython 3.11)", file=sys.stderr)
        return 2
    with atheris.instrument_imports(include=["drivers", "protocol", "mcap", "pymavlink"]):
        import drivers.replay  # noqa: F401 - imported lazily by the mcap target; instrument it too
        from tests.helpers.fuzz_strategies import TARGETS, run_target
    if name not in TARGETS:
        print(f"unknown target {name!r}; one of: {', '.join(sorted(TARGETS))}", file=sys.stderr)
        return 2
    target = TARGETS[name]
    atheris.Setup([argv[0], *rest], lambda data: run_target(target, data))
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
