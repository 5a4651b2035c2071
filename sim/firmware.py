"""An emulated Khepera III firmware: the ASCII command set over a motor model.

Bytes in, bytes out, with the grammar of the K-Team manual and kh3server
(docs/protocol.md §2): one upper-case letter, comma-separated arguments, answers in lower
case ending in ``\\r\\n``, ``$`` for anything it does not accept. How a line's bytes are
read is the robot's *rule set* (:mod:`sim.rules`): ``strict`` (the default) refuses every
form whose meaning differs between the known servers; ``kh3server`` reads them the way
K-Team's kh3server does (docs/protocol.md §5.1).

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
* the Braitenberg mode ``A,0``/``A,1`` (a simple IR-driven reflex that updates the wheel
  set-points every 20 ms, like kh3server's loop), left only by ``A,2``; under ``kh3server``
  a second ``A,0`` nests (each ``A,2`` leaves one level, as its recursive loop does) and a
  motion command inside the mode is overwritten at the next update; ``strict`` answers
  ``$`` to both, since what they do differs between servers;
* kh3server's binary ``X`` frame (67 bytes, ``kh3server`` rule set only).

Not modelled (UNCONFIRMED on real robots, or not needed by a host): the exact
IR value range, ultrasound amplitude/time physics, PID gains (``H`` is
accepted and stored), LEDs (``K`` accepted), kh3server's own Braitenberg weights and its
20 ms command latency inside the mode, wheel slip.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager
from typing import Any, Protocol

from khepera.clock import Clock
from khepera.protocol import IR_SENSOR_NAMES
from khepera.units import FirmwareProfile, Geometry, profile_for_version

from .errors import SimError
from .faults import FaultPlan
from .rules import RULE_SETS, Command, Kh3serverParser, parse_strict, wrap


class Body(Protocol):
    """What the firmware needs of its own robot's body: its geometry and the faults injected into it."""

    geometry: Geometry
    faults: FaultPlan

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
DEFAULT_PID = {0: (620, 10, 3), 1: (600, 30, 20)}
"""K-Team's default PID gains (Kp, Ki, Kd) of the speed (0) and position (1) loops (kh3server's ``initMot``)."""
BRAITENBERG_PERIOD = 0.02
"""Seconds between two set-point updates of the Braitenberg mode (kh3server's loop sleeps 20 ms)."""
SETTLED = 1e-6
"""Raw speed units: a wheel this close to its set-point is settled (see :meth:`Khepera3Firmware.settled`)."""
MOTION_COMMANDS = frozenset("DFLMP")
"""Commands that set the motors: ``strict`` refuses them during the Braitenberg mode."""
REJECTED = b"$\r\n"
X_FRAME = struct.Struct("<c11H11H4iI2s")
"""kh3server's ``X`` frame: ``x``, 11 IR proximity and 11 ambient values (uint16 LE), left and
right speed and position (int32 LE), the timestamp (uint32 LE), then ``\\n\\r``: 67 bytes."""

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
_SIDES = ("left", "right")
"""The wheels in the order of :attr:`Khepera3Firmware.wheels`, as a ``blocked`` fault names them."""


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
        rules: the parser rule set, ``"strict"`` or ``"kh3server"`` (:mod:`sim.rules`).
    """

    def __init__(
        self,
        world: Surroundings,
        robot_id: str,
        *,
        version: tuple[int, int] = (3, 0),
        battery_voltage: float = 7.9,
        seed: int = 0,
        rules: str = "strict",
    ) -> None:
        if rules not in RULE_SETS:
            raise SimError(f"robot {robot_id!r}: parser must be one of {', '.join(RULE_SETS)}, got {rules!r}")
        self.world = world
        self.robot_id = robot_id
        self.version = version
        self.rules = rules
        self._kh3server = Kh3serverParser() if rules == "kh3server" else None
        self.profile: FirmwareProfile = profile_for_version(version[0])
        self.wheels = (_Wheel(), _Wheel())
        self._pulses_per_unit_second = self.profile.m_to_pulses(self.profile.speed_to_mps(1.0))
        self._lag_dt = 0.0
        self._lag = 0.0
        self.speed_profile = DEFAULT_PROFILE
        self.config = [4, 3, 0, 0, 0xFFFF, 12, 1]
        self.pid = dict(DEFAULT_PID)
        self.leds: dict[int, int] = {}
        self.braitenberg_depth = 0
        """Nesting of the Braitenberg mode: 0 off; kh3server enters it again on every ``A,0``."""
        self._braitenberg_due = 0.0
        self.battery_voltage = battery_voltage
        self.used_mah = 0.0
        self.commands_handled = 0
        self._timestamp_origin = world.clock.now()
        self._rng = random.Random(seed)
        self._handlers: dict[str, Callable[[Command], str | bytes | None]] = {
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
            "X": self._binary_frame,
            "Z": self._reset_timestamp,
        }

    @property
    def braitenberg(self) -> bool:
        """True while the Braitenberg mode drives the wheels."""
        return self.braitenberg_depth > 0

    # ------------------------------------------------------------------ commands

    def handle(self, line: bytes) -> bytes:
        """Execute one command line (with or without one line end); return the whole answer, line end included.

        An empty line gets no answer (``b""``).
        """
        if line.endswith(b"\n"):
            line = line[:-1]
        if line.endswith(b"\r"):
            line = line[:-1]
        if not line:
            return b""
        with self.world.lock:
            self.world.sync()
            self.commands_handled += 1
            return self._dispatch(line)

    def _dispatch(self, line: bytes) -> bytes:
        command = parse_strict(line) if self._kh3server is None else self._kh3server.parse(line)
        if command is None:
            return REJECTED
        handler = self._handlers.get(command.letter)
        if handler is None or (self._kh3server is None and self.braitenberg and command.letter in MOTION_COMMANDS):
            return REJECTED
        answer = handler(command)
        if answer is None:
            return REJECTED
        return answer if isinstance(answer, bytes) else answer.encode("ascii") + b"\r\n"

    def _braitenberg_mode(self, command: Command) -> str | None:
        if command.argc != 1:
            return None
        mode = command.args[0]
        if mode == 2:
            if self.braitenberg_depth:
                self.braitenberg_depth -= 1
                if not self.braitenberg_depth:
                    self._set_mode("speed", 0, 0)  # kh3server stops the motors when it leaves the loop
            return "a"
        if mode not in (0, 1) or (self._kh3server is None and self.braitenberg):
            return None
        self.braitenberg_depth += 1
        self._braitenberg_due = self.world.clock.now()
        return "a"

    def _version(self, command: Command) -> str:
        return f"b,{self.version[0]},{self.version[1]}"

    def _configure(self, command: Command) -> str:
        index, value = wrap(command.args[0], 16, signed=True), wrap(command.args[1], 16, signed=False)
        if 0 <= index < len(self.config):
            self.config[index] = value
        return "c"

    def _set_mode(self, mode: str, left: float, right: float) -> None:
        for wheel, value in zip(self.wheels, (left, right), strict=True):
            wheel.mode = mode
            if mode in ("speed", "open_loop"):
                wheel.setpoint = float(max(-OPEN_LOOP_LIMIT, min(OPEN_LOOP_LIMIT, value)))
            else:
                wheel.target = float(value)

    def _set_speed(self, command: Command) -> str:
        self._set_mode("speed", *command.args[:2])
        return "d"

    def _open_loop(self, command: Command) -> str:
        self._set_mode("open_loop", *command.args[:2])
        return "l"

    def _read_speed(self, command: Command) -> str:
        left, right = (round(w.speed) for w in self.wheels)
        return f"e,{left},{right}"

    def _move_profile(self, command: Command) -> str:
        self._set_mode("profile", *command.args[:2])
        return "f"

    def _move_direct(self, command: Command) -> str:
        self._set_mode("position", *command.args[:2])
        return "p"

    def _set_position(self, command: Command) -> str:
        for wheel, value in zip(self.wheels, command.args[:2], strict=True):
            shift = value - wheel.position
            wheel.position = float(value)
            wheel.target += shift
        return "i"

    def _read_position(self, command: Command) -> str:
        left, right = (_wrap_int32(round(w.position)) for w in self.wheels)
        return f"r,{left},{right}"

    def _set_pid(self, command: Command) -> str:
        kind, kp, ki, kd = (wrap(value, 16, signed=True) for value in command.args[:4])
        self.pid[1 if kind else 0] = (kp, ki, kd)
        return "h"

    def _set_speed_profile(self, command: Command) -> str:
        max_speed, acceleration = command.args[:2]
        self.speed_profile = (max(0, min(OPEN_LOOP_LIMIT, max_speed)), max(0, acceleration))
        return "j"

    def _set_led(self, command: Command) -> str:
        self.leds[wrap(command.args[0], 8, signed=False)] = wrap(command.args[1], 8, signed=False)
        return "k"

    def _reset_motors(self, command: Command) -> str:
        self._set_mode("speed", 0, 0)
        self.speed_profile = DEFAULT_PROFILE
        self.pid = dict(DEFAULT_PID)
        return "m"

    def _timestamp(self) -> int:
        return int((self.world.clock.now() - self._timestamp_origin) * 1000.0) % 2**32

    def _reset_timestamp(self, command: Command) -> str:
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

    def _masked_proximity(self) -> list[int]:
        mask = self.config[4]
        return [v if mask >> i & 1 else 0 for i, v in enumerate(self.proximity_values())]

    def _ambient_values(self) -> list[int]:
        return [AMBIENT_LEVEL + self._rng.randint(-30, 30) for _ in IR_SENSOR_NAMES]

    def _proximity(self, command: Command) -> str:
        return "n," + ",".join(map(str, self._masked_proximity())) + f",{self._timestamp()}"

    def _ambient(self, command: Command) -> str:
        return "o," + ",".join(map(str, self._ambient_values())) + f",{self._timestamp()}"

    def _binary_frame(self, command: Command) -> bytes | None:
        if self._kh3server is None:
            return None  # kh3server's alone: the native firmware's X is UNCONFIRMED
        speeds = [_wrap_int32(round(w.speed)) for w in self.wheels]
        positions = [_wrap_int32(round(w.position)) for w in self.wheels]
        proximity, ambient = self._masked_proximity(), self._ambient_values()
        return X_FRAME.pack(b"x", *proximity, *ambient, *speeds, *positions, self._timestamp(), b"\n\r")

    def _ultrasound(self, command: Command) -> str:
        sensor = command.args[0]
        fields = [0] * 16
        if 1 <= sensor <= 5 and self.config[0] >> (sensor - 1) & 1:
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
        left, right = self.wheels
        load = (abs(left.speed) + abs(right.speed)) / (2 * OPEN_LOOP_LIMIT)
        return -(0.25 + 0.35 * load)

    def _battery(self, command: Command) -> str | None:
        selector = wrap(command.args[0], 16, signed=True)
        if command.argc != 1 or not 0 <= selector <= 5:
            return None
        remaining = max(0.0, BATTERY_CAPACITY_MAH - self.used_mah)
        if selector == 0:
            return "v," + _fixed(self.battery_voltage - 1.6 * self.used_mah / BATTERY_CAPACITY_MAH)
        if selector in (1, 2):
            return "v," + _fixed(self.battery_current())
        if selector == 3:
            return f"v,{int(remaining):03d}"  # kh3server prints it %3.3u
        if selector == 4:
            return "v," + _fixed(31.5)
        return f"v,{int(100 * remaining / BATTERY_CAPACITY_MAH)}"

    # ------------------------------------------------------------------ physics

    def step(self, dt: float, now: float) -> tuple[float, float]:
        """Advance the motors by ``dt`` s; return the wheel surface speeds in m/s.

        Called for every robot in every physics step: written flat (no per-wheel calls in the
        speed modes), with the same arithmetic in the same order as the model's definition.
        """
        faults = self.world.robots[self.robot_id].faults
        blocked = faults.blocked if faults.blocked and faults.active(now) else ""
        if self.braitenberg_depth and now >= self._braitenberg_due - 1e-9:
            self._braitenberg_step()
            self._braitenberg_due = now + BRAITENBERG_PERIOD
        if dt != self._lag_dt:
            self._lag_dt, self._lag = dt, 1.0 - math.exp(-dt / MOTOR_TIME_CONSTANT)
        lag = self._lag
        pulses_per_unit_second = self._pulses_per_unit_second
        units_per_mps = self.profile.speed_units_per_mps
        surface = [0.0, 0.0]
        for index, wheel in enumerate(self.wheels):
            mode = wheel.mode
            if mode == "speed" or mode == "open_loop":
                speed = wheel.speed + (wheel.setpoint - wheel.speed) * lag
            else:
                self._position_step(wheel, dt, pulses_per_unit_second)
                speed = wheel.speed
            if speed > OPEN_LOOP_LIMIT:
                speed = OPEN_LOOP_LIMIT
            elif speed < -OPEN_LOOP_LIMIT:
                speed = -OPEN_LOOP_LIMIT
            if blocked and (blocked == "both" or blocked == _SIDES[index]):
                speed = 0.0
            wheel.speed = speed
            wheel.position += speed * pulses_per_unit_second * dt
            surface[index] = speed / units_per_mps  # FirmwareProfile.speed_to_mps
        self.used_mah += -self.battery_current() * 1000.0 * dt / 3600.0
        return surface[0], surface[1]

    def speeds_over(self, steps: Sequence[tuple[float, float]]) -> list[tuple[float, float]] | None:
        """What :meth:`step` returns over each physics step (start time s, duration s) of ``steps``, in
        one pass, or None (then call :meth:`step`) unless both wheels are in a speed mode and neither
        a blocked fault nor the Braitenberg mode can act: the same arithmetic in the same order as
        :meth:`step`, without a call and its look-ups per step (issue 14: many robots)."""
        left, right = self.wheels
        if self.braitenberg_depth or self.world.robots[self.robot_id].faults.blocked:
            return None
        if left.mode not in ("speed", "open_loop") or right.mode not in ("speed", "open_loop"):
            return None
        pulses_per_unit_second = self._pulses_per_unit_second
        units_per_mps = self.profile.speed_units_per_mps
        limit = OPEN_LOOP_LIMIT
        out = []
        used = self.used_mah
        for _, dt in steps:
            if dt != self._lag_dt:
                self._lag_dt, self._lag = dt, 1.0 - math.exp(-dt / MOTOR_TIME_CONSTANT)
            lag = self._lag
            a = left.speed + (left.setpoint - left.speed) * lag
            a = limit if a > limit else -limit if a < -limit else a
            b = right.speed + (right.setpoint - right.speed) * lag
            b = limit if b > limit else -limit if b < -limit else b
            left.speed, right.speed = a, b
            left.position += a * pulses_per_unit_second * dt
            right.position += b * pulses_per_unit_second * dt
            load = (abs(a) + abs(b)) / (2 * limit)  # battery_current(), inline
            used += (0.25 + 0.35 * load) * 1000.0 * dt / 3600.0
            out.append((a / units_per_mps, b / units_per_mps))
        self.used_mah = used
        return out

    def settled(self, blocked: str = "") -> bool:
        """True when nothing changes in the motors until the next command: the wheels are at their
        set-point (within :data:`SETTLED`) or their target, or held by a ``blocked`` fault, and the
        Braitenberg mode is off. A settled robot drives on exact arcs over any time step."""
        if self.braitenberg:
            return False
        for side, wheel in zip(("left", "right"), self.wheels, strict=True):
            if blocked in (side, "both"):
                continue
            if wheel.mode in ("speed", "open_loop"):
                if abs(wheel.setpoint - wheel.speed) > SETTLED:
                    return False
            elif wheel.speed != 0.0 or wheel.position != wheel.target:
                return False
        return True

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
