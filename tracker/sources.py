"""Frame sources: a live camera (newest frame only), a folder of images, a recorded video.

Every source is a :class:`FrameSource`: ``read()`` gives the next :class:`Frame` (a uint8
image and its capture time in seconds on the clock the source was given) or None, and
``close()`` releases what the source holds. Every source is a context manager, and
closing it twice is harmless; a closed source reads None. The synthetic camera
(:class:`sim.camera.SyntheticCamera`) is one too.

A live camera that gives no timestamp is stamped with the grabber's receipt time minus a
configured latency. Recorded frames (a folder, a video) are stamped ``start + t_k``: ``t_k``
is the frame's recorded offset from the first frame, ``start`` the clock's time at the
first ``read()``.
"""

from __future__ import annotations

import atexit
import logging
import os
import threading
import weakref
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, Self, runtime_checkable

import cv2
import numpy as np

from khepera.clock import Clock, RealClock

from .errors import TrackerError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
RECONNECT_BACKOFF = (0.5, 1.0, 2.0, 4.0, 5.0)
"""s: waits before each attempt to reopen a dead camera stream; the last one repeats."""
READ_FAILURES_BEFORE_REOPEN = 5
"""Failed ``read()`` calls in a row after which a camera stream counts as dead and is reopened."""
READ_RETRY = 0.01
"""s: wait after a failed ``read()`` before the next one."""
JOIN_TIMEOUT = 5.0
"""s: how long ``close()`` waits for a grabber thread stuck in ``VideoCapture.read()``."""
DEFAULT_FPS = 25.0
"""frames/s assumed for a video whose container states no rate."""

log = logging.getLogger("tracker.sources")


@dataclass(frozen=True, eq=False)
class Frame:
    """One captured image: ``image`` (uint8, grey or BGR) and ``stamp``, its capture time (s) on the
    clock the source was given. Frames compare by identity (an image has no single truth value)."""

    image: np.ndarray
    stamp: float


@runtime_checkable
class FrameSource(Protocol):
    """Anything that gives frames: the live camera, an image folder, a video, the synthetic camera."""

    def read(self) -> Frame | None:
        """The next frame, or None when none is ready (yet, or any more, or the source is closed)."""
        ...

    def close(self) -> None:
        """Release the source (thread, capture device); harmless when already closed."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc_info: object) -> None: ...


class ClosesOnExit(ABC):
    """Base of a source with ``close()``: used as a context manager, it is closed on exit."""

    @abstractmethod
    def close(self) -> None:
        """Release the source; harmless when already closed."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class Capture(Protocol):
    """What the grabber needs of a ``cv2.VideoCapture`` (a test may give a stand-in)."""

    def isOpened(self) -> bool: ...

    def read(self) -> tuple[bool, Any]: ...

    def release(self) -> None: ...


FFMPEG_LOG = "OPENCV_FFMPEG_LOGLEVEL"
"""FFmpeg's own log level in OpenCV (-8: quiet), read when a capture opens: a stream that is not up
yet printed FFmpeg's ``[tcp @ 0x…] Connection refused`` beside the grabber's own message, which
names the source. Set it in the environment to hear FFmpeg again."""


def open_capture(source: int | str) -> Capture:
    """A ``cv2.VideoCapture`` on ``source`` that buffers one frame at most (no stale queue)."""
    os.environ.setdefault(FFMPEG_LOG, "-8")
    capture = cv2.VideoCapture(source)
    capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return capture


def reconnect_delay(attempt: int, schedule: Sequence[float] = RECONNECT_BACKOFF) -> float:
    """Seconds to wait before reopening attempt ``attempt`` (0 first); the schedule's last entry repeats."""
    return schedule[min(attempt, len(schedule) - 1)]


_open_grabbers: weakref.WeakSet[LatestFrameGrabber] = weakref.WeakSet()


@atexit.register
def _close_open_grabbers() -> None:
    """A grabber nobody closed is closed at exit: its thread must not outlive the interpreter."""
    for grabber in list(_open_grabbers):
        grabber.close()


class LatestFrameGrabber(ClosesOnExit):
    """Reads a camera in a thread and keeps only the newest frame (no stale queue).

    When the stream dies (``read()`` fails :data:`READ_FAILURES_BEFORE_REOPEN` times in a row) the
    thread releases it and reopens it after each wait of ``backoff``; frames resume once it is
    back. :attr:`connected` and :attr:`last_error` tell a status line what happened. The thread
    owns the capture: it releases it when it ends, never while a ``read()`` is in progress.
    Its waits are real time (a camera is hardware); its stamps are on ``clock``.

    Args:
        source: device index, file or stream URL.
        latency: s, subtracted from the receipt time (exposure to arrival; measure your camera).
        clock: what frames are stamped on (default :class:`~khepera.clock.RealClock`).
        capture_factory: opens ``source`` (default :func:`open_capture`).
        backoff: s, waits before the reopening attempts (see :func:`reconnect_delay`).

    Raises:
        TrackerError: the source cannot be opened at all.
    """

    def __init__(
        self,
        source: int | str,
        latency: float = 0.03,
        *,
        clock: Clock | None = None,
        capture_factory: Callable[[int | str], Capture] = open_capture,
        backoff: Sequence[float] = RECONNECT_BACKOFF,
    ) -> None:
        if not backoff or min(backoff) <= 0:
            raise TrackerError(f"camera {source!r}: backoff must be waits > 0 s, got {list(backoff)!r}")
        self.source = source
        self.latency = latency
        self.clock = clock or RealClock()
        self.backoff = tuple(backoff)
        self._factory = capture_factory
        capture = capture_factory(source)
        if not capture.isOpened():
            capture.release()
            raise TrackerError(f"cannot open camera source {source!r}")
        self.connected = True
        """False while the stream is dead and being reopened."""
        self.last_error: str | None = None
        """What went wrong last (kept after the stream is back), for status lines."""
        self._latest: Frame | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(capture,), name=f"camera {source}", daemon=True)
        self._thread.start()
        _open_grabbers.add(self)

    @property
    def running(self) -> bool:
        """True while the grabbing thread is alive."""
        return self._thread.is_alive()

    def _run(self, capture: Capture | None) -> None:
        failures = 0
        try:
            while not self._stop.is_set():
                if capture is None:
                    capture = self._reopen()
                    continue
                ok, image = self._grab(capture)
                if ok:
                    failures = 0
                    with self._lock:
                        self._latest = Frame(image, self.clock.now() - self.latency)
                elif (failures := failures + 1) < READ_FAILURES_BEFORE_REOPEN:
                    self._stop.wait(READ_RETRY)
                else:
                    capture.release()
                    capture, failures = None, 0
                    self.connected = False
                    self.last_error = f"camera {self.source!r}: {READ_FAILURES_BEFORE_REOPEN} reads in a row failed"
        finally:
            if capture is not None:
                capture.release()

    def _grab(self, capture: Capture) -> tuple[bool, Any]:
        """One ``capture.read()``; a backend's exception counts as a failed read (the thread goes on)."""
        try:
            return capture.read()
        except Exception as error:
            self.last_error = f"camera {self.source!r}: read raised {error!r}"
            return False, None

    def _reopen(self) -> Capture | None:
        """Reopen the dead stream after the backoff waits; None when closed before it came back."""
        attempt = 0
        while not self._stop.wait(reconnect_delay(attempt, self.backoff)):
            attempt += 1
            try:
                capture = self._factory(self.source)
            except Exception as error:  # a backend's error must not end the thread
                self.last_error = f"camera {self.source!r}: reopening failed (attempt {attempt}): {error}"
                continue
            if capture.isOpened():
                self.connected = True
                return capture
            capture.release()
            self.last_error = f"camera {self.source!r}: cannot reopen (attempt {attempt})"
        return None

    def read(self) -> Frame | None:
        """The newest frame since the last ``read()``, or None if none arrived since."""
        with self._lock:
            latest, self._latest = self._latest, None
        return latest

    def close(self) -> None:
        """Stop the thread, wait for it to end (it releases the capture) and drop any unread frame.

        A thread stuck in ``VideoCapture.read()`` for :data:`JOIN_TIMEOUT` s is left to release the
        capture when that read returns; this is logged and kept in :attr:`last_error`, not raised,
        so that whoever closes the camera goes on to stop the robots.
        """
        self._stop.set()
        _open_grabbers.discard(self)
        self._thread.join(timeout=JOIN_TIMEOUT)
        with self._lock:
            self._latest = None
        if self._thread.is_alive():
            self.last_error = f"camera {self.source!r}: its thread did not stop within {JOIN_TIMEOUT} s"
            log.warning("%s (stuck in VideoCapture.read(); it releases the capture when that returns)", self.last_error)


class _Recording(ClosesOnExit):
    """Recorded frames replayed on a clock: paced at the recorded rate, or as fast as asked.

    Subclasses give :meth:`_next`: the next recorded image and its offset (s) from the first.
    """

    def __init__(self, clock: Clock | None, pace: bool) -> None:
        self.clock = clock or RealClock()
        self.pace = pace
        self.skipped = 0
        """Frames passed over because a newer one was due when ``read()`` was called (paced only)."""
        self.closed = False
        self.ended = False
        """True once a read found no frame after the last one given: the recording has no more."""
        self.rate: float | None = None
        """Frames per second the recording holds, where it says (None: not known before reading it)."""
        self._start: float | None = None
        self._ahead: tuple[np.ndarray, float] | None = None

    @abstractmethod
    def _next(self) -> tuple[np.ndarray, float] | None:
        """The next recorded image and its offset (s) from the first, or None after the last."""

    def read(self) -> Frame | None:
        """The next frame stamped ``start + t_k``; paced, None until it is due, and the newest due
        frame when several are; None after the last one."""
        if self.closed:
            return None
        if self._start is None:
            self._start = self.clock.now()
        if self._ahead is None and not self.ended:
            self._ahead = self._next()
        if self._ahead is None:
            self.ended = True
            return None
        if not self.pace:
            (image, offset), self._ahead = self._ahead, None
            return Frame(image, self._start + offset)
        now = self.clock.now()
        if now < self._start + self._ahead[1]:
            return None
        frame, self._ahead = self._ahead, self._next()
        while self._ahead is not None and now >= self._start + self._ahead[1]:
            frame, self._ahead = self._ahead, self._next()
            self.skipped += 1
        return Frame(frame[0], self._start + frame[1])

    def close(self) -> None:
        self.closed = True
        self._ahead = None


class ImageFolder(_Recording):
    """Images of a folder in name order, image k at offset ``k / fps`` (read grey).

    Args:
        folder: the folder.
        fps: frames/s the images were taken at.
        clock: what frames are stamped on (default :class:`~khepera.clock.RealClock`).
        pace: True returns image k no earlier than ``start + k / fps``; False (default) returns
            every image in order at once.

    Raises:
        TrackerError: no images in the folder, or ``fps`` not > 0.
    """

    def __init__(
        self, folder: str | Path, fps: float = DEFAULT_FPS, *, clock: Clock | None = None, pace: bool = False
    ) -> None:
        super().__init__(clock, pace)
        if not fps > 0:
            raise TrackerError(f"{folder}: fps must be > 0 frames/s, got {fps!r}")
        if not Path(folder).is_dir():
            raise TrackerError(f"{folder}: not a folder of images")
        self.paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise TrackerError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.fps = fps
        self._index = 0

    def _next(self) -> tuple[np.ndarray, float] | None:
        if self._index >= len(self.paths):
            return None
        path = self.paths[self._index]
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise TrackerError(f"{path}: not a readable image")
        offset = self._index / self.fps
        self._index += 1
        return image, offset


class VideoReplay(_Recording):
    """A recorded video, frame by frame, at the offsets the video records.

    Args:
        path: the video file.
        clock: what frames are stamped on (default :class:`~khepera.clock.RealClock`).
        pace: True (default) replays at the recorded rate: frame k is not returned before
            ``start + t_k`` (``read()`` returns None until then, never waits); False returns every
            frame in order at once (offline re-tracking).

    Raises:
        TrackerError: the video cannot be opened.
    """

    def __init__(self, path: str | Path, *, clock: Clock | None = None, pace: bool = True) -> None:
        super().__init__(clock, pace)
        self.path = Path(path)
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise TrackerError(f"{path}: cannot open the video")
        rate = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = rate if rate > 0 else DEFAULT_FPS
        self.rate = rate if rate > 0 else None
        self._first: float | None = None
        self._last = 0.0

    def _next(self) -> tuple[np.ndarray, float] | None:
        ok, image = self._capture.read()
        if not ok:
            return None
        recorded = self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0  # after read(): this frame's time
        if self._first is None:
            self._first = recorded
            offset = 0.0
        else:
            offset = recorded - self._first
            if not offset > self._last:  # no usable timestamps: one frame period on
                offset = self._last + 1.0 / self.fps
        self._last = offset
        return image, offset

    def close(self) -> None:
        super().close()
        self._capture.release()
