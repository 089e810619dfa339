"""Work for a child stream that never ends on its own (it emits until its parent stops reading)."""

from __future__ import annotations

from tools.child_stream import Emit


def endless(emit: Emit) -> None:
    while True:
        emit(0)
