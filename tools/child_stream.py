"""A spawned child process that streams keyed items back to its parent, then hands over a result.

A replay runs the parts of a mission that depend on one robot's recording only (the AUV halves, the USV's LiDAR
front end) in children of their own. Each child runs ``work(emit, *args)``: ``emit(item)`` queues an item (sent in
batches of at most 256 items or 50 ms, the queue bounded so a child runs at most 64 batches ahead of its parent), and what ``work`` returns
reaches the parent once every item has. What the child logs (at the parent's level) is handed to the parent's
loggers, so it is printed, or captured, as the parent's; a failing child is a ``WaterlineError`` carrying its
traceback, and a child that dies silently is reported as soon as the parent waits for it.
"""

from __future__ import annotations

import logging
import logging.handlers
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Iterator
from queue import Empty, Full
from typing import Any

from protocol.errors import WaterlineError

Emit = Callable[[Any], None]
_BATCH = 256  # items per message from the child at most
_BATCH_S = 0.05  # ... and the longest an item waits in a batch before it is sent
_QUEUE_BATCHES = 64  # batches the child may run ahead of the parent
_POLL_S = 1.0  # how often a parent waiting for a batch checks that the child is alive


class _Orphaned(BaseException):
    """The process that started this child is gone (killed): nobody reads its queue any more. A ``BaseException``,
    as ``SystemExit`` is, so that it ends the child from wherever it is found (a log handler's errors are caught)."""


def _send(queue: Any, msg: tuple[str, Any], parent: int) -> None:
    """Put ``msg`` on the queue, waiting while it is full, unless the parent is gone (then ``_Orphaned``)."""
    while True:
        if os.getppid() != parent:
            raise _Orphaned
        try:
            queue.put(msg, timeout=_POLL_S)
            return
        except Full:
            continue


class _LogToParent(logging.handlers.QueueHandler):
    """Each record, made picklable (its message formatted), onto the child's queue as a ("log", record) item,
    through ``_send``: a child that logs while its queue is full still finds its parent gone."""

    def __init__(self, queue: Any, parent: int) -> None:
        super().__init__(queue)
        self.parent = parent

    def enqueue(self, record: logging.LogRecord) -> None:
        _send(self.queue, ("log", record), self.parent)


def _child(work: Callable[..., Any], args: tuple[Any, ...], log_level: int, queue: Any) -> None:
    """The child's whole run: ``work``'s items in batches, then ("done", its result) or ("error", traceback). It
    ends as soon as it finds its parent gone (a replay killed outright runs no clean-up of its own)."""
    parent = os.getppid()
    root = logging.getLogger()
    root.handlers[:] = [_LogToParent(queue, parent)]
    root.setLevel(log_level)
    batch: list[Any] = []
    opened = 0.0  # when the batch's first item came

    def emit(item: Any) -> None:
        nonlocal opened
        now = time.monotonic()
        if not batch:
            opened = now
        batch.append(item)
        if len(batch) >= _BATCH or now - opened >= _BATCH_S:
            _send(queue, ("items", batch[:]), parent)
            batch.clear()

    try:
        result = work(emit, *args)
        _send(queue, ("items", batch), parent)
        _send(queue, ("done", (result, time.process_time())), parent)
    except _Orphaned:
        return
    except BaseException:  # noqa: BLE001 - the parent reports it; the child has no one else to tell
        try:
            _send(queue, ("error", traceback.format_exc()), parent)
        except _Orphaned:
            return


class ChildStream:
    """``work(emit, *args)`` in a spawned child named ``name``: ``items()`` in the order emitted, then ``result``
    (and ``cpu_s``, the child's CPU seconds).

    ``what`` names the work in errors ("the AUV halves"). ``work`` and ``args`` must be picklable (a module-level
    function and plain data)."""

    def __init__(self, work: Callable[..., Any], args: tuple[Any, ...], *, name: str, what: str) -> None:
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no state of the parent's threads or BLAS
        self.what = what
        self._queue = ctx.Queue(maxsize=_QUEUE_BATCHES)
        self._proc = ctx.Process(
            target=_child, args=(work, args, logging.getLogger().getEffectiveLevel(), self._queue), name=name
        )
        self._proc.start()
        self._done = False
        self.result: Any = None
        self.cpu_s = 0.0  # the child's CPU seconds, its whole run (start-up included), once the result is in

    def _get(self) -> tuple[str, Any]:
        """The child's next batch or result; its log records meanwhile go to the parent's loggers."""
        while True:
            try:
                msg: tuple[str, Any] = self._queue.get(timeout=_POLL_S)
                if msg[0] == "log":
                    logging.getLogger(msg[1].name).handle(msg[1])
                    continue
                return msg
            except Empty as err:
                if not self._proc.is_alive():
                    raise WaterlineError(
                        f"the process running {self.what} ended without a result (exit code {self._proc.exitcode}); a script "
                        "that starts a replay needs an `if __name__ == '__main__':` guard (the process is spawned: "
                        "it imports the script again), or set the replay to run them inline"
                    ) from err

    def items(self) -> Iterator[Any]:
        """Every item the child emitted, in order, then ``result`` is set; raises WaterlineError if it failed."""
        while not self._done:
            kind, payload = self._get()
            if kind == "items":
                yield from payload
            elif kind == "done":
                (self.result, self.cpu_s), self._done = payload, True
            else:
                raise WaterlineError(f"the process running {self.what} failed:\n{payload}")

    @property
    def process(self) -> Any:
        """The child process (a ``multiprocessing`` process of the spawn context)."""
        return self._proc

    @property
    def done(self) -> bool:
        """Whether every item and the result have arrived."""
        return self._done

    def close(self) -> None:
        """Stop the child (at once if the run ended early) and reap it."""
        if self._proc.is_alive():
            self._proc.join(timeout=5.0 if self._done else 0.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        self._queue.close()
