"""Units, firmware profiles and geometry of the Khepera III.

Firmware before 3.0 and from 3.0 use different encoder and speed scalings; the
``B`` answer tells which (docs/protocol.md §3):

=============  ===============  ====================  =======================
profile        mm per pulse     mm/s per speed unit   regulated max (43000)
=============  ===============  ====================  =======================
before 3.0     0.047            1 / 144.01            0.298 m/s
from 3.0       0.03068          1 / 218.72            0.196 m/s
=============  ===============  ====================  =======================

SI units everywhere (m, s, rad); raw firmware units only where a name says
``raw``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .protocol import SPEED_LIMIT_OPEN_LOOP, SPEED_LIMIT_REGULATED, WheelPair


@dataclass(frozen=True)
class FirmwareProfile:
    """Unit scalings of one firmware generation.

    Attributes:
        name: human-readable name.
        metres_per_pulse: encoder resolution, m per pulse.
        speed_units_per_mps: raw speed units per m/s of wheel surface speed.
        max_regulated: largest regulated set-point (raw units).
        max_open_loop: largest open-loop set-point (raw units).
        min_regulated: smallest speed the regulation holds (raw units).
    """

    name: str
    metres_per_pulse: float
    speed_units_per_mps: float
    max_regulated: int = SPEED_LIMIT_REGULATED
    max_open_loop: int = SPEED_LIMIT_OPEN_LOOP
    min_regulated: int = 2000

    def speed_to_mps(self, raw: float) -> float:
        """Raw speed units to wheel surface speed in m/s."""
        return raw / self.speed_units_per_mps

    def mps_to_speed(self, mps: float) -> float:
        """Wheel surface speed in m/s to raw speed units (not rounded)."""
        return mps * self.speed_units_per_mps

    def pulses_to_m(self, pulses: float) -> float:
        """Encoder pulses to metres of wheel travel."""
        return pulses * self.metres_per_pulse

    def m_to_pulses(self, metres: float) -> float:
        """Metres of wheel travel to encoder pulses (not rounded)."""
        return metres / self.metres_per_pulse

    @property
    def max_wheel_speed(self) -> float:
        """Largest regulated wheel speed in m/s."""
        return self.speed_to_mps(self.max_regulated)


FIRMWARE_BEFORE_3 = FirmwareProfile("firmware < 3.0", 0.047e-3, 144.01 * 1000.0)
FIRMWARE_FROM_3 = FirmwareProfile("firmware >= 3.0", 0.03068e-3, 218.72 * 1000.0)


def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped into (-π, π]: the one angle wrap of the project."""
    wrapped = math.atan2(math.sin(angle), math.cos(angle))
    return math.pi if wrapped == -math.pi else wrapped


def profile_for_version(version: int) -> FirmwareProfile:
    """The unit profile of a robot whose ``B`` answer says ``version``."""
    return FIRMWARE_BEFORE_3 if version < 3 else FIRMWARE_FROM_3


@dataclass(frozen=True)
class Geometry:
    """Drive geometry of one robot, metres.

    Attributes:
        wheel_radius: 21 mm (41-42 mm wheels, K-Team manual).
        axle_track: distance between the wheels; 88.5 mm is sim.I.am's figure,
            UNCONFIRMED by K-Team: measure your robots and override it.
        body_radius: radius of the circle that contains the body (~130 mm across).
    """

    wheel_radius: float = 0.021
    axle_track: float = 0.0885
    body_radius: float = 0.065

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "axle_track", "body_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"Geometry.{name} must be a positive number of metres, got {value!r}")


DEFAULT_GEOMETRY = Geometry()


def wheel_speeds(v: float, omega: float, geometry: Geometry = DEFAULT_GEOMETRY) -> tuple[float, float]:
    """(v m/s, omega rad/s) to (left, right) wheel surface speeds in m/s."""
    half = geometry.axle_track / 2.0
    return v - half * omega, v + half * omega


def body_velocity(left: float, right: float, geometry: Geometry = DEFAULT_GEOMETRY) -> tuple[float, float]:
    """(left, right) wheel surface speeds in m/s to (v m/s, omega rad/s)."""
    return (left + right) / 2.0, (right - left) / geometry.axle_track


def saturate(v: float, omega: float, wheel_max: float, geometry: Geometry = DEFAULT_GEOMETRY) -> tuple[float, float]:
    """Fit (v, omega) into wheel speeds of at most ``wheel_max`` m/s, keeping the turn.

    ``omega`` is clipped first to what the wheels allow (2 wheel_max / track), then
    ``v`` is lowered so that both wheels fit. The turn keeps its sign and as
    much of its rate as possible, so a saturated wheel never turns the robot the
    wrong way.
    """
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f"velocity must be finite, got v={v!r} m/s, omega={omega!r} rad/s")
    if wheel_max <= 0:
        raise ValueError(f"wheel_max must be > 0 m/s, got {wheel_max!r}")
    half = geometry.axle_track / 2.0
    omega_max = wheel_max / half
    omega = min(max(omega, -omega_max), omega_max)
    v_room = max(0.0, wheel_max - half * abs(omega))
    v = min(max(v, -v_room), v_room)
    return v, omega


def velocity_to_raw(
    v: float,
    omega: float,
    profile: FirmwareProfile,
    geometry: Geometry = DEFAULT_GEOMETRY,
) -> WheelPair:
    """(v m/s, omega rad/s) to raw regulated speed set-points, saturated to the profile."""
    v, omega = saturate(v, omega, profile.max_wheel_speed, geometry)
    left, right = wheel_speeds(v, omega, geometry)
    limit = profile.max_regulated

    def raw(speed: float) -> int:
        return max(-limit, min(limit, round(profile.mps_to_speed(speed))))

    return WheelPair(raw(left), raw(right))


def raw_to_velocity(
    speeds: WheelPair,
    profile: FirmwareProfile,
    geometry: Geometry = DEFAULT_GEOMETRY,
) -> tuple[float, float]:
    """Raw wheel speeds to (v m/s, omega rad/s)."""
    return body_velocity(profile.speed_to_mps(speeds.left), profile.speed_to_mps(speeds.right), geometry)
