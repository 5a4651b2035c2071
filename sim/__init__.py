"""Emulated Khepera III robots: firmware, world, exposures (URL handler, pty, TCP).

Importing this package registers the ``kh3sim://`` scheme with pyserial, so
``serial.serial_for_url("kh3sim://1")`` and ``khepera.Khepera3("kh3sim://1")``
open an emulated robot.
"""

import serial

from .errors import SimError
from .faults import FaultPlan
from .firmware import Khepera3Firmware
from .link import LinkEndpoint
from .world import EmulatedRobot, Obstacle, Pose, World, get_world

if "sim" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("sim")

__all__ = [
    "EmulatedRobot",
    "FaultPlan",
    "Khepera3Firmware",
    "LinkEndpoint",
    "Obstacle",
    "Pose",
    "SimError",
    "World",
    "get_world",
]
