"""Khepera III robots: the ASCII protocol, its units, and a driver that never hangs.

>>> from khepera import Khepera3
>>> with Khepera3("/dev/ttyUSB0") as robot:          # doctest: +SKIP
...     robot.set_velocity(0.05, 0.0)
"""

from .clock import Clock, LinkClock, RealClock, VirtualClock
from .driver import Battery, Khepera3, stop_robot
from .errors import CommandRejected, KheperaError, LinkClosed, LinkTimeout, PortInUse, ProtocolError
from .protocol import Echo, InfraRed, Ultrasound, Version, WheelPair
from .units import FIRMWARE_BEFORE_3, FIRMWARE_FROM_3, FirmwareProfile, Geometry, profile_for_version

__all__ = [
    "FIRMWARE_BEFORE_3",
    "FIRMWARE_FROM_3",
    "Battery",
    "Clock",
    "CommandRejected",
    "Echo",
    "FirmwareProfile",
    "Geometry",
    "InfraRed",
    "Khepera3",
    "KheperaError",
    "LinkClock",
    "LinkClosed",
    "LinkTimeout",
    "PortInUse",
    "ProtocolError",
    "RealClock",
    "Ultrasound",
    "Version",
    "VirtualClock",
    "WheelPair",
    "profile_for_version",
    "stop_robot",
]
