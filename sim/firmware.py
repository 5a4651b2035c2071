"""An emulated Khepera III firmware: the ASCII command set over a motor model.

Bytes in, bytes out, with the grammar of the K-Team manual and kh3server
(docs/protocol.md §2): one upper-case letter, comma-separated
arguments with optional ``l``/``d`` width prefixes, answers in lower case ending
in ``\\r\\n``, ``$`` for anything it does not accept.

Modelled:

* speed (``D``), open-loop (``L``), trapezoidal position (``F``, profile from
  ``J``) and direct position (``P``) modes per wheel; set-points reach the wheel
  through a first-order response (time constant :data:`MOTOR_TIME_CONSTANT`) and
  saturate at 48000 units; encoders integrate the wheel's real motion; ``E``
  reports the measured speed; a blocked wheel (fault) does not turn;
* IR proximity from the distance to obstacles and other robots (sim.I.am's
  model ``3960·exp(−30·(d−0.02))``, 20° cone), ambient light constant with noise;
* ultrasound echoes (cm) within a 30° cone, 0.2-4 m, respecting the ``C,0`` mask
  and ``C,1`` echo count;
* battery voltage draining with use; the relative timestamp (ms since ``Z``);
* the Braitenberg mode ``A,0``/``A,1`` (a simple IR-driven reflex).

Not modelled (UNCONFIRMED on real robots, or not needed by a host): the exact
IR value range, ultrasound amplitude/time physics, PID gains (``H`` is
accepted and stored), LEDs (``K`` accepted), the binary ``X`` frame, wheel slip.
Malformed arguments (wrong count, non-numeric) are answered ``$``; kh3server
silently reads them as zero, the native firmware's behaviour is UNCONFIRMED.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from typing import Any, Protocol

from khepera.clock import Clock
from khepera.protocol import IR_SENSOR_NAMES
from khepera.units import FirmwareProfile, Geometry, profile_for_version

from .faults import FaultPlan


class Body(Protocol):
    """What the firmware needs of its own robot's body: its geometry and the faults injected into it."""

    geometry: Geometry

    def faults_active(self, now: float) -> FaultPlan | None: ...


class Surroundings(Protocol):
    """The world as a robot's firmware senses it (implemented by :class:`sim.world.World`).

    A protocol, not an import: the world builds firmwares, the firmware only reads the world.
    """

    clock: Clock

    @property
    def lock(self) -> AbstractContextManager[Any, Any]: ...

    @property
    def robots(self) -> Mapping[str, Body]: ...

    def sync(self) -> None: ...

    def ranges(self, robot_id: str, bearing: float, half_cone: float, mount_radius: float) -> list[float]: ...


MOTOR_TIME_CONSTANT = 0.03
"""Seconds: first-order lag from set-point to wheel speed (speed and open-loop modes)."""
OPEN_LOOP_LIMIT = 48000
"""Raw units: the fastest a wheel turns."""
ACCELERATION_SCALE = 4000.0
"""Raw speed units per second² per unit of the ``J`` acceleration argument (assumed)."""
DEFAULT_PROFILE = (15000, 10)
"""K-Team's default speed profile of trapezoidal moves: max speed, acceleration."""
MAX_LINE = 82
"""Longest command line (kh3server)."""

IR_BEARINGS = {
    "back_left": math.radians(135),
    "left_90": math.radians(90),
    "left_45": math.radians(45),
    "front_left": math.radians(15),
    "front_right": math.radians(-15),
    "right_45": math.radians(-45),
    "right_90": math.radians(-90),
    "back_right": math.radians(-135),
    "back": math.radians(180),
}
US_BEARINGS = (math.radians(90), math.radians(45), 0.0, math.radians(-45), math.radians(-90))
GROUND_REFLECTANCE = 1000
AMBIENT_LEVEL = 4000
BATTERY_CAPACITY_MAH = 1400.0


class _Wheel:
    __slots__ = ("mode", "position", "setpoint", "speed", "target")

    def __init__(self) -> None:
        self.mode = "speed"
        self.setpoint = 0.0  # raw speed units
        self.target = 0.0  # pulses
        self.speed = 0.0  # raw speed units, measured
        self.position = 0.0  # pulses


class Khepera3Firmware:
    """The firmware of one emulated robot in a :class:`~sim.world.World`.

    Args:
        world: the world the robot lives in (for sensing, faults and time).
        robot_id: the robot's id in that world.
        version: ``(version, revision)`` answered to ``B``; version < 3 uses the
            old unit scaling (0.047 mm/pulse, 144.01 units per mm/s).
        battery_voltage: initial battery voltage, volts.
        seed: seed of the sensor noise.
    """

    def __init__(
        self,
        world: Surroundings,
        robot_id: str,
        *,
        version: tuple[int, int] = (3, 0),
        battery_voltage: float = 7.9,
        seed: int = 0,
    ) -> None:
        self.world = world
        self.robot_id = robot_id
        self.version = version
        self.profile: FirmwareProfile = profile_for_version(version[0])
        self.wheels = (_Wheel(), _Wheel())
        self._pulses_per_unit_second = self.profile.m_to_pulses(self.profile.speed_to_mps(1.0))
        self._lag: dict[float, float] = {}
        self.speed_profile = DEFAULT_PROFILE
        self.config = [4, 3, 0, 0, 0xFFFF, 12, 1]
        self.pid = {0: (620, 10, 3), 1: (600, 30, 20)}
        self.leds: dict[int, int] = {}
        self.braitenberg = False
        self.battery_voltage = battery_voltage
        self.used_mah = 0.0
        self.commands_handled = 0
        self._timestamp_origin = world.clock.now()
        self._rng = random.Random(seed)
        self._handlers: dict[str, Callable[[list[int]], str | None]] = {
            "A": self._braitenberg_mode,
            "B": self._version,
            "C": self._configure,
            "D": self._set_speed,
            "E": self._read_speed,
            "F": self._move_profile,
            "G": self._ultrasound,
            "H": self._set_pid,
            "I": self._set_position,
            "J": self._set_speed_profile,
            "K": self._set_led,
            "L": self._open_loop,
            "M": self._reset_motors,
            "N": self._proximity,
            "O": self._ambient,
            "P": self._move_direct,
            "R": self._read_position,
            "V": self._battery,
            "Z": self._reset_timestamp,
        }

    # ------------------------------------------------------------------ commands

    def handle(self, line: bytes) -> bytes:
        """Execute one command line (without or with its line end); return the answer."""
        text = line.strip(b"\r\n")
        if not text:
            return b""
        with self.world.lock:
            self.world.sync()
            self.commands_handled += 1
            answer = self._dispatch(text)
        return answer.encode("ascii") + b"\r\n"

    def _dispatch(self, text: bytes) -> str:
        if len(text) > MAX_LINE:
            return "$"
        try:
            decoded = text.decode("ascii")
        except UnicodeDecodeError:
            return "$"
        letter, rest = decoded[0], decoded[1:]
        handler = self._handlers.get(letter)
        if handler is None or (rest and rest[0] != ","):
            return "$"
        args: list[int] = []
        for field in rest[1:].split(",") if rest else []:
            body = field[1:] if field[:1] in ("l", "d") else field
            digits = body[1:] if body[:1] == "-" else body
            if not digits.isdigit() or not digits.isascii() or len(field) > 12:
                return "$"
            args.append(int(body))
        answer = handler(args)
        return "$" if answer is None else answer

    @staticmethod
    def _fits(args: list[int], count: int, lo: int = -(2**31), hi: int = 2**31 - 1) -> bool:
        return len(args) == count and all(lo <= a <= hi for a in args)

    def _braitenberg_mode(self, args: list[int]) -> str | None:
        if not self._fits(args, 1, 0, 2):
            return None
        self.braitenberg = args[0] in (0, 1)
        if not self.braitenberg:
            self._set_mode("speed", 0, 0)
        return "a"

    def _version(self, args: list[int]) -> str | None:
        return None if args else f"b,{self.version[0]},{self.version[1]}"

    def _configure(self, args: list[int]) -> str | None:
        if not self._fits(args, 2, 0, 0xFFFF) or args[0] >= len(self.config):
            return None
        self.config[args[0]] = args[1]
        return "c"

    def _set_mode(self, mode: str, left: float, right: float) -> None:
        for wheel, value in zip(self.wheels, (left, right), strict=True):
            wheel.mode = mode
            if mode in ("speed", "open_loop"):
                wheel.setpoint = float(max(-OPEN_LOOP_LIMIT, min(OPEN_LOOP_LIMIT, value)))
            else:
                wheel.target = float(value)

    def _set_speed(self, args: list[int]) -> str | None:
        if not self._fits(args, 2):
            return None
        self.braitenberg = False
        self._set_mode("speed", *args)
        return "d"

    def _open_loop(self, args: list[int]) -> str | None:
        if not self._fits(args, 2):
            return None
        self.braitenberg = False
        self._set_mode("open_loop", *args)
        return "l"

    def _read_speed(self, args: list[int]) -> str | None:
        if args:
            return None
        left, right = (round(w.speed) for w in self.wheels)
        return f"e,{left},{right}"

    def _move_profile(self, args: list[int]) -> str | None:
        if not self._fits(args, 2):
            return None
        self.braitenberg = False
        self._set_mode("profile", *args)
        return "f"

    def _move_direct(self, args: list[int]) -> str | None:
        if not self._fits(args, 2):
            return None
        self.braitenberg = False
        self._set_mode("position", *args)
        return "p"

    def _set_position(self, args: list[int]) -> str | None:
        if not self._fits(args, 2):
            return None
        for wheel, value in zip(self.wheels, args, strict=True):
            shift = value - wheel.position
            wheel.position = float(value)
            wheel.target += shift
        return "i"

    def _read_position(self, args: list[int]) -> str | None:
        if args:
            return None
        left, right = (_wrap_int32(round(w.position)) for w in self.wheels)
        return f"r,{left},{right}"

    def _set_pid(self, args: list[int]) -> str | None:
        if not self._fits(args, 4, -(2**15), 2**15 - 1) or args[0] not in (0, 1):
            return None
        self.pid[args[0]] = (args[1], args[2], args[3])
        return "h"

    def _set_speed_profile(self, args: list[int]) -> str | None:
        if not self._fits(args, 2, 0) or args[0] > OPEN_LOOP_LIMIT:
            return None
        self.speed_profile = (args[0], args[1])
        return "j"

    def _set_led(self, args: list[int]) -> str | None:
        if not self._fits(args, 2, 0, 255):
            return None
        self.leds[args[0]] = args[1]
        return "k"

    def _reset_motors(self, args: list[int]) -> str | None:
        if args:
            return None
        self.braitenberg = False
        self._set_mode("speed", 0, 0)
        self.speed_profile = DEFAULT_PROFILE
        return "m"

    def _timestamp(self) -> int:
        return int((self.world.clock.now() - self._timestamp_origin) * 1000.0) % 2**32

    def _reset_timestamp(self, args: list[int]) -> str | None:
        if args:
            return None
        self._timestamp_origin = self.world.clock.now()
        return "z"

    def proximity_values(self) -> list[int]:
        """The 11 IR proximity readings as the robot would measure them now."""
        geometry = self.world.robots[self.robot_id].geometry
        values = []
        for name in IR_SENSOR_NAMES:
            if name.startswith("ground"):
                values.append(GROUND_REFLECTANCE + self._rng.randint(-20, 20))
                continue
            ranges = self.world.ranges(self.robot_id, IR_BEARINGS[name], math.radians(10), geometry.body_radius)
            noise = self._rng.randint(0, 20)
            if ranges and ranges[0] <= 0.20:
                d = max(ranges[0], 0.02)
                values.append(min(4095, int(3960 * math.exp(-30.0 * (d - 0.02))) + noise))
            else:
                values.append(noise)
        return values

    def _proximity(self, args: list[int]) -> str | None:
        if args:
            return None
        mask = self.config[4]
        values = [v if mask >> i & 1 else 0 for i, v in enumerate(self.proximity_values())]
        return "n," + ",".join(map(str, values)) + f",{self._timestamp()}"

    def _ambient(self, args: list[int]) -> str | None:
        if args:
            return None
        values = [AMBIENT_LEVEL + self._rng.randint(-30, 30) for _ in IR_SENSOR_NAMES]
        return "o," + ",".join(map(str, values)) + f",{self._timestamp()}"

    def _ultrasound(self, args: list[int]) -> str | None:
        if not self._fits(args, 1, 1, 5):
            return None
        sensor = args[0]
        fields = [0] * 16
        if self.config[0] >> (sensor - 1) & 1:
            geometry = self.world.robots[self.robot_id].geometry
            ranges = self.world.ranges(self.robot_id, US_BEARINGS[sensor - 1], math.radians(15), geometry.body_radius)
            echoes = [r for r in ranges if 0.20 <= r <= 4.0][: max(0, min(5, self.config[1]))]
            fields[0] = len(echoes)
            for i, distance in enumerate(echoes):
                fields[1 + 3 * i] = round(distance * 100)
                fields[2 + 3 * i] = max(100, int(3000 * math.exp(-distance)))
                fields[3 + 3 * i] = round(distance * 2 / 343.0 * 1e6)
        return "g," + ",".join(map(str, fields)) + f",{1800 + self._rng.randint(-50, 50)}"

    def battery_current(self) -> float:
        """Current drawn now, amperes (negative: discharging)."""
        load = sum(abs(w.speed) for w in self.wheels) / (2 * OPEN_LOOP_LIMIT)
        return -(0.25 + 0.35 * load)

    def _battery(self, args: list[int]) -> str | None:
        if not self._fits(args, 1, 0, 5):
            return None
        selector = args[0]
        remaining = max(0.0, BATTERY_CAPACITY_MAH - self.used_mah)
        if selector == 0:
            return "v," + _fixed(self.battery_voltage - 1.6 * self.used_mah / BATTERY_CAPACITY_MAH)
        if selector in (1, 2):
            return "v," + _fixed(self.battery_current())
        if selector == 3:
            return f"v,{int(remaining)}"
        if selector == 4:
            return "v," + _fixed(31.5)
        return f"v,{int(100 * remaining / BATTERY_CAPACITY_MAH)}"

    # ------------------------------------------------------------------ physics

    def step(self, dt: float, now: float) -> tuple[float, float]:
        """Advance the motors by ``dt`` s; return the wheel surface speeds in m/s."""
        robot = self.world.robots[self.robot_id]
        faults = robot.faults_active(now)
        blocked = faults.blocked if faults else ""
        if self.braitenberg:
            self._braitenberg_step()
        lag = self._lag.get(dt)
        if lag is None:
            lag = self._lag[dt] = 1.0 - math.exp(-dt / MOTOR_TIME_CONSTANT)
        pulses_per_unit_second = self._pulses_per_unit_second
        surface = []
        for side, wheel in zip(("left", "right"), self.wheels, strict=True):
            if wheel.mode in ("speed", "open_loop"):
                wheel.speed += (wheel.setpoint - wheel.speed) * lag
            else:
                self._position_step(wheel, dt, pulses_per_unit_second)
            wheel.speed = max(-OPEN_LOOP_LIMIT, min(OPEN_LOOP_LIMIT, wheel.speed))
            if blocked in (side, "both"):
                wheel.speed = 0.0
            wheel.position += wheel.speed * pulses_per_unit_second * dt
            surface.append(self.profile.speed_to_mps(wheel.speed))
        self.used_mah += -self.battery_current() * 1000.0 * dt / 3600.0
        return surface[0], surface[1]

    def _position_step(self, wheel: _Wheel, dt: float, pulses_per_unit_second: float) -> None:
        max_speed, acceleration_arg = self.speed_profile
        remaining = wheel.target - wheel.position
        if abs(remaining) < 0.5:
            wheel.position = wheel.target
            wheel.speed = 0.0
            return
        if wheel.mode == "profile":
            acceleration = max(1.0, acceleration_arg * ACCELERATION_SCALE)
            braking = math.sqrt(2.0 * acceleration * abs(remaining) / pulses_per_unit_second)
            desired = math.copysign(min(max_speed, braking), remaining)
            change = max(-acceleration * dt, min(acceleration * dt, desired - wheel.speed))
            wheel.speed += change
        else:
            wheel.speed = math.copysign(max_speed, remaining)
        if abs(wheel.speed * pulses_per_unit_second * dt) >= abs(remaining):
            wheel.speed = remaining / (pulses_per_unit_second * dt)

    def _braitenberg_step(self) -> None:
        ir = self.proximity_values()
        left_push = sum(ir[i] for i in (1, 2, 3)) / 4095.0
        right_push = sum(ir[i] for i in (4, 5, 6)) / 4095.0
        base = 10000.0
        for wheel, value in zip(
            self.wheels, (base + 8000 * (left_push - right_push), base + 8000 * (right_push - left_push)), strict=True
        ):
            wheel.mode = "speed"
            wheel.setpoint = value


def _fixed(value: float) -> str:
    """A value as the firmware's ``<integer>,<1e-4 fraction>`` pair, sign on the first field."""
    sign = "-" if value < 0 else ""
    scaled = round(abs(value) * 10000)
    return f"{sign}{scaled // 10000},{scaled % 10000}"


def _wrap_int32(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31
