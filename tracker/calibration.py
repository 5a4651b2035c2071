"""Camera calibration: intrinsics from ChArUco views, the floor from surveyed reference markers.

Both refuse results that cannot be trusted, with a message saying what to do.
The floor calibration writes one self-contained file (intrinsics, camera pose,
dictionary, marker size, reference markers, residuals), which is all the
tracker needs.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from .camera import CameraModel, Intrinsics, _read_yaml, marker_corners
from .detect import MarkerDetector
from .errors import CalibrationError, TrackerError
from .markers import (
    DICTIONARY_NAMES,
    MARKER_HEIGHTS,
    MARKER_SIDES,
    MarkerSpec,
    get_dictionary,
    in_metres,
    marker_table,
)

MIN_VIEWS = 10
"""ChArUco views needed for intrinsics (OpenCV's own advice is 10-20, spread over the image)."""
MAX_RMS = 1.0
"""px: largest RMS reprojection error of an intrinsic calibration that is accepted."""
MAX_FLOOR_RESIDUAL = 0.01
"""m: largest distance between a reference marker's surveyed and measured centre that is accepted."""
MIN_REFERENCES = 4


@dataclass(frozen=True)
class Board:
    """A ChArUco board: squares (x, y), square side m, marker side m, dictionary name."""

    squares: tuple[int, int] = (7, 5)
    square: float = 0.04
    marker: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def opencv(self) -> cv2.aruco.CharucoBoard:
        if not self.marker < self.square:
            raise TrackerError(f"ChArUco marker side {self.marker} m must be smaller than the square {self.square} m")
        return cv2.aruco.CharucoBoard(self.squares, self.square, self.marker, get_dictionary(self.dictionary))


@dataclass(frozen=True)
class IntrinsicsResult:
    intrinsics: Intrinsics
    rms: float
    views: int


def calibrate_intrinsics(
    images: list[np.ndarray], board: Board, *, min_views: int = MIN_VIEWS, max_rms: float = MAX_RMS
) -> IntrinsicsResult:
    """Intrinsics from grey ChArUco images; :class:`CalibrationError` says why a result is refused."""
    if not images:
        raise CalibrationError("no images to calibrate from")
    charuco = board.opencv()
    detector = cv2.aruco.CharucoDetector(charuco)
    height, width = images[0].shape[:2]
    objects, points = [], []
    for image in images:
        if image.shape[:2] != (height, width):
            raise CalibrationError(
                f"all images must have the same size; got {image.shape[1]}x{image.shape[0]} and {width}x{height}"
            )
        corners, ids, _, _ = detector.detectBoard(image)
        if ids is None or len(ids) < 8:
            continue
        obj, img = charuco.matchImagePoints(list(corners), ids)
        objects.append(obj)
        points.append(img)
    if not objects:
        raise CalibrationError(
            f"none of the {len(images)} images shows the ChArUco board ({board.squares[0]}x{board.squares[1]} "
            f"squares, {board.dictionary}): give the printed board's --squares, --square, --marker and "
            "--board-dictionary, or take views where the whole board is sharp and lit"
        )
    if len(objects) < min_views:
        raise CalibrationError(
            f"only {len(objects)} of {len(images)} images show the ChArUco board well enough (8+ corners); need "
            f"{min_views}. Take more views: tilt the board, cover the corners and edges of the image, keep it sharp."
        )
    rms, k, d, _, _ = cv2.calibrateCamera(objects, points, (width, height), None, None)
    if rms > max_rms:
        raise CalibrationError(
            f"RMS reprojection error {rms:.2f} px is above {max_rms} px: the board may be bent or printed at the "
            "wrong scale, the images blurred, or the wrong board settings given (squares, sizes, dictionary)."
        )
    return IntrinsicsResult(Intrinsics(k, d.ravel(), width, height), float(rms), len(objects))


@dataclass(frozen=True)
class References:
    """Surveyed floor reference markers: dictionary, marker side (m), id → (x, y) centre (m)."""

    dictionary: str
    marker_size: float
    markers: dict[int, tuple[float, float]]

    @classmethod
    def load(cls, path: str | Path) -> References:
        data = _read_yaml(path)
        if not isinstance(data, dict):
            raise TrackerError(f"{path}: expected a mapping with dictionary, marker_size and markers")
        problems = [f"{path}: {key}: missing" for key in ("dictionary", "marker_size", "markers") if key not in data]
        if problems:
            raise TrackerError("; ".join(problems))
        if data["dictionary"] not in DICTIONARY_NAMES:
            raise TrackerError(
                f"{path}: dictionary: unknown {data['dictionary']!r}; expected one of {DICTIONARY_NAMES}"
            )
        size = data["marker_size"]
        if isinstance(size, bool) or not isinstance(size, (int, float)):
            raise TrackerError(f"{path}: marker_size: expected the black square's side in metres, got {size!r}")
        in_metres(float(size), f"{path}: marker_size", MARKER_SIDES)
        markers: dict[int, tuple[float, float]] = {}
        if not isinstance(data["markers"], dict) or not data["markers"]:
            raise TrackerError(f"{path}: markers: expected a mapping of id: [x, y]")
        for key, value in data["markers"].items():
            if not isinstance(key, int) or not (isinstance(value, list) and len(value) == 2):
                raise TrackerError(f"{path}: markers.{key}: expected an integer id and [x, y] in metres, got {value!r}")
            markers[key] = (float(value[0]), float(value[1]))
        return cls(str(data["dictionary"]), float(size), markers)


@dataclass(frozen=True)
class Calibration:
    """Everything the tracker needs: the camera model, the markers' dictionary and size, the references."""

    camera: CameraModel
    dictionary: str
    marker_size: float
    references: dict[int, tuple[float, float]]
    residuals: dict[int, float]

    def save(self, path: str | Path) -> None:
        data = {
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "intrinsics": self.camera.intrinsics.to_camera_info(),
            "rotation": [[float(v) for v in row] for row in self.camera.rotation],
            "translation": [float(v) for v in self.camera.translation],
            "dictionary": self.dictionary,
            "marker_size": self.marker_size,
            "reference_markers": {int(k): [float(x), float(y)] for k, (x, y) in self.references.items()},
            "residuals_mm": {int(k): round(v * 1000, 3) for k, v in self.residuals.items()},
        }
        Path(path).write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        data = _read_yaml(path)
        try:
            intrinsics = Intrinsics.from_camera_info(data["intrinsics"], f"{path}: intrinsics")
            rotation = np.array(data["rotation"], dtype=np.float64).reshape(3, 3)
            translation = np.array(data["translation"], dtype=np.float64).reshape(3)
            references = {int(k): (float(v[0]), float(v[1])) for k, v in data["reference_markers"].items()}
            residuals = {int(k): float(v) / 1000 for k, v in (data.get("residuals_mm") or {}).items()}
            return cls(
                CameraModel(intrinsics, rotation, translation),
                str(data["dictionary"]),
                float(data["marker_size"]),
                references,
                residuals,
            )
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise TrackerError(
                f"{path}: not a tracker calibration file ({error!r}); make one with 'tracker-calibrate floor'"
            ) from error

    def reference_specs(self) -> dict[int, MarkerSpec]:
        return {
            mid: MarkerSpec(mid, "reference", self.marker_size, 0.0, position=pos)
            for mid, pos in self.references.items()
        }


def calibrate_floor(
    image: np.ndarray, intrinsics: Intrinsics, references: References, *, max_residual: float = MAX_FLOOR_RESIDUAL
) -> Calibration:
    """The camera pose from one frame showing the floor reference markers (IPPE, then LM refinement)."""
    if len(references.markers) < MIN_REFERENCES:
        raise CalibrationError(
            f"the reference file lists {len(references.markers)} marker(s) ({sorted(references.markers)}), need "
            f"{MIN_REFERENCES}: survey at least {MIN_REFERENCES}, spread over the floor, and list them all"
        )
    detector = MarkerDetector(references.dictionary, allowed_ids=references.markers)
    seen = {d.marker_id: d.corners for d in detector.detect(image)}
    missing = sorted(set(references.markers) - set(seen))
    if len(seen) < MIN_REFERENCES:
        raise CalibrationError(
            f"only {len(seen)} reference marker(s) seen ({sorted(seen)}), need {MIN_REFERENCES}; not seen {missing}. "
            "Check that they are in view, lit, flat, and printed from the right dictionary."
        )
    objects = np.vstack(
        [
            np.column_stack([marker_corners(*references.markers[m], 0.0, references.marker_size), np.zeros(4)])
            for m in sorted(seen)
        ]
    )
    pixels = np.vstack([seen[m] for m in sorted(seen)])
    k, d = intrinsics.camera_matrix, intrinsics.distortion
    ok, rvec, tvec = cv2.solvePnP(objects, pixels, k, d, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("solvePnP found no camera pose from the reference markers")
    rvec, tvec = cv2.solvePnPRefineLM(objects, pixels, k, d, rvec, tvec)
    rotation, _ = cv2.Rodrigues(rvec)
    camera = CameraModel(intrinsics, rotation, tvec.ravel())
    if camera.centre[2] <= 0:
        raise CalibrationError("the camera came out below the floor: reference positions or ids are mirrored")
    residuals = {}
    for m in sorted(seen):
        measured = camera.pixels_to_plane(seen[m], 0.0).mean(axis=0)
        residuals[m] = float(np.hypot(*(measured - np.array(references.markers[m]))))
    worst = max(residuals, key=lambda m: residuals[m])
    if residuals[worst] > max_residual:
        best = min(residuals.values())
        if best > residuals[worst] / 2:
            # one wrong survey moves the fitted camera, which spreads its error over every reference
            raise CalibrationError(
                f"every reference marker is {best * 1000:.1f} to {residuals[worst] * 1000:.1f} mm from its surveyed "
                f"position (limit {max_residual * 1000:.0f} mm): the fit cannot tell which survey is wrong; "
                "re-measure them all and check their ids, lay a fifth so that the wrong one stands out, "
                "or check the intrinsics."
            )
        raise CalibrationError(
            f"reference marker {worst} is {residuals[worst] * 1000:.1f} mm from its surveyed position "
            f"(limit {max_residual * 1000:.0f} mm): re-measure it, check its id and that it lies flat, "
            "or check the intrinsics."
        )
    return Calibration(camera, references.dictionary, references.marker_size, dict(references.markers), residuals)


def _yaml_number(value: Any, where: str, expected: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrackerError(f"{where}: expected {expected}, got {value!r}")
    return float(value)


def _yaml_marker_id(entry: dict[str, Any], where: str) -> int:
    marker = entry["marker"]
    if isinstance(marker, bool) or not isinstance(marker, int) or marker < 0:
        raise TrackerError(f"{where}.marker: expected a marker id (an integer >= 0), got {marker!r}")
    return marker


def platform_markers(data: Any, source: str) -> tuple[dict[int, MarkerSpec], str, float]:
    """Marker table, dictionary and marker size (m) from a formation-bridge configuration's raw YAML
    (robots[].marker, obstacles[].marker and .radius, camera); ``source`` names the file in errors."""
    if not isinstance(data, dict):
        raise TrackerError(f"{source}: expected a formation-bridge configuration mapping")
    camera = data.get("camera") or {}
    if not isinstance(camera, dict):
        raise TrackerError(f"{source}: camera: expected a mapping, got {camera!r}")

    def number(key: str, default: float, bounds: tuple[float, float]) -> float:
        where = f"{source}: camera.{key}"
        return in_metres(_yaml_number(camera.get(key, default), where, "metres"), where, bounds)

    robots: dict[str, int] = {}
    for i, robot in enumerate(data.get("robots") or []):
        if isinstance(robot, dict) and "marker" in robot:
            robots[str(robot.get("id", i))] = _yaml_marker_id(robot, f"{source}: robots[{i}]")
    obstacles: dict[str, tuple[int, float]] = {}
    for i, obstacle in enumerate(data.get("obstacles") or []):
        if isinstance(obstacle, dict) and "marker" in obstacle:
            where = f"{source}: obstacles[{i}]"
            radius = _yaml_number(obstacle.get("radius", 0), f"{where}.radius", "the radius in metres")
            obstacles[f"obstacle {i}"] = (_yaml_marker_id(obstacle, where), radius)
    size = number("marker_size", 0.07, MARKER_SIDES)
    try:
        specs = marker_table(
            robots,
            obstacles,
            size=size,
            robot_height=number("robot_marker_height", 0.07, MARKER_HEIGHTS),
            obstacle_height=number("obstacle_marker_height", 0.10, MARKER_HEIGHTS),
        )
    except TrackerError as error:
        raise TrackerError(f"{source}: {error}") from error
    return specs, str(camera.get("dictionary", "DICT_4X4_50")), size
