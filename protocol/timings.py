"""Per-stage timings both halves keep: milliseconds per call, by stage name, in call order."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager


class Timings:
    """``add(stage, ms)`` or ``with timings.time(stage):``; ``ms`` holds every call's duration by stage."""

    def __init__(self) -> None:
        self.ms: dict[str, list[float]] = {}

    def add(self, stage: str, ms: float) -> None:
        self.ms.setdefault(stage, []).append(ms)

    @contextmanager
    def time(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(stage, (time.perf_counter() - t0) * 1e3)
