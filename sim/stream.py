"""A camera stream over HTTP: any frame source served as MJPEG, standing in for a network camera.

:class:`MjpegStream` reads its :class:`tracker.sources.FrameSource` (the synthetic camera of an
emulated world, say) at a fixed rate on the real clock, in one thread, and serves the newest
frame as a ``multipart/x-mixed-replace`` HTTP response, one JPEG per part, on ``path``. That
is what IP cameras and ``mjpg-streamer`` serve, and what ``cv2.VideoCapture(url)`` opens
through FFMPEG, so the bridge reads it exactly as it reads a real ceiling camera.

Bounded everywhere: one encoded frame is kept (a slow client skips frames, nothing queues),
at most ``max_clients`` clients are served at once (others get 503), frames are only read
while a client is connected, a client that stops reading is dropped after ``send_timeout``,
and :meth:`MjpegStream.close` ends every thread and connection within a second.
"""

from __future__ import annotations

import http.server
import logging
import socket
import threading
import time
from types import TracebackType
from typing import Any

import cv2

from tracker.sources import FrameSource

from .errors import SimError

__all__ = ["BOUNDARY", "MjpegStream"]

log = logging.getLogger(__name__)

BOUNDARY = "frame"
"""The multipart boundary between JPEG parts."""
POLL = 0.1
"""s: longest wait of a thread before it checks whether the stream is closing."""


class MjpegStream:
    """Serves a frame source as an MJPEG stream on ``http://host:port/path`` (real time).

    Args:
        source: the frames (read from the stream's own thread; closed with the stream).
        rate: frames/s read from ``source`` and sent to each client.
        host: address to listen on.
        port: TCP port (0 picks a free one; see :attr:`url`).
        path: the stream's path; any other path answers 404.
        quality: JPEG quality, 1-100.
        max_clients: clients served at once.
        send_timeout: s, a client that accepts no data for this long is dropped.

    Raises:
        SimError: a bad rate, quality or client limit, or the port cannot be bound.
    """

    def __init__(
        self,
        source: FrameSource,
        rate: float,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        path: str = "/camera.mjpg",
        quality: int = 90,
        max_clients: int = 4,
        send_timeout: float = 5.0,
    ) -> None:
        if not rate > 0:
            raise SimError(f"stream rate must be > 0 frames/s, got {rate!r}")
        if not 1 <= quality <= 100:
            raise SimError(f"JPEG quality must be in 1-100, got {quality!r}")
        if max_clients < 1:
            raise SimError(f"max_clients must be >= 1, got {max_clients!r}")
        self.source = source
        self.period = 1.0 / rate
        self.path = path if path.startswith("/") else "/" + path
        self.quality = int(quality)
        self.max_clients = max_clients
        self.send_timeout = send_timeout
        self.frames_sent = 0
        """JPEG parts written to clients so far (all clients)."""
        self._frame = threading.Condition()
        self._jpeg: bytes | None = None
        self._sequence = 0
        self._clients: set[socket.socket] = set()
        self._closing = threading.Event()
        self._closed = False
        try:
            self._server = _Server((host, port), _handler(self))
        except OSError as error:
            raise SimError(f"camera stream: cannot listen on {host}:{port}: {error}") from error
        bound_host, bound_port = self._server.socket.getsockname()[:2]
        self.url = f"http://{bound_host}:{bound_port}{self.path}"
        """What a client opens (``cv2.VideoCapture(stream.url)``)."""
        self._threads = [
            threading.Thread(target=self._server.serve_forever, args=(POLL,), name="mjpeg accept", daemon=True),
            threading.Thread(target=self._produce, name="mjpeg frames", daemon=True),
        ]

    @property
    def clients(self) -> int:
        """Clients being served now."""
        with self._frame:
            return len(self._clients)

    def start(self) -> MjpegStream:
        """Start accepting clients and reading frames; returns the stream."""
        for thread in self._threads:
            thread.start()
        return self

    def close(self) -> None:
        """Stop serving: end every client's response, the threads and the source; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        with self._frame:
            self._frame.notify_all()
            for client in self._clients:
                try:
                    client.shutdown(socket.SHUT_RDWR)  # unblocks a send to a client that stopped reading
                except OSError:
                    pass
        if self._threads[0].is_alive():
            self._server.shutdown()
        self._server.server_close()  # joins the client threads
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout=2.0)
        self.source.close()

    def __enter__(self) -> MjpegStream:
        return self.start()

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ frames

    def _produce(self) -> None:
        """Read and encode a frame every period while a client is connected (deadlines do not drift)."""
        due = time.monotonic()
        while not self._closing.is_set():
            if not self.clients:
                self._closing.wait(POLL / 4)
                due = time.monotonic()
                continue
            try:
                frame = self.source.read()
            except Exception:  # a source's failure must not end the stream's thread
                log.exception("camera stream: reading a frame failed")
                frame = None
            if frame is not None:
                ok, encoded = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
                if ok:
                    with self._frame:
                        self._jpeg, self._sequence = encoded.tobytes(), self._sequence + 1
                        self._frame.notify_all()
            due += self.period
            late = time.monotonic() - due
            if late > self.period:  # fell behind (a slow render): skip, do not burst
                due += late // self.period * self.period
            self._closing.wait(max(0.0, due - time.monotonic()))

    def _next(self, after: int) -> tuple[bytes, int] | None:
        """The first frame newer than sequence ``after``; None once the stream is closing."""
        with self._frame:
            while self._sequence <= after or self._jpeg is None:
                if self._closing.is_set():
                    return None
                self._frame.wait(POLL)
            if self._closing.is_set():
                return None
            return self._jpeg, self._sequence

    # ------------------------------------------------------------------ clients

    def _admit(self, client: socket.socket) -> bool:
        with self._frame:
            if self._closing.is_set() or len(self._clients) >= self.max_clients:
                return False
            self._clients.add(client)
            return True

    def _leave(self, client: socket.socket) -> None:
        with self._frame:
            self._clients.discard(client)

    def _serve(self, handler: http.server.BaseHTTPRequestHandler) -> None:
        """One client's response: the multipart headers, then a part per new frame until it leaves."""
        if handler.path.split("?", 1)[0] != self.path:
            handler.send_error(404, f"no stream here; the camera is at {self.path}")
            return
        if not self._admit(handler.connection):
            handler.send_error(503, f"the stream serves {self.max_clients} client(s) at once")
            return
        try:
            handler.send_response(200)
            handler.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
            handler.send_header("Cache-Control", "no-cache, no-store")
            handler.send_header("Connection", "close")
            handler.end_headers()
            sequence = 0
            while (latest := self._next(sequence)) is not None:
                jpeg, sequence = latest
                head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                handler.wfile.write(head.encode("ascii") + jpeg + b"\r\n")
                handler.wfile.flush()
                self.frames_sent += 1
        except OSError as error:  # the client went away (or stopped reading): its thread ends
            log.info("camera stream: client %s left (%s)", handler.client_address, error)
        finally:
            self._leave(handler.connection)
            handler.close_connection = True


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = False
    block_on_close = True  # server_close() joins the client threads (each ends within POLL of closing)
    allow_reuse_address = True


def _handler(stream: MjpegStream) -> type[http.server.BaseHTTPRequestHandler]:
    """A request handler class bound to ``stream``."""

    class Handler(http.server.BaseHTTPRequestHandler):
        timeout = stream.send_timeout
        protocol_version = "HTTP/1.0"

        def do_GET(self) -> None:
            stream._serve(self)

        def log_message(self, format: str, *args: Any) -> None:
            log.info("camera stream: %s %s", self.address_string(), format % args)

    return Handler
