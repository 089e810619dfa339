"""A generator run in its own process: the simulator renders its heavy streams (LiDAR, each sonar) side by side.

``in_process(fn, args)`` yields what ``fn(*args)`` yields, in the same order, while a forked child process computes
it ahead, a bounded number of batches at a time. Each stream draws from its own random generator, so the events
are the same as in one process. Children are forked only from a process with no other thread (a fork copies no
thread, so a lock another one held would stay held) and one that may have children (a dask worker may not); the
fork needs no ``if __name__ == "__main__"`` guard in the caller's script. An exception in the child is raised in
the caller; a child that dies without one raises ``WaterlineError``.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import threading
import traceback
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from protocol.errors import WaterlineError

T = TypeVar("T")
_POLL_S = 1.0  # how often a caller waiting for a batch checks that the child is still alive


class _Failed:
    """What a child sends instead of a batch when its generator raised."""

    def __init__(self, text: str) -> None:
        self.text = text


def can_fork_children() -> bool:
    """Whether streams may run in forked children: the platform forks, more than one CPU is ours, this is the
    process's only thread and it may have children."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return (
        "fork" in multiprocessing.get_all_start_methods()
        and cpus > 1
        and threading.active_count() == 1
        and not multiprocessing.current_process().daemon
    )


def _produce(out: Any, fn: Callable[..., Iterator[Any]], args: tuple[Any, ...], batch: int) -> None:
    items: list[Any] = []
    try:
        for item in fn(*args):
            items.append(item)
            if len(items) == batch:
                out.put(items)
                items = []
        if items:
            out.put(items)
        out.put(None)
    except BaseException:  # the caller re-raises it
        out.put(_Failed(traceback.format_exc()))


def in_process(fn: Callable[..., Iterator[T]], args: tuple[Any, ...], name: str, batch: int, ahead: int = 4) -> Iterator[T]:
    """``fn(*args)``'s items, computed in a child process ``batch`` items at a time, at most ``ahead`` batches
    ahead of the caller. ``fn`` and ``args`` must pickle (a module-level function and plain data); ``name`` says
    which stream it is in errors."""
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue(maxsize=ahead)
    child = ctx.Process(target=_produce, args=(out, fn, args, batch), daemon=True)
    child.start()
    try:
        while True:
            try:
                got = out.get(timeout=_POLL_S)
            except queue.Empty:
                if not child.is_alive():
                    raise WaterlineError(f"simulator stream {name} died (exit code {child.exitcode})") from None
                continue
            if got is None:
                return
            if isinstance(got, _Failed):
                raise WaterlineError(f"simulator stream {name} failed in its process:\n{got.text}")
            yield from got
    finally:
        if child.is_alive():
            child.terminate()
        child.join()
        out.close()
