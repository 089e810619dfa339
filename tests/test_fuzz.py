"""Fuzzing every decoder: truncations, absurd length fields, mutated real captures, 1 MB adversarial inputs.

Fills the gaps left by the per-decoder tests (which already cover random bytes and mutations for most of
them): every target here gets truncations and absurd length fields; the ones without mutation/random-byte
tests get those; all get a memory bound and a hang guard. Targets and strategies: ``tests/helpers/fuzz_strategies.py``.
"""

from __future__ import annotations

import subprocess
import sys
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.helpers.fuzz_strategies import (
    TARGETS,
    Hang,
    absurd_lengths,
    adversarial_megabyte,
    mutations,
    run_target,
    truncations,
    watchdog,
)

HANG_S = 20.0  # per input: a hang guard, orders of magnitude above a normal run (see watchdog)
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
# no mutated-capture test elsewhere ("mcap" covers the damaged-chunk findings in tests/fuzz/findings/mcap)
NEEDS_MUTATION = ["pcap", "bearings", "frames", "coded_frames", "message", "velodyne", "mcap"]
NEEDS_RANDOM = ["tlog", "mcap", "bearings"]  # no random-bytes test elsewhere


def _run(name: str, data: bytes) -> None:
    with watchdog(HANG_S):
        run_target(TARGETS[name], data)


@pytest.mark.parametrize("name", sorted(TARGETS))
@FUZZ
@given(data=st.data())
def test_truncations_never_raise(name: str, data: st.DataObject) -> None:
    _run(name, data.draw(truncations(TARGETS[name].seed())))


@pytest.mark.parametrize("name", sorted(n for n, t in TARGETS.items() if t.length_fields))
@FUZZ
@given(data=st.data())
def test_absurd_length_fields_never_raise(name: str, data: st.DataObject) -> None:
    t = TARGETS[name]
    _run(name, data.draw(absurd_lengths(t.seed(), t.length_fields)))


@pytest.mark.parametrize("name", NEEDS_MUTATION)
@FUZZ
@given(data=st.data())
def test_mutated_seeds_never_raise(name: str, data: st.DataObject) -> None:
    _run(name, data.draw(mutations(TARGETS[name].seed())))


@pytest.mark.parametrize("name", NEEDS_RANDOM)
@FUZZ
@given(blob=st.binary(max_size=2000))
def test_random_bytes_never_raise(name: str, blob: bytes) -> None:
    _run(name, blob)


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_adversarial_megabyte_bounded_memory_no_hang(name: str) -> None:
    """Max-length headers tiled, sync bytes tiled, valid units tiled: peak traced memory under 16x the input."""
    t = TARGETS[name]
    inputs = adversarial_megabyte(t, t.adversarial_bytes)
    assert len(inputs) >= 2
    for data in inputs:
        tracemalloc.start()
        try:
            _run(name, data)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 16 * len(data), f"{name}: peak {peak / 2**20:.1f} MB for a {len(data) / 2**20:.2f} MB input"


def test_watchdog_catches_a_hang() -> None:
    with pytest.raises(Hang):
        with watchdog(0.05):
            while True:
                pass


def test_an_undocumented_exception_escapes() -> None:
    from dataclasses import replace

    def boom(_: bytes) -> None:
        raise KeyError("x")

    with pytest.raises(KeyError):
        run_target(replace(TARGETS["message"], run=boom), b"")


def test_atheris_harness_lists_seeds_and_reruns_without_atheris(tmp_path: Path) -> None:
    harness = Path(__file__).parent / "fuzz" / "fuzz_decoders.py"
    listed = subprocess.run([sys.executable, str(harness), "--list"], capture_output=True, text=True, check=True)
    assert listed.stdout.split() == sorted(TARGETS)
    subprocess.run([sys.executable, str(harness), "frames", "--seed", str(tmp_path)], check=True)
    rerun = subprocess.run(
        [sys.executable, str(harness), "frames", "--run", str(tmp_path / "seed")], capture_output=True, text=True
    )
    assert rerun.returncode == 0 and rerun.stdout.strip().endswith(": ok")
