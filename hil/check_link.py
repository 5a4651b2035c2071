"""Conformance checks of one Khepera III link, usable from pytest or by a technician.

``check_link(port)`` runs every check against the robot on ``port`` and prints a
table; ``python -m hil.check_link PORT [--allow-motion]`` does the same from a
shell and exits 1 when anything failed. Only checks marked ``moves`` drive the
robot (a few centimetres, slowly), and only when motion is allowed.

The table is always printed, whatever the robot does: each check is ok, failing
or skipped with what was seen; a port that cannot be opened, or a robot that has
not answered anything when its link times out, skips the remaining checks. A
stop is sent at the end and its own outcome is a row of the table. On failure
the report names the first failure and lists what to check (power, the device
path, the baud rate, the cable or Bluetooth binding, another program on the port).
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

from khepera import Khepera3, KheperaError, LinkClosed, LinkTimeout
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
    limit = len(b"D,l0,l0\n") * BYTE_TIME_115200 + 3 * BYTE_TIME_115200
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

OK, FAIL, SKIP = "ok", "fail", "skipped"


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one row of the report: ``status`` is ``ok``, ``fail`` or ``skipped``."""

    name: str
    status: str
    detail: str

    @property
    def failed(self) -> bool:
        """True when the check ran and failed."""
        return self.status == FAIL


@dataclass(frozen=True)
class LinkReport:
    """Everything one run of :func:`check_link` found.

    ``opening`` is the attempt to open the port, ``checks`` has one result per
    entry of :data:`CHECKS` in order, ``final_stop`` the stop sent at the end.
    """

    port: str
    baudrate: int
    opening: CheckResult
    checks: list[CheckResult]
    final_stop: CheckResult

    @property
    def rows(self) -> list[CheckResult]:
        """Every row of the table, in the order they ran."""
        return [self.opening, *self.checks, self.final_stop]

    @property
    def first_failure(self) -> CheckResult | None:
        """The first row that failed, or None when nothing failed."""
        return next((row for row in self.rows if row.failed), None)

    @property
    def ok(self) -> bool:
        """True when no row failed (skipped rows are not failures)."""
        return self.first_failure is None


def _run_checks(robot: Khepera3, allow_motion: bool) -> list[CheckResult]:
    """Run :data:`CHECKS` in order; after a dead link (nothing answered yet, or closed) skip the rest."""
    results: list[CheckResult] = []
    dead: CheckResult | None = None
    for check in CHECKS:
        if dead is not None:
            results.append(CheckResult(check.name, SKIP, f"not run: the link failed at {dead.name!r}"))
            continue
        if check.moves and not allow_motion:
            results.append(CheckResult(check.name, SKIP, "moves the robot (pass --allow-motion to run it)"))
            continue
        try:
            results.append(CheckResult(check.name, OK, check.run(robot)))
        except (AssertionError, KheperaError) as error:
            detail = f"{type(error).__name__}: {error}"
            if check.moves:
                detail += f"; stop after the failure: {_stop(robot).detail}"
            results.append(CheckResult(check.name, FAIL, detail))
            answered = any(r.status == OK for r in results)
            if isinstance(error, LinkClosed) or (isinstance(error, LinkTimeout) and not answered):
                dead = results[-1]
    return results


def _stop(robot: Khepera3) -> CheckResult:
    """Send a stop and say how it went; never raises a link error."""
    try:
        robot.stop()
    except KheperaError as error:
        return CheckResult("final stop", FAIL, f"{type(error).__name__}: {error}")
    return CheckResult("final stop", OK, "D,l0,l0 acknowledged")


def run_link_checks(
    port: str | serial.SerialBase, *, allow_motion: bool = False, baudrate: int = 115200, timeout: float = 1.0
) -> LinkReport:
    """Run every check against the robot on ``port`` and end with a stop; never raises a link error.

    Args:
        port: a port name or URL (see :class:`khepera.Khepera3`) or an open serial object.
        allow_motion: also run the checks that drive the robot ~2 cm forward and back.
        baudrate: bits per second when opening ``port`` by name.
        timeout: seconds within which each driver call answers (retries included).
    """
    name = port if isinstance(port, str) else str(getattr(port, "name", None) or getattr(port, "port", None) or port)
    try:
        robot = Khepera3(port, baudrate=baudrate, timeout=timeout)
    except KheperaError as error:
        opening = CheckResult("open port", FAIL, f"{type(error).__name__}: {error}")
        checks = [CheckResult(c.name, SKIP, "not run: the port could not be opened") for c in CHECKS]
        final = CheckResult("final stop", SKIP, "not sent: the port could not be opened")
        return LinkReport(name, baudrate, opening, checks, final)
    try:
        opening = CheckResult("open port", OK, f"{name} open at {baudrate} baud, 8N1")
        checks = _run_checks(robot, allow_motion)
        final = _stop(robot)
    finally:
        robot.close(stop=False)  # the final stop was just sent (or reported as failed)
    return LinkReport(name, baudrate, opening, checks, final)


_MARKS = {OK: "ok  ", FAIL: "FAIL", SKIP: "SKIP"}


def format_report(report: LinkReport) -> str:
    """The report as text: one row per check, a summary, and on failure the first one and what to check."""
    lines = [f"Khepera III link check of {report.port}"]
    lines += [f"  [{_MARKS[row.status]}] {row.name}: {row.detail}" for row in report.rows]
    counts = {status: sum(row.status == status for row in report.rows) for status in (OK, FAIL, SKIP)}
    lines.append(f"summary: {counts[OK]} ok, {counts[FAIL]} failing, {counts[SKIP]} skipped")
    first = report.first_failure
    if first is not None:
        lines.append(f"first failure: {first.name}: {first.detail}")
        lines.append("what to check:")
        lines += [f"  - {hint}" for hint in hints(report)]
    return "\n".join(lines) + "\n"


def hints(report: LinkReport) -> list[str]:
    """What a technician should look at, the most likely cause for this failure first."""
    port = report.port
    path = (
        f"the port: is {port} the robot's device? (ls /dev/ttyUSB* /dev/rfcomm*; "
        "a USB adapter may come back under another number; permission denied: join the 'dialout' group)"
    )
    power = "power: is the robot switched on and its battery charged?"
    baud = (
        f"the baud rate: the robot talks at 115200 baud 8N1; this run used {report.baudrate} "
        "(garbled answers usually mean a wrong speed)"
    )
    cable = (
        "the cable or the Bluetooth binding: cable seated on the robot's serial connector; for Bluetooth, "
        "paired with PIN 0000 and bound (rfcomm bind 0 <address>), robot in range"
    )
    holder = f"another program holding the port: close any bridge, terminal or check still using it (fuser {port})"
    first = report.first_failure
    if first is report.opening:
        order = [path, holder, cable, power, baud]
    elif first is not None and "ProtocolError" in first.detail:
        order = [baud, holder, cable, power, path]
    else:
        order = [power, path, baud, cable, holder]
    return order


def check_link(
    port: str | serial.SerialBase,
    *,
    allow_motion: bool = False,
    baudrate: int = 115200,
    timeout: float = 1.0,
    out: TextIO | None = None,
) -> LinkReport:
    """Run every check against the robot on ``port`` and write the report to ``out`` (stdout by default)."""
    report = run_link_checks(port, allow_motion=allow_motion, baudrate=baudrate, timeout=timeout)
    (out or sys.stdout).write(format_report(report))
    return report


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.check_link PORT``: 0 when every check passed (or was skipped), 1 otherwise."""
    parser = argparse.ArgumentParser(prog="python -m hil.check_link", description=__doc__.splitlines()[0])
    parser.add_argument("port", help="serial device or URL: /dev/ttyUSB0, /dev/rfcomm0, socket://host:port, kh3sim://1")
    parser.add_argument("--allow-motion", action="store_true", help="run the checks that move the robot ~2 cm")
    parser.add_argument("--baudrate", type=int, default=115200, help="bits per second (default 115200, the robot's)")
    parser.add_argument("--timeout", type=float, default=1.0, help="seconds each command may take (default 1)")
    args = parser.parse_args(argv)
    if not args.timeout > 0:
        parser.error(f"--timeout must be > 0 s, got {args.timeout}")
    import sim  # noqa: F401  (registers kh3sim:// so the emulator can be checked too)

    report = check_link(args.port, allow_motion=args.allow_motion, baudrate=args.baudrate, timeout=args.timeout)
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
