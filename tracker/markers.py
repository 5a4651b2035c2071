"""Marker dictionaries and what each marker id is: a robot, an obstacle, or a floor reference."""

from __future__ import annotations

from collections.abc import Mapping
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
KINDS = ("robot", "obstacle", "reference", "marker")
"""What a marker id is; ``marker`` is one the configuration does not name (check --height)."""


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


def marker_table(
    robots: Mapping[str, int],
    obstacles: Mapping[str, tuple[int, float]],
    *,
    size: float,
    robot_height: float,
    obstacle_height: float,
) -> dict[int, MarkerSpec]:
    """Marker id → :class:`MarkerSpec` for the robots and obstacles of a configuration.

    Args:
        robots: robot name → the id of the marker it wears (the spec's ``name`` is the robot's).
        obstacles: obstacle name → (marker id, radius m).
        size: m, side of every marker's black square.
        robot_height: m, height of the robot markers above the floor.
        obstacle_height: m, height of the obstacle markers above the floor.

    Raises:
        TrackerError: one marker id is given to two things, or a size or height is not usable.
    """
    for label, value in (("robot_height", robot_height), ("obstacle_height", obstacle_height)):
        if not value >= 0:
            raise TrackerError(f"marker table: {label} must be >= 0 m above the floor, got {value!r}")
    entries = [(mid, "robot", name, 0.0) for name, mid in robots.items()]
    entries += [(mid, "obstacle", name, radius) for name, (mid, radius) in obstacles.items()]
    specs: dict[int, MarkerSpec] = {}
    for marker_id, kind, name, radius in entries:
        if marker_id in specs:
            first = specs[marker_id]
            raise TrackerError(
                f"marker {marker_id} is given to {first.kind} {first.name!r} and to {kind} {name!r}; "
                "every robot and obstacle needs its own marker id"
            )
        height = robot_height if kind == "robot" else obstacle_height
        specs[marker_id] = MarkerSpec(marker_id, kind, size, height, name=name, radius=radius)
    return specs


def marker_image(
    dictionary: cv2.aruco.Dictionary, marker_id: int, cell_pixels: int, quiet_cells: int = 1
) -> np.ndarray:
    """The marker with a white quiet zone of ``quiet_cells`` cells, ``cell_pixels`` per cell (uint8)."""
    cells = dictionary.markerSize + 2
    inner = cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells * cell_pixels)
    pad = quiet_cells * cell_pixels
    return cv2.copyMakeBorder(inner, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)


A4 = (0.210, 0.297)
"""m: page size of printed sheets."""
MM_PER_INCH = 25.4


def marker_sheet(dictionary_name: str, ids: list[int], size: float, label: str, dpi: int = 300) -> np.ndarray:
    """An A4 page (uint8, ``dpi``) of markers of ``size`` m (black square), each with its id and size under it.

    A 100 mm scale bar at the bottom lets a person check the printer did not scale the page.
    """
    dictionary = get_dictionary(dictionary_name)
    per_metre = dpi / (MM_PER_INCH / 1000)
    width, height = round(A4[0] * per_metre), round(A4[1] * per_metre)
    page = np.full((height, width), 255, np.uint8)
    cells = dictionary.markerSize + 2
    side = round(size * per_metre)
    cell = max(1, round(side / cells))
    pitch_x, pitch_y = side + 2 * cell + round(0.003 * per_metre), side + 2 * cell + round(0.010 * per_metre)
    margin = round(0.006 * per_metre)
    columns = max(1, (width - 2 * margin) // pitch_x)
    rows = max(1, (height - 2 * margin - round(0.02 * per_metre)) // pitch_y)
    if len(ids) > columns * rows:
        raise TrackerError(
            f"{len(ids)} markers of {size * 1000:.0f} mm do not fit on one A4 page ({columns * rows} do)"
        )
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = 0.0035 * per_metre / 30
    for index, marker_id in enumerate(ids):
        row, column = divmod(index, columns)
        x, y = margin + column * pitch_x + cell, margin + row * pitch_y + cell
        image = cv2.aruco.generateImageMarker(dictionary, int(marker_id), side)
        page[y : y + side, x : x + side] = image
        cv2.rectangle(page, (x - cell, y - cell), (x + side + cell, y + side + cell), 200, 1)  # cut line
        cv2.putText(
            page,
            f"{label} id {marker_id}  {size * 1000:.0f} mm",
            (x, y + side + cell + round(0.006 * per_metre)),
            font,
            scale,
            0,
            max(1, round(scale * 2)),
            cv2.LINE_AA,
        )
    bar_y, bar_x = height - margin - round(0.008 * per_metre), margin
    bar = round(0.100 * per_metre)
    cv2.rectangle(page, (bar_x, bar_y), (bar_x + bar, bar_y + round(0.003 * per_metre)), 0, -1)
    cv2.putText(
        page,
        f"100 mm scale bar - {dictionary_name} - print at 100 %",
        (bar_x, bar_y - round(0.003 * per_metre)),
        font,
        scale,
        0,
        max(1, round(scale * 2)),
        cv2.LINE_AA,
    )
    return page


def save_page(page: np.ndarray, path_stem: str, dpi: int) -> list[str]:
    """Write ``page`` as PNG and PDF at true size (``dpi`` recorded in both); return the paths."""
    from PIL import Image

    image = Image.fromarray(page)
    png, pdf = f"{path_stem}.png", f"{path_stem}.pdf"
    image.save(png, dpi=(dpi, dpi))
    image.save(pdf, resolution=float(dpi))
    return [png, pdf]
