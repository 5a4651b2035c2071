"""Frame sources: a live camera (newest frame only), a folder of images, a recorded video.

Every source gives ``(frame, stamp)``: a uint8 image and its capture time in
seconds on the source's clock. A camera that gives no timestamp is stamped with
the grabber's receipt time minus a configured latency.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np

from .errors import TrackerError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class LatestFrameGrabber:
    """Reads a ``cv2.VideoCapture`` in a thread and keeps only the newest frame (no stale queue).

    Args:
        source: device index, file or stream URL.
        latency: s, subtracted from the receipt time (exposure to arrival; measure your camera).
    """

    def __init__(self, source: int | str, latency: float = 0.03) -> None:
        self._capture = cv2.VideoCapture(source)
        if not self._capture.isOpened():
            raise TrackerError(f"cannot open camera source {source!r}")
        self._capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.latency = latency
        self._latest: tuple[np.ndarray, float] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera {source}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ok, frame = self._capture.read()
            received = time.monotonic()
            if not ok:
                self._stop.wait(0.01)
                continue
            with self._lock:
                self._latest = (frame, received - self.latency)

    def read(self) -> tuple[np.ndarray, float] | None:
        """The newest frame and its capture time, or None if none arrived yet."""
        with self._lock:
            latest, self._latest = self._latest, None
        return latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._capture.release()


class ImageFolder:
    """Images of a folder in name order, stamped ``index / fps``."""

    def __init__(self, folder: str | Path, fps: float = 25.0) -> None:
        self.paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise TrackerError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.fps = fps
        self._index = 0

    def read(self) -> tuple[np.ndarray, float] | None:
        if self._index >= len(self.paths):
            return None
        path = self.paths[self._index]
        frame = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if frame is None:
            raise TrackerError(f"{path}: not a readable image")
        stamp = self._index / self.fps
        self._index += 1
        return frame, stamp


class VideoReplay:
    """A recorded video, frame by frame, stamped with the video's own timestamps (offline replay)."""

    def __init__(self, path: str | Path) -> None:
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise TrackerError(f"{path}: cannot open the video")

    def read(self) -> tuple[np.ndarray, float] | None:
        stamp = self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        ok, frame = self._capture.read()
        return (frame, stamp) if ok else None

    def close(self) -> None:
        self._capture.release()
