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
MARKER_SIDES = (0.01, 0.5)
"""m: the sides of a marker's black square the tools accept, 1 cm to 50 cm (the largest prints on
A3); outside them a size is a unit slip, most often millimetres written for metres."""
MARKER_HEIGHTS = (0.0, 1.0)
"""m: the heights of a marker above the floor the tools accept (a robot's top plate, an obstacle's top)."""


def in_metres(value: float, what: str, bounds: tuple[float, float]) -> float:
    """``value`` (m) when it lies within ``bounds`` (inclusive); otherwise :class:`TrackerError` naming
    ``what`` (an option or a file's key) and the range, with "metres, not millimetres" (or
    centimetres) when it is in range as such."""
    low, high = bounds
    if not low <= value <= high:
        slips = ((1000, "; metres, not millimetres"), (100, "; metres, not centimetres"))
        slip = next((hint for factor, hint in slips if low <= value / factor <= high), "")
        raise TrackerError(f"{what}: expected a length from {low:g} to {high:g} m, got {value:g}{slip}")
    return value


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


PAGE_SIZES = {"A4": (0.210, 0.297), "A3": (0.297, 0.420), "letter": (0.2159, 0.2794)}
"""m: (width, height) of the paper sheets are laid out on, portrait."""
MM_PER_INCH = 25.4
PAGE_MARGIN = 0.008
"""m: border left blank on every page (most printers cannot print nearer the edge)."""
SHEET_FOOTER = 0.016
"""m: bottom strip of a marker sheet: the 100 mm scale bar and the page's label."""
BOARD_FOOTER = 0.008
"""m: bottom strip of a ChArUco page: its label."""
GAP = 0.004
"""m: between the cut boxes of neighbouring markers."""
LABEL_ROW = 0.006
"""m: the label under each cut box (kind, id, size)."""
ARROW_ROW = 0.007
"""m: the forward arrow under a robot marker, inside its cut box."""
TEXT_HEIGHT = 0.0025
"""m: height of the printed text."""
FONT = cv2.FONT_HERSHEY_SIMPLEX


def pixels_per_metre(dpi: int) -> float:
    """Pixels of a page image per metre of paper at ``dpi`` dots per inch."""
    return dpi / (MM_PER_INCH / 1000)


def _text_scale(dpi: int) -> float:
    return TEXT_HEIGHT * pixels_per_metre(dpi) / 22  # FONT_HERSHEY_SIMPLEX is 22 px tall at scale 1


def _text_width(text: str, scale: float) -> int:
    return int(cv2.getTextSize(text, FONT, scale, max(1, round(scale * 2)))[0][0])


def _put_text(page: np.ndarray, text: str, origin: tuple[int, int], scale: float) -> None:
    cv2.putText(page, text, origin, FONT, scale, 0, max(1, round(scale * 2)), cv2.LINE_AA)


@dataclass(frozen=True)
class Placement:
    """Where one marker goes on its page, in pixels of the page image.

    Attributes:
        marker_id: the id in the dictionary.
        x: px, left edge of the black square.
        y: px, top edge of the black square.
        side: px, side of the black square.
        box: px, (left, top, right, bottom) of the cut line around the marker, its quiet zone and its arrow.
        arrow: px, ((tail x, y), (tip x, y)) of the forward arrow of a robot marker: the marker's +x
            axis, the heading θ the tracker reads (see :func:`tracker.camera.marker_corners`); None
            for the other kinds.
    """

    marker_id: int
    x: int
    y: int
    side: int
    box: tuple[int, int, int, int]
    arrow: tuple[tuple[int, int], tuple[int, int]] | None


@dataclass(frozen=True)
class SheetLayout:
    """Markers laid out on pages of one paper size: ``pages[k]`` is what page k + 1 carries."""

    dictionary_name: str
    kind: str
    size: float
    """m, side of every black square."""
    dpi: int
    page: str
    """Paper size, a key of :data:`PAGE_SIZES`."""
    width: int
    """px, of every page."""
    height: int
    """px, of every page."""
    pages: tuple[tuple[Placement, ...], ...]


def _check_ids(dictionary_name: str, ids: list[int]) -> None:
    if not ids:
        raise TrackerError("no marker ids to print")
    count = int(get_dictionary(dictionary_name).bytesList.shape[0])
    seen: set[int] = set()
    for marker_id in ids:
        if not 0 <= marker_id < count:
            raise TrackerError(f"marker id {marker_id} is not in {dictionary_name} (ids 0-{count - 1})")
        if marker_id in seen:
            raise TrackerError(f"marker id {marker_id} is listed twice; every marker must be unique")
        seen.add(marker_id)


def _page_pixels(page: str, dpi: int) -> tuple[int, int]:
    if page not in PAGE_SIZES:
        raise TrackerError(f"unknown page size {page!r}; expected one of {', '.join(PAGE_SIZES)}")
    if dpi < 72:
        raise TrackerError(f"dpi must be at least 72, got {dpi}")
    per_metre = pixels_per_metre(dpi)
    return round(PAGE_SIZES[page][0] * per_metre), round(PAGE_SIZES[page][1] * per_metre)


def sheet_layout(
    dictionary_name: str,
    ids: list[int],
    size: float,
    kind: str,
    *,
    dpi: int = 300,
    page: str = "A4",
    per_id: bool = False,
) -> SheetLayout:
    """Lay markers of ``size`` m out on as many ``page`` pages as they need (one per id with ``per_id``).

    Each marker keeps a one-cell white quiet zone inside its cut line; a robot marker also gets a
    forward arrow in its cut box; every label fits its column. Raises :class:`TrackerError` for
    unknown or repeated ids, and for a marker that does not fit the page at all.
    """
    _check_ids(dictionary_name, ids)
    if not size > 0:
        raise TrackerError(f"marker size must be > 0 m, got {size!r}")
    width, height = _page_pixels(page, dpi)
    per_metre = pixels_per_metre(dpi)
    side = round(size * per_metre)
    quiet = -(-side // (get_dictionary(dictionary_name).markerSize + 2))  # one cell, rounded up
    scale = _text_scale(dpi)
    label = max(_text_width(f"{kind} id {i}  {size * 1000:.0f} mm", scale) for i in ids)
    arrow_row = round(ARROW_ROW * per_metre) if kind == "robot" else 0
    arrow_length = max(side // 2, round(0.005 * per_metre))
    arrow_width = arrow_length + _text_width(" forward", scale) if kind == "robot" else 0
    box_w = max(side + 2 * quiet, arrow_width + 2 * quiet)
    box_h = side + 2 * quiet + arrow_row
    gap, margin = round(GAP * per_metre), round(PAGE_MARGIN * per_metre)
    pitch_x, pitch_y = max(box_w, label) + gap, box_h + round(LABEL_ROW * per_metre) + gap
    usable_w, usable_h = width - 2 * margin, height - 2 * margin - round(SHEET_FOOTER * per_metre)
    columns, rows = (usable_w + gap) // pitch_x, (usable_h + gap) // pitch_y
    if columns < 1 or rows < 1:
        raise TrackerError(
            f"a marker of {size * 1000:.0f} mm needs {box_w / per_metre * 1000:.0f} x "
            f"{pitch_y / per_metre * 1000:.0f} mm with its quiet zone and label and does not fit on an "
            f"{page} page ({PAGE_SIZES[page][0] * 1000:.0f} x {PAGE_SIZES[page][1] * 1000:.0f} mm, "
            f"{PAGE_MARGIN * 1000:.0f} mm margins); use a larger --page or a smaller --size"
        )
    per_page = 1 if per_id else columns * rows
    pages = []
    for first in range(0, len(ids), per_page):
        chunk = ids[first : first + per_page]
        used = min(columns, len(chunk))
        left = margin + (usable_w - (used * pitch_x - gap)) // 2
        placements = []
        for index, marker_id in enumerate(chunk):
            row, column = divmod(index, columns)
            bx, by = left + column * pitch_x, margin + row * pitch_y
            x, y = bx + quiet, by + quiet
            arrow = None
            if kind == "robot":
                arrow_y = y + side + quiet + arrow_row // 2
                arrow = ((x, arrow_y), (x + arrow_length, arrow_y))
            placements.append(Placement(marker_id, x, y, side, (bx, by, bx + box_w, by + box_h), arrow))
        pages.append(tuple(placements))
    return SheetLayout(dictionary_name, kind, size, dpi, page, width, height, tuple(pages))


def render_sheet(layout: SheetLayout) -> list[np.ndarray]:
    """The pages of ``layout`` as uint8 images: markers, cut lines, labels, arrows, a 100 mm scale bar.

    The scale bar lets a person check the printer did not scale the page.
    """
    dictionary = get_dictionary(layout.dictionary_name)
    per_metre = pixels_per_metre(layout.dpi)
    scale = _text_scale(layout.dpi)
    thickness = max(1, round(0.0005 * per_metre))
    pages = []
    for number, placements in enumerate(layout.pages, start=1):
        page = np.full((layout.height, layout.width), 255, np.uint8)
        for p in placements:
            page[p.y : p.y + p.side, p.x : p.x + p.side] = cv2.aruco.generateImageMarker(
                dictionary, int(p.marker_id), p.side
            )
            left, top, right, bottom = p.box
            cv2.rectangle(page, (left, top), (right, bottom), 200, 1)  # cut line
            label = f"{layout.kind} id {p.marker_id}  {layout.size * 1000:.0f} mm"
            _put_text(page, label, (left, bottom + round(0.0045 * per_metre)), scale)
            if p.arrow is not None:
                tail, tip = p.arrow
                head = 0.0025 * per_metre / max(1, tip[0] - tail[0])  # a 2.5 mm arrow head
                cv2.arrowedLine(page, tail, tip, 0, thickness, cv2.LINE_AA, tipLength=head)
                _put_text(page, " forward", (tip[0], tip[1] + round(TEXT_HEIGHT * per_metre / 2)), scale)
        _draw_footer(page, layout, number, per_metre, scale)
        pages.append(page)
    return pages


def _draw_footer(page: np.ndarray, layout: SheetLayout, number: int, per_metre: float, scale: float) -> None:
    margin = round(PAGE_MARGIN * per_metre)
    bar_y = layout.height - margin - round(0.003 * per_metre)
    cv2.rectangle(page, (margin, bar_y), (margin + round(0.100 * per_metre), bar_y + round(0.003 * per_metre)), 0, -1)
    width_mm, height_mm = (v * 1000 for v in PAGE_SIZES[layout.page])
    text = (
        f"100 mm scale bar - {layout.dictionary_name} - {layout.page} {width_mm:.0f} x {height_mm:.0f} mm - "
        f"page {number}/{len(layout.pages)} - print at 100 %, no fit to page"
    )
    _put_text(page, text, (margin, bar_y - round(0.003 * per_metre)), scale)


def charuco_sheet(
    board: cv2.aruco.CharucoBoard, label: str, *, dpi: int = 300, page: str = "A4"
) -> tuple[np.ndarray, str]:
    """A ``page`` page (uint8) with ``board`` at true size, and its orientation (portrait or landscape).

    The label under the board gives ``label`` (what the board is), its size and the page format.
    Raises :class:`TrackerError` when the board does not fit the page either way, saying what fits.
    """
    width, height = _page_pixels(page, dpi)  # checks the page and the dpi
    columns, rows = board.getChessboardSize()
    square = float(board.getSquareLength())
    board_w, board_h = columns * square, rows * square
    paper_w, paper_h = PAGE_SIZES[page]
    room_w, room_h = paper_w - 2 * PAGE_MARGIN, paper_h - 2 * PAGE_MARGIN - BOARD_FOOTER
    orientations = {"portrait": (room_w, room_h), "landscape": (paper_h - 2 * PAGE_MARGIN, room_w - BOARD_FOOTER)}
    fitting = [name for name, (w, h) in orientations.items() if board_w <= w + 1e-9 and board_h <= h + 1e-9]
    if not fitting:
        largest = max(min(w / columns, h / rows) for w, h in orientations.values())
        raise TrackerError(
            f"a {columns}x{rows} ChArUco board of {square * 1000:.0f} mm squares is {board_w * 1000:.0f} x "
            f"{board_h * 1000:.0f} mm and does not fit on an {page} page with {PAGE_MARGIN * 1000:.0f} mm margins; "
            f"squares up to {int(largest * 1000)} mm fit (--square, --marker, the same in "
            "tracker-calibrate intrinsics), or use a larger --page"
        )
    orientation = "landscape" if "landscape" in fitting and (board_w > board_h or len(fitting) == 1) else "portrait"
    if orientation == "landscape":
        width, height = height, width
    per_metre = pixels_per_metre(dpi)
    image = board.generateImage((round(board_w * per_metre), round(board_h * per_metre)), marginSize=0)
    margin = round(PAGE_MARGIN * per_metre)
    sheet = np.full((height, width), 255, np.uint8)
    x = (width - image.shape[1]) // 2
    sheet[margin : margin + image.shape[0], x : x + image.shape[1]] = image
    paper = sorted((v * 1000 for v in PAGE_SIZES[page]), reverse=orientation == "landscape")
    text = (
        f"{label} - board {board_w * 1000:.0f} x {board_h * 1000:.0f} mm on {page} {orientation} "
        f"{paper[0]:.0f} x {paper[1]:.0f} mm - print at 100 %, no fit to page, glue flat"
    )
    room = width - x - margin
    scale = _text_scale(dpi) * min(1.0, room / max(1, _text_width(text, _text_scale(dpi))))
    _put_text(sheet, text, (x, margin + image.shape[0] + round(0.005 * per_metre)), scale)
    return sheet, orientation


def save_pages(pages: list[np.ndarray], pngs: list[str], pdf: str, dpi: int) -> list[str]:
    """Write each page as a PNG and all of them as one PDF, at true size (``dpi`` recorded); return the paths."""
    from PIL import Image

    if len(pngs) != len(pages):
        raise ValueError(f"{len(pages)} pages but {len(pngs)} PNG paths")
    images = [Image.fromarray(page) for page in pages]
    for image, png in zip(images, pngs, strict=True):
        image.save(png, dpi=(dpi, dpi))
    images[0].save(pdf, save_all=True, append_images=images[1:], resolution=float(dpi))
    return [*pngs, pdf]
