"""Marker dictionaries and what each marker id is: a robot, an obstacle, or a floor reference."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import TrackerError

DICTIONARY_NAMES = (
    "DICT_4X4_50",
    "DICT_4X4_100",
    "DICT_4X4_250",
    "DICT_5X5_50",
    "DICT_5X5_100",
    "DICT_5X5_250",
    "DICT_6X6_50",
    "DICT_6X6_250",
    "DICT_APRILTAG_16h5",
    "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h11",
)
DEFAULT_DICTIONARY = "DICT_4X4_50"
KINDS = ("robot", "obstacle", "reference")


def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV dictionary called ``name`` (e.g. ``DICT_4X4_50``, ``DICT_APRILTAG_36h11``)."""
    if name not in DICTIONARY_NAMES:
        raise TrackerError(f"unknown marker dictionary {name!r}; expected one of {', '.join(DICTIONARY_NAMES)}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@dataclass(frozen=True)
class MarkerSpec:
    """What one marker id is.

    Attributes:
        marker_id: the id in the dictionary.
        kind: ``robot``, ``obstacle`` or ``reference``.
        size: m, side of the black square.
        height: m, height of the marker above the floor (robot top plate, obstacle top, 0 on the floor).
        name: the robot's id for a robot marker, a label otherwise.
        radius: m, an obstacle's radius (what the paper's bar codes give).
        position: m, the surveyed (x, y) of a floor reference marker.
    """

    marker_id: int
    kind: str
    size: float
    height: float
    name: str = ""
    radius: float = 0.0
    position: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise TrackerError(f"marker {self.marker_id}: kind must be one of {KINDS}, got {self.kind!r}")
        if not self.size > 0:
            raise TrackerError(f"marker {self.marker_id}: size must be > 0 m, got {self.size!r}")


def marker_image(
    dictionary: cv2.aruco.Dictionary, marker_id: int, cell_pixels: int, quiet_cells: int = 1
) -> np.ndarray:
    """The marker with a white quiet zone of ``quiet_cells`` cells, ``cell_pixels`` per cell (uint8)."""
    cells = dictionary.markerSize + 2
    inner = cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells * cell_pixels)
    pad = quiet_cells * cell_pixels
    return cv2.copyMakeBorder(inner, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
