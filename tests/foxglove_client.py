"""A Foxglove WebSocket client for the tests of the live view (the ``websockets`` package)."""

from __future__ import annotations

import json
import struct
import threading
import time
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from tracker.mcap_source import double, protobuf_fields

SUBPROTOCOL = "foxglove.sdk.v1"
"""What foxglove-sdk 0.30 speaks: the Foxglove WebSocket protocol (v1 messages) under this name; it refuses
``foxglove.websocket.v1``."""
MESSAGE_DATA = 0x01


class Client:
    """A Foxglove WebSocket client: the server's info and channels, subscriptions, decoded message data."""

    def __init__(self, url: str) -> None:
        self._connection = connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=5)
        self.socket: ClientConnection = self._connection.__enter__()  # websockets >= 17.1: as a context manager
        assert self.socket.subprotocol == SUBPROTOCOL
        self.info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.received: dict[str, list[tuple[int, bytes]]] = {}
        self._topics: dict[int, str] = {}
        self._thread: threading.Thread | None = None
        while not self.info or not self.channels:
            self._handle(self.socket.recv(timeout=5))

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            assert frame[0] == MESSAGE_DATA
            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
            self.received.setdefault(self._topics[subscription], []).append((log_time, frame[13:]))
            return
        message = json.loads(frame)
        if message["op"] == "serverInfo":
            self.info = message
        elif message["op"] == "advertise":
            self.channels.update({c["topic"]: c for c in message["channels"]})

    def subscribe(self, *topics: str) -> None:
        subscriptions = []
        for n, topic in enumerate(topics, start=len(self._topics) + 1):
            self._topics[n] = topic
            subscriptions.append({"id": n, "channelId": self.channels[topic]["id"]})
        self.socket.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def listen(self) -> None:
        """Receive in a thread until the server closes the connection (or :meth:`close`)."""

        def run() -> None:
            try:
                while True:
                    self._handle(self.socket.recv())
            except ConnectionClosed:
                pass

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
        if self._thread is not None:
            self._thread.join(timeout=5)


def pose_xy(data: bytes) -> tuple[float, float]:
    """(x, y) m of an encoded foxglove.PoseInFrame."""
    pose = protobuf_fields(bytes(protobuf_fields(data)[3][0]))
    position = protobuf_fields(bytes(pose[1][0]))
    return tuple(double(position[k][0]) if k in position else 0.0 for k in (1, 2))  # type: ignore[return-value]


def wait_for(condition: Any, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)
