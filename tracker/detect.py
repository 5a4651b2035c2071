"""Fiducial detection with the OpenCV 5 class API (``cv2.aruco.ArucoDetector``).

Choices measured by bench/bench_tracker.py (README) on 30 px markers at
1280x960: CONTOUR corner refinement gives the lowest heading error (0.21 deg RMS;
SUBPIX 0.96, NONE 0.82, APRILTAG 0.22 at 19x the time), and one adaptive
threshold window of about a quarter of the marker's side in pixels instead of
OpenCV's three (3, 13, 23) cuts detection from 8.8 to 2.1 ms with no marker
lost. Only the ids the configuration issues are accepted.

Bits are read from the candidate unwarped at 8 pixels per cell instead of OpenCV's 4: at 4, OpenCV's
ignored cell margin (0.13 of a cell) truncates to 0 pixels, so each cell's vote takes in its
neighbours' edges and a ~24 px marker (4 px per cell) can misread a bit at some poses, for every
frame while it stands there (0 correctable bits in 4X4_50 at the default error-correction rate).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import cv2
import numpy as np

from .errors import TrackerError
from .markers import DEFAULT_DICTIONARY, get_dictionary

REFINEMENTS = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}
DEFAULT_REFINEMENT = "contour"
PIXELS_PER_CELL = 8
"""Pixels per cell of the unwarped candidate its bits are read from (OpenCV's default is 4)."""


def threshold_window(marker_pixels: float) -> int:
    """The adaptive threshold window (odd, 5-23 px) for markers ``marker_pixels`` px across."""
    window = round(marker_pixels / 4.0)
    window += 1 - window % 2
    return max(5, min(23, window))


class Detection(NamedTuple):
    """One marker in a frame: its id and its four corners in distorted pixels (TL, TR, BR, BL)."""

    marker_id: int
    corners: np.ndarray


class MarkerDetector:
    """Detects the issued markers of one dictionary in grey frames.

    Args:
        dictionary: dictionary name (``DICT_4X4_50`` by default; AprilTag 36h11 supported).
        refinement: corner refinement, one of :data:`REFINEMENTS`.
        allowed_ids: ids to accept (the ones the configuration issues); None accepts all.
        marker_pixels: the markers' expected side in pixels: one threshold window sized to it
            (see :func:`threshold_window`); None keeps OpenCV's three windows (slower, any size).
        pixels_per_cell: pixels per marker cell of the unwarped candidate its bits are read from
            (:data:`PIXELS_PER_CELL`; OpenCV's default is 4).
    """

    def __init__(
        self,
        dictionary: str = DEFAULT_DICTIONARY,
        refinement: str = DEFAULT_REFINEMENT,
        allowed_ids: Iterable[int] | None = None,
        marker_pixels: float | None = None,
        pixels_per_cell: int = PIXELS_PER_CELL,
    ) -> None:
        if refinement not in REFINEMENTS:
            raise TrackerError(f"unknown corner refinement {refinement!r}; expected one of {sorted(REFINEMENTS)}")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = REFINEMENTS[refinement]
        params.perspectiveRemovePixelPerCell = pixels_per_cell
        if marker_pixels is not None:
            window = threshold_window(marker_pixels)
            params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = window
        self.dictionary_name = dictionary
        self.refinement = refinement
        self.allowed = None if allowed_ids is None else frozenset(int(i) for i in allowed_ids)
        self._detector = cv2.aruco.ArucoDetector(get_dictionary(dictionary), params, cv2.aruco.RefineParameters())

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """Markers in ``frame`` (grey or BGR uint8)."""
        if frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        if frame.dtype != np.uint8:
            raise TrackerError(f"frames must be 8-bit images, got {frame.dtype}")
        corners, ids, _ = self._detector.detectMarkers(frame)
        if ids is None:
            return []
        out = []
        for marker_corners, marker_id in zip(corners, ids.ravel(), strict=True):
            if self.allowed is None or int(marker_id) in self.allowed:
                out.append(Detection(int(marker_id), marker_corners.reshape(4, 2).astype(np.float64)))
        return out
