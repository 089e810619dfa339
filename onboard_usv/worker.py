"""A background thread with a bounded queue: the USV's loop closure and graph apart from its LiDAR front end.

The front end hands work items over with ``put``; the worker handles them in order. A full queue blocks the
caller (and is counted): the live source keeps buffering sensor units meanwhile, so nothing is lost unless its
own queue overflows too. An exception in the worker is raised again in the caller at the next ``put`` or at
``close``.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

log = logging.getLogger(__name__)
T = TypeVar("T")
_STOP = object()


class Worker(Generic[T]):
    def __init__(self, handle: Callable[[T], None], maxsize: int, name: str) -> None:
        self._handle = handle
        self._queue: queue.Queue[object] = queue.Queue(maxsize)
        self._error: BaseException | None = None
        self.waited = 0  # puts that found the queue full
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self._error is None:
                try:
                    self._handle(item)  # type: ignore[arg-type]
                except BaseException as e:  # noqa: BLE001 - handed to the caller
                    self._error = e

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def put(self, item: T) -> None:
        self._raise()
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.waited += 1
            if self.waited == 1 or self.waited % 100 == 0:
                log.warning("loop closure is behind: its queue is full (%d times so far)", self.waited)
            self._queue.put(item)

    def backlog(self) -> int:
        return self._queue.qsize()

    def close(self) -> None:
        """Handle everything queued, stop the thread, raise what the worker raised."""
        self._queue.put(_STOP)
        self._thread.join()
        self._raise()
