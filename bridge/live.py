"""The live view: foxglove-sdk's WebSocket server on a run's (or a replay's) channels.

``formation-bridge … --live [HOST:PORT]`` (default ``127.0.0.1:8765``) serves every channel of
:mod:`bridge.record` while the run goes; open it in the Foxglove app (Open connection → Foxglove
WebSocket → ``ws://127.0.0.1:8765``) with ``docs/foxglove-layout.json``. The server is the SDK's:
it runs on its own threads, and the control loop only hands it each message (encoded once for the
recording and the live view); a client that reads too slowly loses its oldest messages
(:data:`BACKLOG` per client), it never holds the loop back.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
from types import TracebackType
from typing import Any

import foxglove
from foxglove.websocket import ServerListener

__all__ = ["BACKLOG", "DEFAULT_ADDRESS", "LiveError", "LiveView", "parse_address"]

DEFAULT_ADDRESS = "127.0.0.1:8765"
BACKLOG = 1024
"""Messages buffered per client before its oldest are dropped (a slow client never slows the loop)."""


SDK_LOGGER = "foxglove.websocket"
"""Where foxglove-sdk's server logs (its Rust log targets, under Python's logging)."""
_CLIENT_ERROR = re.compile(r"client (\S+:\d+): (.*)")
"""An SDK line about one client: ``Error sending message to client 127.0.0.1:59578: IO error: …``."""

log = logging.getLogger(__name__)


class LiveError(Exception):
    """The live view cannot start: a bad ``--live`` address, or a port in use."""


class _ClientErrors(logging.Handler):
    """Takes the SDK server's log records: the errors about one client (a viewer that died or lost
    its network without closing: every message the server still had for it fails, ~10 lines) become
    one ``live view: client … went away`` warning; any other record passes on as it is."""

    def __init__(self) -> None:
        super().__init__()
        self._gone: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        about = _CLIENT_ERROR.search(message) if record.levelno >= logging.WARNING else None
        if about is None:
            log.log(record.levelno, "live view: %s", message)
            return
        client, reason = about.groups()
        with self.lock:  # type: ignore[union-attr]  # Handler.createLock made it
            if client in self._gone:
                return
            self._gone.add(client)
        log.warning("live view: client %s went away (%s)", client, reason)


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` or ``PORT`` (host 127.0.0.1) → (host, port); port 0 picks a free one."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise LiveError(f"--live {text}: expected HOST:PORT (e.g. {DEFAULT_ADDRESS}), the port a number") from None
    if not 0 <= port <= 65535:
        raise LiveError(f"--live {text}: port {port} is not in 0-65535")
    return host, port


def check_free(host: str, port: int) -> None:
    """Raise :class:`LiveError` now if (host, port) cannot be served, before any robot moves (the view
    itself starts with the run; port 0 is always free)."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        with socket.socket(infos[0][0], socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a server binds: only a listener blocks it
            probe.bind(infos[0][4])
    except OSError as error:
        raise LiveError(f"--live {host}:{port}: cannot serve there ({error.strerror or error})") from error


class _Subscriptions(ServerListener):
    """A :class:`foxglove.websocket.ServerListener` that notes the topics clients subscribe to."""

    def __init__(self) -> None:
        self.topics: set[str] = set()
        self.any = threading.Event()
        """Set once a client has subscribed to a channel."""

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.topics.add(channel.topic)
        self.any.set()


class LiveView:
    """A Foxglove WebSocket server on ``context`` (a :class:`bridge.record.Recorder`'s), at ``host``:``port``.

    Raises :class:`LiveError` when the address cannot be bound (in use, unknown host).
    """

    def __init__(self, context: foxglove.Context, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.subscriptions = _Subscriptions()
        """Which topics clients subscribed to (:meth:`wait_for_client`)."""
        self._sdk_log = logging.getLogger(SDK_LOGGER)
        self._client_errors = _ClientErrors()
        self._sdk_log.addHandler(self._client_errors)
        self._sdk_log.propagate = False
        try:
            self.server = foxglove.start_server(
                name="formation-bridge",
                host=host,
                port=port,
                context=context,
                message_backlog_size=BACKLOG,
                server_listener=self.subscriptions,
            )
        except RuntimeError as error:
            self._restore_sdk_log()
            raise LiveError(f"--live {host}:{port}: cannot serve there ({error})") from error
        self.host = host
        self.closed = False

    @property
    def port(self) -> int:
        """The port it serves on (the one picked when asked for 0)."""
        return int(self.server.port)

    @property
    def url(self) -> str:
        """What to open in Foxglove (Open connection → Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def wait_for_client(self, timeout: float | None = None) -> bool:
        """Wait (real time, at most ``timeout`` s; None: for ever) until a client subscribes to a channel."""
        return self.subscriptions.any.wait(timeout)

    def close(self) -> None:
        """Stop serving (clients are disconnected); safe to call twice."""
        if not self.closed:
            self.closed = True
            self.server.stop()
            self._restore_sdk_log()

    def _restore_sdk_log(self) -> None:
        self._sdk_log.removeHandler(self._client_errors)
        self._sdk_log.propagate = not self._sdk_log.handlers

    def __enter__(self) -> LiveView:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()
