"""Conformance checks of one Khepera III link, usable from pytest or by a technician.

``check_link(port)`` runs every check against the robot on ``port`` and prints a
readable report; ``python -m hil.check_link PORT [--allow-motion]`` does the same
from a shell. Only checks marked ``moves`` drive the robot (a few centimetres,
slowly), and only when motion is allowed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

import serial

from khepera import Khepera3, KheperaError
from khepera.protocol import IR_SENSOR_NAMES

BYTE_TIME_115200 = 10 / 115200
MOTION_SPEED = 0.02
"""m/s of the checks that move the robot."""
MOTION_TIME = 1.0
"""Seconds the moving checks drive for (2 cm at MOTION_SPEED)."""


@dataclass(frozen=True)
class Check:
    """One conformance check: a name, whether it moves the robot, and the function."""

    name: str
    moves: bool
    run: Callable[[Khepera3], str]


@dataclass(frozen=True)
class CheckResult:
    name: str
    passed: bool
    skipped: bool
    detail: str


def _expect(condition: bool, message: str) -> None:
    if not condition:
        raise AssertionError(message)


def check_version(robot: Khepera3) -> str:
    version = robot.version()
    _expect(version.version >= 1, f"implausible firmware version {version}")
    return f"firmware {version.version}.{version.revision} ({robot.profile.name})"


def check_set_and_read_speed(robot: Khepera3) -> str:
    robot.set_speed(0, 0)
    speed = robot.read_speed()
    return f"D acknowledged; E answered left={speed.left} right={speed.right}"


def check_encoders(robot: Khepera3) -> str:
    robot.stop()
    robot.set_encoders(123456, -654321)
    first = robot.read_encoders()
    _expect(abs(first.left - 123456) < 50 and abs(first.right + 654321) < 50, f"I then R read back {first}")
    robot.reset_encoders()
    second = robot.read_encoders()
    _expect(abs(second.left) < 50 and abs(second.right) < 50, f"after reset R read {second}")
    return f"I/R round trip ok ({first.left}, {first.right}), reset to ({second.left}, {second.right})"


def check_infrared(robot: Khepera3) -> str:
    proximity = robot.proximity()
    ambient = robot.ambient()
    for reading in (proximity, ambient):
        values = [getattr(reading, name) for name in IR_SENSOR_NAMES]
        _expect(all(0 <= v <= 65535 for v in values), f"IR values out of range: {reading}")
    return f"N front_left={proximity.front_left} front_right={proximity.front_right}; O back={ambient.back}"


def check_ultrasound(robot: Khepera3) -> str:
    reading = robot.ultrasound(3)
    _expect(all(e.distance_cm >= 0 for e in reading.echoes), f"negative echo distance: {reading}")
    return f"G,3: {len(reading.echoes)} echo(es), noise {reading.noise}"


def check_battery(robot: Khepera3) -> str:
    battery = robot.battery()
    _expect(3.0 < battery.voltage < 12.0, f"implausible battery voltage {battery.voltage} V")
    return f"{battery.voltage:.2f} V, {battery.current:+.3f} A, {battery.relative_capacity:.0f} %"


def check_unknown_command(robot: Khepera3) -> str:
    answer = robot.raw_command("Q")
    _expect(answer.strip() == b"$", f"unknown command Q answered {answer!r}, expected '$'")
    return "Q answered '$'"


def check_round_trip(robot: Khepera3) -> str:
    times = []
    for _ in range(50):
        start = time.perf_counter()
        robot.set_speed(0, 0)
        times.append(time.perf_counter() - start)
    limit = len(b"D,l0,l0\r") * BYTE_TIME_115200 + 3 * BYTE_TIME_115200
    mean = statistics.fmean(times)
    _expect(max(times) < robot.timeout, f"a round trip took {max(times) * 1000:.1f} ms")
    return (
        f"D,l0,l0 round trip mean {mean * 1000:.2f} ms, max {max(times) * 1000:.2f} ms "
        f"(115200 baud limit {limit * 1000:.2f} ms)"
    )


def check_drive_and_stop(robot: Khepera3) -> str:
    robot.reset_encoders()
    robot.set_velocity(MOTION_SPEED, 0.0)
    end = time.monotonic() + MOTION_TIME
    while time.monotonic() < end:
        robot.set_velocity(MOTION_SPEED, 0.0)  # keep the dead-man fed
        time.sleep(0.05)
    moving = robot.read_speed()
    robot.stop()
    time.sleep(0.3)
    stopped = robot.read_speed()
    travelled = robot.read_encoders()
    metres = robot.profile.pulses_to_m((travelled.left + travelled.right) / 2)
    expected = MOTION_SPEED * MOTION_TIME
    _expect(moving.left > 0 and moving.right > 0, f"wheels not turning forward while driving: E={moving}")
    _expect(abs(stopped.left) < 500 and abs(stopped.right) < 500, f"wheels still turning after stop: E={stopped}")
    _expect(
        0.5 * expected < metres < 1.5 * expected, f"travelled {metres * 100:.1f} cm, expected ~{expected * 100:.0f} cm"
    )
    robot.set_velocity(-MOTION_SPEED, 0.0)
    end = time.monotonic() + MOTION_TIME
    while time.monotonic() < end:
        robot.set_velocity(-MOTION_SPEED, 0.0)
        time.sleep(0.05)
    robot.stop()
    return f"drove {metres * 100:.1f} cm forward and back; E while moving {moving}, after stop {stopped}"


CHECKS = (
    Check("version", False, check_version),
    Check("set and read speed", False, check_set_and_read_speed),
    Check("encoders", False, check_encoders),
    Check("infrared", False, check_infrared),
    Check("ultrasound", False, check_ultrasound),
    Check("battery", False, check_battery),
    Check("unknown command", False, check_unknown_command),
    Check("round trip", False, check_round_trip),
    Check("drive and stop", True, check_drive_and_stop),
)


def check_link(
    port: str | serial.SerialBase, *, allow_motion: bool = False, out: TextIO | None = None
) -> list[CheckResult]:
    """Run every check against the robot on ``port``; print a report to ``out`` (stdout by default)."""
    results: list[CheckResult] = []
    with Khepera3(port) as robot:
        for check in CHECKS:
            if check.moves and not allow_motion:
                results.append(CheckResult(check.name, True, True, "skipped: moves the robot (allow motion to run)"))
                continue
            try:
                results.append(CheckResult(check.name, True, False, check.run(robot)))
            except (AssertionError, KheperaError) as error:
                results.append(CheckResult(check.name, False, False, f"{type(error).__name__}: {error}"))
                robot.stop()
    out = out or sys.stdout
    out.write(f"Khepera III link check of {port}\n")
    for result in results:
        mark = "SKIP" if result.skipped else ("ok  " if result.passed else "FAIL")
        out.write(f"  [{mark}] {result.name}: {result.detail}\n")
    failed = sum(not r.passed for r in results)
    skipped = sum(r.skipped for r in results)
    out.write(f"summary: {len(results) - failed - skipped} ok, {failed} failing, {skipped} skipped\n")
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.check_link", description=__doc__.splitlines()[0])
    parser.add_argument("port", help="serial device or URL: /dev/ttyUSB0, /dev/rfcomm0, socket://host:port, kh3sim://1")
    parser.add_argument("--allow-motion", action="store_true", help="run the checks that move the robot ~2 cm")
    args = parser.parse_args(argv)
    import sim  # noqa: F401  (registers kh3sim:// so the emulator can be checked too)

    try:
        results = check_link(args.port, allow_motion=args.allow_motion)
    except KheperaError as error:
        print(f"check_link: {error}", file=sys.stderr)
        return 2
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
