"""Errors of a calibration against known true values (a rehearsal's ``truth.yaml``). Pure but for loading.

The rehearsal (``tracker-calibrate rehearse``) renders its images from a camera it knows; these
functions say how far what ``intrinsics``, ``floor`` and ``check`` found is from that camera and
from the markers' true poses. Lengths m, angles rad, image errors px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from khepera.units import wrap_angle

from .camera import Intrinsics, _read_yaml
from .errors import TrackerError


@dataclass(frozen=True)
class MarkerTruth:
    """A marker's true floor pose: kind, x, y (m), θ (rad)."""

    kind: str
    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class Truth:
    """The true camera and markers of a rehearsal."""

    intrinsics: Intrinsics
    centre: np.ndarray
    """m, the camera centre (x, y, z) in the floor frame."""
    markers: dict[int, MarkerTruth]


def _number(data: Any, where: str) -> float:
    if isinstance(data, bool) or not isinstance(data, (int, float)) or not math.isfinite(data):
        raise TrackerError(f"{where}: expected a number, got {data!r}")
    return float(data)


def load_truth(path: str | Path) -> Truth:
    """Read a rehearsal's ``truth.yaml``; :class:`TrackerError` names the file and the key that is wrong."""
    data = _read_yaml(path)
    try:
        intr, camera, markers = data["intrinsics"], data["camera"], data["markers"]
        k = np.array(
            [
                [_number(intr["fx"], f"{path}: intrinsics.fx"), 0.0, _number(intr["cx"], f"{path}: intrinsics.cx")],
                [0.0, _number(intr["fy"], f"{path}: intrinsics.fy"), _number(intr["cy"], f"{path}: intrinsics.cy")],
                [0.0, 0.0, 1.0],
            ]
        )
        distortion = np.array([_number(v, f"{path}: intrinsics.distortion") for v in intr["distortion"]])
        intrinsics = Intrinsics(k, distortion, int(intr["width"]), int(intr["height"]))
        centre = np.array([_number(camera[axis], f"{path}: camera.{axis}") for axis in "xyz"])
        table = {
            int(marker): MarkerTruth(
                str(m["kind"]),
                _number(m["x"], f"{path}: markers.{marker}.x"),
                _number(m["y"], f"{path}: markers.{marker}.y"),
                _number(m["theta"], f"{path}: markers.{marker}.theta"),
            )
            for marker, m in markers.items()
        }
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise TrackerError(
            f"{path}: not a rehearsal truth file (expected intrinsics, camera and markers as "
            f"tracker-calibrate rehearse writes them): {error!r}"
        ) from error
    return Truth(intrinsics, centre, table)


def pixel_errors(found: Intrinsics, truth: Intrinsics, grid: int = 24) -> tuple[float, float]:
    """px, the median and the largest distance over the image between where the true camera and the
    found model put the same ray: each pixel of a ``grid`` × ``grid`` lattice is undistorted with the
    truth and projected again with the found intrinsics. This is the error the tracker inherits; the
    largest is in a corner, where no board view reached and the distortion is extrapolated."""
    u = np.linspace(0, truth.width - 1, grid)
    v = np.linspace(0, truth.height - 1, grid)
    pixels = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(pixels, truth.camera_matrix, truth.distortion).reshape(-1, 2)
    points = np.column_stack([rays, np.ones(len(rays))])
    projected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), found.camera_matrix, found.distortion)
    distances = np.linalg.norm(projected.reshape(-1, 2) - pixels.reshape(-1, 2), axis=1)
    return float(np.median(distances)), float(np.max(distances))


def intrinsics_report(found: Intrinsics, truth: Intrinsics) -> str:
    """One line: the focal length and principal point errors and the pixel errors over the image (px)."""
    d = found.camera_matrix - truth.camera_matrix
    median, largest = pixel_errors(found, truth)
    return (
        f"against truth: fx {d[0, 0]:+.1f} px, fy {d[1, 1]:+.1f} px, cx {d[0, 2]:+.1f} px, cy {d[1, 2]:+.1f} px; "
        f"pixel error over the image: median {median:.2f} px, largest {largest:.2f} px (a corner)"
    )


def marker_error(truth: MarkerTruth, x: float, y: float, theta: float) -> tuple[float, float | None]:
    """(position error m, heading error rad) of a measured pose; the heading only where it means
    something (robots and references: an obstacle's marker may be put on at any angle)."""
    position = math.hypot(x - truth.x, y - truth.y)
    heading = abs(wrap_angle(theta - truth.theta)) if truth.kind in ("robot", "reference") else None
    return position, heading
