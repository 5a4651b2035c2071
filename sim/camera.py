"""A synthetic ceiling camera: renders the world's markers as the real camera would see them.

Floor (a seeded low-contrast texture), obstacles and robots (discs) with their
markers at their heights and poses, through a pinhole camera with lens
distortion, then optical blur, sensor noise and exposure; each frame carries
the simulation time as its capture stamp. Markers are rendered supersampled
(4×) so their edges are anti-aliased like a real sensor's.

Simplified for speed (the tracker's input stays realistic): no motion blur,
no rolling shutter, no vignetting, flat uniform light, bodies drawn as flat
discs at their top height (their sides are not drawn).

Only what moves is rendered per frame: the still scene (floor, obstacles, reference markers)
is developed once per noise image of the bank (lens distortion, blur, noise, exposure) and each
frame copies one of those and re-develops only the regions around the robots (and duplicated
markers), with the same operations on the same pixels: the same frame (``render(whole=True)``
develops the whole frame, for comparison).

:class:`SyntheticCamera` is a :class:`tracker.sources.FrameSource`: ``read()`` brings the world
up to its clock's now and renders it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tracker.camera import CameraModel, Intrinsics, marker_corners
from tracker.markers import MarkerSpec, get_dictionary, marker_image
from tracker.sources import ClosesOnExit, Frame

from .world import Obstacle, World

SUPERSAMPLE = 4
CELL_PIXELS = 16
NOISE_BANK = 8
"""Sensor-noise images generated once (seeded) and drawn one per frame: drawing 1.2 M normal
samples per frame cost 18 ms of a 41 ms render."""
REGION_MARGIN = 4
"""Pixels around a moving item's projected outline re-developed with it (anti-aliased edges,
bilinear interpolation and the lens's local scale)."""


@dataclass(frozen=True)
class CameraFault:
    """A camera fault between ``start`` and ``stop`` (s): ``drop`` (no frames), ``occlude`` (one
    marker hidden), ``duplicate`` (a second copy of a marker at (x, y))."""

    kind: str
    start: float
    stop: float
    marker: int | None = None
    x: float = 0.0
    y: float = 0.0

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop


@dataclass
class Exposure:
    """Image formation: optical blur σ (px), noise σ (grey levels), gain and offset."""

    blur: float = 0.6
    noise: float = 2.0
    gain: float = 1.0
    offset: float = 0.0


def distortion_maps(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of the distorted image, where it comes from in the ideal pinhole image."""
    w, h = intrinsics.width, intrinsics.height
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), axis=-1)
    ideal = cv2.undistortImagePoints(grid.reshape(-1, 1, 2), intrinsics.camera_matrix, intrinsics.distortion)
    ideal = ideal.reshape(h, w, 2).astype(np.float32)
    return ideal[..., 0].copy(), ideal[..., 1].copy()


def render_target(
    target: np.ndarray,
    size: tuple[float, float],
    rotation: np.ndarray,
    translation: np.ndarray,
    intrinsics: Intrinsics,
    *,
    background: float = 128.0,
    noise: float = 1.0,
    seed: int = 0,
) -> np.ndarray:
    """A distorted grey view of a flat printed ``target`` (e.g. a ChArUco board) of ``size`` m.

    The target's top-left corner is its origin, x to the right, y down the page, in the plane
    z = 0 of its own frame; (rotation, translation) take that frame into the camera's.
    """
    h_px, w_px = target.shape[:2]
    to_metres = np.array([[size[0] / w_px, 0, size[0] / w_px / 2], [0, size[1] / h_px, size[1] / h_px / 2], [0, 0, 1]])
    homography = intrinsics.camera_matrix @ np.column_stack([rotation[:, 0], rotation[:, 1], translation]) @ to_metres
    ideal = cv2.warpPerspective(
        target.astype(np.float32),
        homography,
        (intrinsics.width, intrinsics.height),
        flags=cv2.INTER_AREA,
        borderValue=background,
    )
    map_x, map_y = distortion_maps(intrinsics)
    frame = cv2.remap(ideal, map_x, map_y, cv2.INTER_LINEAR, borderValue=background)
    frame = cv2.GaussianBlur(frame, (0, 0), 0.6) + np.random.default_rng(seed).normal(0, noise, frame.shape)
    return np.clip(frame, 0, 255).astype(np.uint8)


class SyntheticCamera(ClosesOnExit):
    """Renders frames of a :class:`sim.World` for a camera model and a marker table (a frame source).

    Args:
        world: the world to look at.
        camera: intrinsics and pose of the camera.
        markers: marker id → spec; a robot marker's ``name`` is the robot id in the world, an
            obstacle marker's ``name`` is the ``name`` of one of ``world.obstacles``.
        dictionary: the markers' dictionary name.
        exposure: blur, noise, exposure.
        seed: seed of the floor texture and the noise.
    """

    def __init__(
        self,
        world: World,
        camera: CameraModel,
        markers: dict[int, MarkerSpec],
        dictionary: str,
        exposure: Exposure | None = None,
        seed: int = 0,
        floor_extent: tuple[float, float, float, float] = (-0.5, 3.7, -0.5, 2.5),
        faults: tuple[CameraFault, ...] = (),
    ) -> None:
        self.world = world
        self.closed = False
        self.faults = faults
        self.camera = camera
        self.markers = markers
        self.exposure = exposure or Exposure()
        self._rng = np.random.default_rng(seed)
        intr = camera.intrinsics
        self.size = (intr.width, intr.height)
        dictionary_obj = get_dictionary(dictionary)
        self._marker_images = {
            mid: marker_image(dictionary_obj, mid, CELL_PIXELS).astype(np.float32) for mid in markers
        }
        self._ones = {mid: np.ones_like(image) for mid, image in self._marker_images.items()}
        self._cells = dictionary_obj.markerSize + 2
        self._floor = self._render_floor(floor_extent)
        self._map_x, self._map_y = self._distortion_maps()
        shape = (intr.height, intr.width)
        self._noise = (
            [self._rng.normal(0.0, self.exposure.noise, shape).astype(np.float32) for _ in range(NOISE_BANK)]
            if self.exposure.noise > 0
            else []
        )
        self._rvec = cv2.Rodrigues(np.asarray(camera.rotation, dtype=np.float64))[0]
        self._tvec = np.asarray(camera.translation, dtype=np.float64).reshape(3, 1)
        self._still_key: tuple[object, ...] | None = None
        self._still = self._floor  # floor and obstacles, ideal image
        self._ideal = self._floor.copy()  # the still scene plus this frame's moving items
        self._dirty: list[tuple[int, int, int, int]] = []  # ideal-image rectangles drawn over the still scene
        self._developed: dict[int | None, np.ndarray] = {}  # noise index → developed frame of the still scene

    def _ideal_homography(self, height: float) -> np.ndarray:
        """World (x, y) on plane z = height → ideal (undistorted) pixel."""
        k = self.camera.intrinsics.camera_matrix
        r, t = self.camera.rotation, self.camera.translation
        return k @ np.column_stack([r[:, 0], r[:, 1], r[:, 2] * height + t])

    def _render_floor(self, extent: tuple[float, float, float, float]) -> np.ndarray:
        x0, x1, y0, y1 = extent
        resolution = 0.004  # m per texture pixel
        w, h = int((x1 - x0) / resolution), int((y1 - y0) / resolution)
        noise = self._rng.normal(0.0, 1.0, (h, w)).astype(np.float32)
        smooth: np.ndarray = cv2.GaussianBlur(noise, (0, 0), 6.0)
        texture = 150.0 + 25.0 * smooth / max(1e-6, float(smooth.std()))
        # texture pixel centre (u, v) → world (x0 + (u + ½)·res, y1 − (v + ½)·res)
        to_world = np.array([[resolution, 0, x0 + resolution / 2], [0, -resolution, y1 - resolution / 2], [0, 0, 1]])
        homography = self._ideal_homography(0.0) @ to_world
        return cv2.warpPerspective(texture, homography, self.size, flags=cv2.INTER_LINEAR, borderValue=90.0)

    def _distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        return distortion_maps(self.camera.intrinsics)

    def _disc(
        self, image: np.ndarray, x: float, y: float, radius: float, height: float, value: float
    ) -> tuple[int, int, int, int]:
        """Draw a flat disc; return the ideal-image rectangle it may touch (x0, y0, x1, y1)."""
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        points = np.column_stack([x + radius * np.cos(angles), y + radius * np.sin(angles), np.ones(48)])
        pixels = (self._ideal_homography(height) @ points.T).T
        pixels = pixels[:, :2] / pixels[:, 2:3]
        cv2.fillPoly(image, [np.round(pixels * 16).astype(np.int32)], value, lineType=cv2.LINE_AA, shift=4)
        return _bounds(pixels, self.size)

    def _marker(
        self, image: np.ndarray, spec: MarkerSpec, x: float, y: float, theta: float
    ) -> tuple[int, int, int, int]:
        """Draw a marker with its quiet zone; return the ideal-image rectangle it may touch (x0, y0, x1, y1)."""
        source = self._marker_images[spec.marker_id]
        outer = spec.size * (self._cells + 2) / self._cells  # with the quiet zone
        world = marker_corners(x, y, theta, outer)
        pixels = (self._ideal_homography(spec.height) @ np.column_stack([world, np.ones(4)]).T).T
        pixels = pixels[:, :2] / pixels[:, 2:3]
        x_min, y_min, x_max, y_max = _bounds(pixels, self.size)
        if x_max <= x_min or y_max <= y_min:
            return x_min, y_min, x_min, y_min
        # pixel centres sit at integer coordinates: an image of n pixels spans [-0.5, n - 0.5]
        side = source.shape[0]
        edge = side - 0.5
        src = np.array([[-0.5, -0.5], [edge, -0.5], [edge, edge], [-0.5, edge]], dtype=np.float32)
        dst = ((pixels - [x_min, y_min] + 0.5) * SUPERSAMPLE - 0.5).astype(np.float32)
        homography = cv2.getPerspectiveTransform(src, dst)
        roi_size = ((x_max - x_min) * SUPERSAMPLE, (y_max - y_min) * SUPERSAMPLE)
        patch = cv2.warpPerspective(source, homography, roi_size, flags=cv2.INTER_LINEAR)
        mask = cv2.warpPerspective(self._ones[spec.marker_id], homography, roi_size, flags=cv2.INTER_LINEAR)
        patch = cv2.resize(patch, (x_max - x_min, y_max - y_min), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask, (x_max - x_min, y_max - y_min), interpolation=cv2.INTER_AREA)
        roi = image[y_min:y_max, x_min:x_max]
        roi[:] = roi * (1.0 - mask) + patch * mask
        return x_min, y_min, x_max, y_max

    def read(self) -> Frame | None:
        """The world as it is now (integrated up to its clock first), stamped on the world's clock (s);
        None while a ``drop`` fault is active or once the camera is closed."""
        if self.closed:
            return None
        self.world.sync()
        rendered = self.render()
        return None if rendered is None else Frame(*rendered)

    def close(self) -> None:
        """Stop giving frames (there is nothing else to release)."""
        self.closed = True

    def render(self, *, whole: bool = False) -> tuple[np.ndarray, float] | None:
        """A grey uint8 frame of the world as last integrated and its capture time (world clock, s);
        None if dropped. ``whole`` develops every pixel instead of the regions that move."""
        world = self.world
        stamp = world.clock.now()
        active = [f for f in self.faults if f.active(stamp)]
        if any(f.kind == "drop" for f in active):
            return None
        self._prepare_still()
        image = self._ideal
        for x0, y0, x1, y1 in self._dirty:
            image[y0:y1, x0:x1] = self._still[y0:y1, x0:x1]
        dirty: list[tuple[int, int, int, int]] = []
        moving: list[tuple[float, float, float, float]] = []  # world circles (x, y, radius, height) that move
        hidden = {f.marker for f in active if f.kind == "occlude"}
        obstacles = {o.name: o for o in world.obstacles}
        for spec in self.markers.values():  # the obstacles that move or get hidden: not in the still scene
            o = obstacles.get(spec.name) if spec.kind == "obstacle" else None
            if o is not None and self._drawn_each_frame(spec, o):
                dirty.append(self._disc(image, o.x, o.y, o.radius, spec.height, 60.0))
                if spec.marker_id not in hidden:
                    dirty.append(self._marker(image, spec, o.x, o.y, 0.0))
                moving.append((o.x, o.y, max(o.radius, self._marker_reach(spec)), spec.height))
        for spec in self.markers.values():
            robot = world.robots.get(spec.name) if spec.kind == "robot" else None
            if robot is not None and spec.marker_id not in hidden:
                pose, radius = robot.pose, robot.geometry.body_radius
                dirty.append(self._disc(image, pose.x, pose.y, radius, spec.height, 110.0))
                dirty.append(self._marker(image, spec, pose.x, pose.y, pose.theta))
                moving.append((pose.x, pose.y, max(radius, self._marker_reach(spec)), spec.height))
        for fault in active:
            if fault.kind == "duplicate" and fault.marker in self.markers:
                spec = self.markers[fault.marker]
                dirty.append(self._marker(image, spec, fault.x, fault.y, 0.0))
                moving.append((fault.x, fault.y, self._marker_reach(spec), spec.height))
        dirty += self._references(image)  # drawn last, over everything, as a still frame has them
        self._dirty = dirty
        index = int(self._rng.integers(len(self._noise))) if self._noise else None
        if whole:
            return self._develop(image, index), stamp
        frame = self._developed_still(index).copy()
        for x0, y0, x1, y1 in self._regions(moving):
            frame[y0:y1, x0:x1] = self._develop(image, index, (x0, y0, x1, y1))
        return frame, stamp

    def _drawn_each_frame(self, spec: MarkerSpec, obstacle: Obstacle) -> bool:
        """Whether an obstacle is drawn every frame rather than in the still scene: it moves, or a fault
        hides its marker at some time."""
        return obstacle.motion is not None or any(
            f.kind == "occlude" and f.marker == spec.marker_id for f in self.faults
        )

    def _prepare_still(self) -> None:
        """(Re)build the still scene when the still obstacles or the exposure changed."""
        obstacles = {o.name: o for o in self.world.obstacles}
        still_ones = [
            (spec, obstacles[spec.name])
            for spec in self.markers.values()
            if spec.kind == "obstacle"
            and spec.name in obstacles
            and not self._drawn_each_frame(spec, obstacles[spec.name])
        ]
        e = self.exposure
        key = (tuple((o.name, o.x, o.y, o.radius) for _, o in still_ones), e.blur, e.gain, e.offset)
        if key == self._still_key:
            return
        still = self._floor.copy()
        for spec, o in still_ones:
            self._disc(still, o.x, o.y, o.radius, spec.height, 60.0)
            self._marker(still, spec, o.x, o.y, 0.0)
        self._still, self._ideal, self._dirty = still, still.copy(), []
        self._developed = {}
        self._still_key = key

    def _references(self, image: np.ndarray) -> list[tuple[int, int, int, int]]:
        return [
            self._marker(image, spec, spec.position[0], spec.position[1], 0.0)
            for spec in self.markers.values()
            if spec.kind == "reference" and spec.position is not None
        ]

    def _developed_still(self, index: int | None) -> np.ndarray:
        """The developed frame of the still scene (with the reference markers) for noise image ``index``."""
        frame = self._developed.get(index)
        if frame is None:
            still = self._still.copy()
            self._references(still)
            frame = self._developed[index] = self._develop(still, index)
        return frame

    def _marker_reach(self, spec: MarkerSpec) -> float:
        """m from a marker's centre to its quiet zone's corners."""
        return spec.size * (self._cells + 2) / self._cells / np.sqrt(2.0)

    def _regions(self, moving: list[tuple[float, float, float, float]]) -> list[tuple[int, int, int, int]]:
        """Frame rectangles (x0, y0, x1, y1) that change with the moving circles (their distorted outlines,
        plus :data:`REGION_MARGIN` and the blur's reach)."""
        if not moving:
            return []
        angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.column_stack([np.cos(angles), np.sin(angles)]) * 1.05  # outside the inscribed 16-gon
        points = np.concatenate(
            [np.column_stack([ring * radius + (x, y), np.full(16, height)]) for x, y, radius, height in moving]
        )
        k, d = self.camera.intrinsics.camera_matrix, self.camera.intrinsics.distortion
        pixels = cv2.projectPoints(points.reshape(-1, 1, 3), self._rvec, self._tvec, k, d)[0]
        margin = REGION_MARGIN + self._blur_reach()
        w, h = self.size
        regions = []
        for outline in pixels.reshape(len(moving), 16, 2):
            x0, y0 = np.floor(outline.min(axis=0)).astype(int) - margin
            x1, y1 = np.ceil(outline.max(axis=0)).astype(int) + margin + 1
            x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), w), min(int(y1), h)
            if x1 > x0 and y1 > y0:
                regions.append((x0, y0, x1, y1))
        return regions

    def _blur_reach(self) -> int:
        """Pixels a blurred pixel depends on each side (the half-width of OpenCV's Gaussian kernel)."""
        blur = self.exposure.blur
        return 0 if blur <= 0 else round(blur * 4 * 2 + 1) // 2 + 1

    def _develop(
        self, ideal: np.ndarray, index: int | None, region: tuple[int, int, int, int] | None = None
    ) -> np.ndarray:
        """Lens distortion, optical blur, sensor noise ``index`` and exposure of the ideal image: the whole
        frame, or only its ``region`` (x0, y0, x1, y1), computed from a border of the blur's reach around it."""
        w, h = self.size
        x0, y0, x1, y1 = region or (0, 0, w, h)
        reach = self._blur_reach() if region else 0
        ox0, oy0, ox1, oy1 = max(x0 - reach, 0), max(y0 - reach, 0), min(x1 + reach, w), min(y1 + reach, h)
        map_x, map_y = self._map_x[oy0:oy1, ox0:ox1], self._map_y[oy0:oy1, ox0:ox1]
        frame: np.ndarray = cv2.remap(ideal, map_x, map_y, cv2.INTER_LINEAR, borderValue=0.0)
        e = self.exposure
        if e.blur > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), e.blur)
        frame = frame[y0 - oy0 : y1 - oy0, x0 - ox0 : x1 - ox0]
        if index is not None:
            frame = frame + self._noise[index][y0:y1, x0:x1]
        if e.gain != 1.0 or e.offset != 0.0:
            frame = frame * e.gain + e.offset
        return np.clip(frame, 0, 255).astype(np.uint8)


def _bounds(pixels: np.ndarray, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """The image rectangle (x0, y0, x1, y1) around ``pixels`` (N×2) with 2 pixels to spare, clipped to ``size``."""
    x_min, y_min = np.floor(pixels.min(axis=0)).astype(int) - 2
    x_max, y_max = np.ceil(pixels.max(axis=0)).astype(int) + 2
    w, h = size
    return max(int(x_min), 0), max(int(y_min), 0), min(int(x_max), w), min(int(y_max), h)
