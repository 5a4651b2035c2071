"""One frame in, floor poses out: detect → undistort → ray ∩ plane at each marker's height → tracks."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .camera import CameraModel, marker_pose
from .detect import Detection, MarkerDetector
from .markers import MarkerSpec
from .tracks import Tracker


def expected_marker_pixels(camera: CameraModel, markers: dict[int, MarkerSpec]) -> float:
    """The median side in pixels of the markers, seen straight below the camera."""
    focal = float(camera.intrinsics.camera_matrix[0, 0])
    distance = [max(1e-3, camera.centre[2] - m.height) for m in markers.values()]
    sides = sorted(focal * m.size / z for m, z in zip(markers.values(), distance, strict=True))
    return sides[len(sides) // 2]


class MarkerTracker:
    """Turns frames into tracks of the configured markers.

    Args:
        camera: the calibrated camera.
        markers: marker id → what it is (its height is what the ray is intersected with).
        detector: the detector (its dictionary must match the markers').
        tracker: the track keeper.
    """

    def __init__(
        self, camera: CameraModel, markers: dict[int, MarkerSpec], detector: MarkerDetector, tracker: Tracker
    ) -> None:
        self.camera = camera
        self.markers = markers
        self.detector = detector
        self.tracker = tracker
        self.frames = 0
        self.last_detections: list[Detection] = []
        """Every marker the detector found in the last frame processed (for drawing it on the frame)."""

    def poses(self, detections: list[Detection]) -> dict[int, list[tuple[float, float, float]]]:
        """Floor poses (x m, y m, θ rad) of the known markers among ``detections``."""
        known = [d for d in detections if d.marker_id in self.markers]
        if not known:
            return {}
        corners = np.vstack([d.corners for d in known])
        heights = np.repeat([self.markers[d.marker_id].height for d in known], 4)
        world = self.camera.pixels_to_plane(corners, heights)
        out: dict[int, list[tuple[float, float, float]]] = defaultdict(list)
        for i, detection in enumerate(known):
            out[detection.marker_id].append(marker_pose(world[4 * i : 4 * i + 4]))
        return dict(out)

    def process(self, frame: np.ndarray, stamp: float) -> dict[int, list[tuple[float, float, float]]]:
        """Detect, locate and track the markers of one frame captured at ``stamp`` (s)."""
        self.last_detections = self.detector.detect(frame)
        observations = self.poses(self.last_detections)
        self.tracker.update(observations, stamp)
        self.frames += 1
        return observations
