"""The ceiling camera: intrinsics (ROS camera_info YAML), pose, and pixel → floor at a height. Pure.

A pixel is undistorted with the intrinsics, turned into a ray from the camera
centre, and intersected with the horizontal plane z = h of the marker it
belongs to (robot top plate, obstacle top, floor references at 0). Not
per-marker PnP and not one floor homography: measured on synthetic views, those
give 8-35 mm and 36-39 mm of error, against sub-millimetre here.

World frame: right-handed, metres, z up towards the camera. The pose is the
world → camera transform (x_cam = R x_world + t).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from .errors import TrackerError


@dataclass(frozen=True)
class Intrinsics:
    """Camera matrix K (pixels), distortion coefficients (OpenCV order k1 k2 p1 p2 k3 …), image size."""

    camera_matrix: np.ndarray
    distortion: np.ndarray
    width: int
    height: int
    distortion_model: str = "plumb_bob"
    camera_name: str = "ceiling"

    def to_camera_info(self) -> dict[str, Any]:
        """The ROS camera_info mapping (what every robotics calibration tool reads)."""
        k = self.camera_matrix
        projection = np.hstack([k, np.zeros((3, 1))])
        return {
            "image_width": int(self.width),
            "image_height": int(self.height),
            "camera_name": self.camera_name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in k.ravel()]},
            "distortion_model": self.distortion_model,
            "distortion_coefficients": {
                "rows": 1,
                "cols": int(self.distortion.size),
                "data": [float(v) for v in self.distortion.ravel()],
            },
            "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).ravel()]},
            "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in projection.ravel()]},
        }

    @classmethod
    def from_camera_info(cls, data: Any, source: str) -> Intrinsics:
        """Read a ROS camera_info mapping; :class:`TrackerError` names the file and the field."""
        if not isinstance(data, dict):
            raise TrackerError(f"{source}: expected a ROS camera_info mapping, got {type(data).__name__}")
        try:
            width, height = int(data["image_width"]), int(data["image_height"])
            k = np.array(data["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
            d = np.array(data["distortion_coefficients"]["data"], dtype=np.float64).ravel()
        except KeyError as error:
            raise TrackerError(f"{source}: camera_info field {error.args[0]!r} is missing") from None
        except (TypeError, ValueError) as error:
            raise TrackerError(f"{source}: camera_info has a malformed matrix ({error})") from None
        model = str(data.get("distortion_model", "plumb_bob"))
        if model not in ("plumb_bob", "rational_polynomial"):
            raise TrackerError(
                f"{source}: distortion_model {model!r} is not supported (plumb_bob, rational_polynomial)"
            )
        if width <= 0 or height <= 0 or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise TrackerError(f"{source}: image size and focal lengths must be positive")
        return cls(k, d, width, height, model, str(data.get("camera_name", "ceiling")))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_camera_info(), sort_keys=False), encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> Intrinsics:
        return cls.from_camera_info(_read_yaml(path), str(path))


def _read_yaml(path: str | Path) -> Any:
    try:
        return yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as error:
        raise TrackerError(f"{path}: cannot read ({error.strerror or error})") from error
    except UnicodeDecodeError as error:
        raise TrackerError(f"{path}: not a text file (byte {error.start} is not UTF-8); expected YAML") from error
    except yaml.YAMLError as error:
        raise TrackerError(f"{path}: not valid YAML ({error})") from error


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics plus the world → camera pose (R 3×3, t 3-vector, metres)."""

    intrinsics: Intrinsics
    rotation: np.ndarray
    translation: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates (m)."""
        return -self.rotation.T @ self.translation

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N×2) to ideal pinhole pixels (N×2)."""
        points = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        k, d = self.intrinsics.camera_matrix, self.intrinsics.distortion
        return cv2.undistortImagePoints(points, k, d).reshape(-1, 2)

    def pixels_to_plane(self, pixels: np.ndarray, height: float | np.ndarray) -> np.ndarray:
        """World (x, y) in metres where the rays of ``pixels`` (N×2, distorted) meet z = ``height``."""
        ideal = self.undistort(pixels)
        rays_cam = np.linalg.solve(self.intrinsics.camera_matrix, np.vstack([ideal.T, np.ones(len(ideal))]))
        rays = self.rotation.T @ rays_cam
        centre = self.centre
        heights = np.broadcast_to(np.asarray(height, dtype=np.float64), (len(ideal),))
        if np.any(np.abs(rays[2]) < 1e-12):
            raise TrackerError("a pixel ray is parallel to the floor: check the camera pose")
        scale = (heights - centre[2]) / rays[2]
        return (centre[:2, None] + rays[:2] * scale).T

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N×3, m) to distorted pixels (N×2)."""
        rvec, _ = cv2.Rodrigues(self.rotation)
        pixels, _ = cv2.projectPoints(
            np.asarray(points, dtype=np.float64).reshape(-1, 1, 3),
            rvec,
            self.translation.astype(np.float64),
            self.intrinsics.camera_matrix,
            self.intrinsics.distortion,
        )
        return pixels.reshape(-1, 2)


def look_down_pose(x: float, y: float, height: float, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of a camera at (x, y, height) looking straight down; image x along world x rotated by ``yaw``.

    Image x points along world (cos yaw, sin yaw), image y along world −(−sin yaw, cos yaw), so the
    world's +y is up in the image, as a person looking at the floor plan expects.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    translation = -rotation @ np.array([x, y, height])
    return rotation, translation


def marker_corners(x: float, y: float, theta: float, size: float) -> np.ndarray:
    """World (x, y) of a marker's four corners in OpenCV's order (TL, TR, BR, BL of the marker image).

    The marker's x axis (its heading θ) runs from the first corner to the second, its y axis from
    the fourth to the first.
    """
    half = size / 2.0
    local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
    c, s = np.cos(theta), np.sin(theta)
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def marker_pose(corners: np.ndarray) -> tuple[float, float, float]:
    """(x, y, θ) of a marker from its four world corners (OpenCV order), using all four edges."""
    c = np.asarray(corners, dtype=np.float64)
    centre = c.mean(axis=0)
    x_axis = (c[1] - c[0]) + (c[2] - c[3])
    y_axis = (c[0] - c[3]) + (c[1] - c[2])
    heading = x_axis + np.array([y_axis[1], -y_axis[0]])  # y rotated by −90° is x
    return float(centre[0]), float(centre[1]), float(np.arctan2(heading[1], heading[0]))
