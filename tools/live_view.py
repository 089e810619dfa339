"""A live view of the estimate: the snapshot messages of tools.results_mcap served over a Foxglove WebSocket.

Open Foxglove, "Open connection", ``ws://HOST:PORT`` (default port 8765), and load
``tools/foxglove/waterline_layout.json``. Needs the optional ``foxglove-sdk`` package
(``pip install 'waterline-slam[view]'``).
"""

from __future__ import annotations

import logging
from typing import Any

from protocol.errors import ConfigError
from tools.results_mcap import RosMessage

log = logging.getLogger(__name__)


class LiveView:
    """A ``MessageOut`` that serves every message to the Foxglove WebSocket clients subscribed to its topic."""

    def __init__(self, host: str, port: int) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("--view needs the foxglove-sdk package: pip install 'waterline-slam[view]'") from None
        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="waterline", host=host, port=port, context=self._context)
        except Exception as e:  # noqa: BLE001 - a busy or forbidden port is a usage error, not a crash
            raise ConfigError(f"--view: cannot serve on {host}:{port}: {e}") from None
        self._channels: dict[str, Any] = {}
        log.info("live view on ws://%s:%d", host, self.port)

    @property
    def port(self) -> int:
        return int(self._server.port)

    def put(self, msg: RosMessage) -> None:
        ch = self._channels.get(msg.topic)
        if ch is None:
            schema = self._foxglove.Schema(name=msg.typename, encoding="ros2msg", data=msg.msgdef.encode())
            ch = self._channels[msg.topic] = self._foxglove.Channel(
                msg.topic, schema=schema, message_encoding="cdr", context=self._context
            )
        ch.log(msg.cdr, log_time=msg.log_time)

    def close(self) -> None:
        """Stop serving (the estimate's last snapshot has been sent)."""
        self._server.stop()
