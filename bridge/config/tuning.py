"""The ``controller``, ``robot_geometry``, ``safety``, ``watch`` and ``recording`` sections: numbers with ranges.

Each range catches a unit slip. Every range is documented in docs/configuration.md (a test holds the two together).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from khepera.units import Geometry

from ..control.params import ControllerParams
from ..safety import SafetyLimits
from ..watch import WatchLimits
from .checker import CENTIMETRES_PER_SECOND, METRES, MILLISECONDS, PERCENT, Bound, Checker, join
from .schema import RecordingConfig

CONTROLLER_BOUNDS: dict[str, Bound] = {
    "v_max": Bound(0.001, 1.0, "m/s", *CENTIMETRES_PER_SECOND),
    "sigma": Bound(0.001, 10.0, "m", *METRES),
    "k1": Bound(0.01, 100.0, "1/s"),
    "mu": Bound(0.01, 100.0, "1"),
    "robot_radius": Bound(0.01, 1.0, "m", *METRES),
    "delta": Bound(0.001, 1.0, "m", *METRES),
    "xi_rate": Bound(0.0001, 1.0, "m/s", *CENTIMETRES_PER_SECOND),
    "epsilon_d": Bound(0.0001, 0.5, "m", *METRES),
    "hysteresis": Bound(0.0001, 1.0, "m", *METRES),
    "target_margin": Bound(0.0001, 1.0, "m", *METRES),
    "unreachable_margin": Bound(0.0001, 1.0, "m", *METRES),
    "tie_tolerance": Bound(0.0001, 1.0, "m", *METRES),
    "make_way": Bound(0.0001, 10.0, "m", *METRES),
    "parking_distance": Bound(0.01, 10.0, "m", *METRES),
    "exit_margin": Bound(0.0001, 1.0, "m", *METRES),
    "perception_range": Bound(0.01, 100.0, "m", *METRES),
    "reaction_time": Bound(0.001, 30.0, "s", *MILLISECONDS),
}
"""The accepted range of every numeric controller parameter (SI units)."""

GEOMETRY_BOUNDS: dict[str, Bound] = {
    "wheel_radius": Bound(0.005, 0.5, "m", *METRES),
    "axle_track": Bound(0.01, 1.0, "m", *METRES),
    "body_radius": Bound(0.01, 1.0, "m", *METRES),
}

SAFETY_BOUNDS: dict[str, Bound] = {
    "max_pose_age": Bound(None, 1.0, "s", *MILLISECONDS),
    "min_gap": Bound(None, 0.1, "m", *METRES),
    "min_battery": Bound(None, 20.0, "V"),
    "blocked_ratio": Bound(None, 1.0, "1", "a share of the set-point, not a percentage", PERCENT),
    "blocked_time": Bound(None, 60.0, "s", *MILLISECONDS),
    "battery_period": Bound(None, 3600.0, "s"),
    "speed_check_period": Bound(None, 60.0, "s", *MILLISECONDS),
    "max_link_lag": Bound(None, 1.0, "s", *MILLISECONDS),
}
"""The accepted range of every safety limit but the integer ``blocked_min_setpoint``."""
BLOCKED_MIN_SETPOINT_MAX = 100_000
"""Raw firmware speed units: the largest ``safety.blocked_min_setpoint``."""

WATCH_BOUNDS: dict[str, Bound] = {
    "stuck_time": Bound(None, 3600.0, "s", *MILLISECONDS),
    "min_progress": Bound(None, 1.0, "m", *METRES),
    "oscillation_time": Bound(None, 3600.0, "s", *MILLISECONDS),
    "hold_time": Bound(None, 3600.0, "s", *MILLISECONDS),
}
"""The accepted range of every watch limit but the integer ``oscillation_switches``."""
OSCILLATION_SWITCHES_MAX = 100_000
"""The largest ``watch.oscillation_switches``."""

RECORDING_BOUNDS: dict[str, Bound] = {
    "camera_rate": Bound(0.0, 60.0, "Hz", "images per second"),
    "scene_rate": Bound(None, 1000.0, "Hz", "arena scenes per second"),
}
"""The accepted range of every recording setting (0 Hz: no camera images in the recording)."""


def _bounded_values(c: Checker, data: dict[Any, Any], path: str, bounds: dict[str, Bound]) -> dict[str, float]:
    """The keys of ``data`` that have a bound, read within it; a wrong one is left out (and reported)."""
    values: dict[str, float] = {}
    for key, value in data.items():
        if key in bounds:
            before = c.count
            number = c.bounded(value, join(path, key), bounds[key])
            if c.count == before:
                values[key] = number
    return values


def parse_controller(c: Checker, data: Any) -> ControllerParams:
    """The controller's gains and margins; absent keys keep the :class:`ControllerParams` defaults."""
    d = c.section(data, "controller", [f.name for f in fields(ControllerParams)])
    values: dict[str, Any] = _bounded_values(c, d, "controller", CONTROLLER_BOUNDS)
    for switch in ("avoid_robots", "parking"):
        if switch in d:
            values[switch] = c.boolean(d[switch], f"controller.{switch}")
    return ControllerParams(**values)


def parse_geometry(c: Checker, data: Any) -> Geometry:
    """The robots' drive geometry (m); absent keys keep the :class:`Geometry` defaults."""
    d = c.section(data, "robot_geometry", list(GEOMETRY_BOUNDS))
    return Geometry(**_bounded_values(c, d, "robot_geometry", GEOMETRY_BOUNDS))


def parse_safety(c: Checker, data: Any) -> SafetyLimits:
    """The supervisor's limits; absent keys keep the :class:`SafetyLimits` defaults."""
    d = c.section(data, "safety", [f.name for f in fields(SafetyLimits)])
    values: dict[str, Any] = _bounded_values(c, d, "safety", SAFETY_BOUNDS)
    if "blocked_min_setpoint" in d:
        values["blocked_min_setpoint"] = c.integer(
            d["blocked_min_setpoint"], "safety.blocked_min_setpoint", 1, BLOCKED_MIN_SETPOINT_MAX
        )
    return SafetyLimits(**values)


def parse_watch(c: Checker, data: Any) -> WatchLimits:
    """When a robot is reported stuck or oscillating; absent keys keep the :class:`WatchLimits` defaults."""
    d = c.section(data, "watch", [f.name for f in fields(WatchLimits)])
    values: dict[str, Any] = _bounded_values(c, d, "watch", WATCH_BOUNDS)
    if "oscillation_switches" in d:
        values["oscillation_switches"] = c.integer(
            d["oscillation_switches"], "watch.oscillation_switches", 1, OSCILLATION_SWITCHES_MAX
        )
    return WatchLimits(**values)


def parse_recording(c: Checker, data: Any) -> RecordingConfig:
    """What the recording carries; absent keys keep the :class:`RecordingConfig` defaults."""
    d = c.section(data, "recording", [f.name for f in fields(RecordingConfig)])
    return RecordingConfig(**_bounded_values(c, d, "recording", RECORDING_BOUNDS))
