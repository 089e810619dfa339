"""Work for a child stream that never ends on its own (it emits, or logs, until its parent stops reading)."""

from __future__ import annotations

import logging

from tools.child_stream import Emit


def endless(emit: Emit) -> None:
    while True:
        emit(0)


def endless_logging(emit: Emit) -> None:
    while True:
        logging.getLogger("endless").warning("still here")
