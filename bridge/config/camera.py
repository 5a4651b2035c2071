"""The ``camera`` section: the ceiling camera, its markers and the mock's synthetic camera."""

from __future__ import annotations

from typing import Any

from .checker import MILLIMETRES, MILLISECONDS, Bound, Checker
from .schema import CameraConfig

CAMERA_KEYS = (
    "calibration",
    "source",
    "latency",
    "rate",
    "dictionary",
    "marker_size",
    "robot_marker_height",
    "obstacle_marker_height",
    "synthetic",
)
SYNTHETIC_KEYS = ("width", "height", "mount_height", "distortion", "blur", "noise")
LATENCY = Bound(0.0, 1.0, "s", *MILLISECONDS)
SYNTHETIC_PIXELS = (64, 8192)
"""px: the smallest and largest synthetic image side (a larger one would exhaust memory)."""
DISTORTION_SIZES = (4, 5, 8)


def parse_camera(c: Checker, data: Any, obstacle_markers: dict[int, int]) -> CameraConfig:
    """The camera (lengths m, latency s, rate Hz); absent keys keep the :class:`CameraConfig` defaults."""
    from tracker.markers import DICTIONARY_NAMES, MARKER_HEIGHTS, MARKER_SIDES

    side = Bound(*MARKER_SIDES, "m", *MILLIMETRES)
    height = Bound(*MARKER_HEIGHTS, "m", *MILLIMETRES)

    m = c.section(data, "camera", CAMERA_KEYS)
    values: dict[str, Any] = {"obstacle_markers": dict(obstacle_markers)}
    for key in ("calibration", "source"):
        if key in m:
            if isinstance(m[key], bool) or not isinstance(m[key], (str, int)):
                c.fail(f"camera.{key}", "a path, URL or device index", m[key])
            values[key] = str(m[key])
    if "latency" in m:
        values["latency"] = c.bounded(m["latency"], "camera.latency", LATENCY)
    if "rate" in m:
        values["rate"] = c.number(m["rate"], "camera.rate", positive=True)
    if "dictionary" in m:
        values["dictionary"] = c.choice(m["dictionary"], "camera.dictionary", DICTIONARY_NAMES)
    if "marker_size" in m:
        values["marker_size"] = c.bounded(m["marker_size"], "camera.marker_size", side)
    for key in ("robot_marker_height", "obstacle_marker_height"):
        if key in m:
            values[key] = c.bounded(m[key], f"camera.{key}", height)
    values.update(_synthetic(c, m.get("synthetic")))
    return CameraConfig(**values)


def _synthetic(c: Checker, data: Any) -> dict[str, Any]:
    """``camera.synthetic`` as CameraConfig's ``synthetic_*`` fields (px, m, coefficients, px, grey levels)."""
    s = c.section(data, "camera.synthetic", SYNTHETIC_KEYS)
    values: dict[str, Any] = {}
    for key in ("width", "height"):
        if key in s:
            values[f"synthetic_{key}"] = c.integer(s[key], f"camera.synthetic.{key}", *SYNTHETIC_PIXELS)
    if "mount_height" in s:
        values["synthetic_mount_height"] = c.number(s["mount_height"], "camera.synthetic.mount_height", positive=True)
    for key in ("blur", "noise"):
        if key in s:
            values[f"synthetic_{key}"] = c.number(s[key], f"camera.synthetic.{key}", minimum=0.0)
    if "distortion" in s:
        distortion = s["distortion"]
        if not isinstance(distortion, list) or len(distortion) not in DISTORTION_SIZES:
            c.fail("camera.synthetic.distortion", "a list of 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 …])", distortion)
        else:
            values["synthetic_distortion"] = tuple(
                c.number(v, f"camera.synthetic.distortion[{i}]") for i, v in enumerate(distortion)
            )
    return values
