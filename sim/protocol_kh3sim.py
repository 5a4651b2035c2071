"""pyserial URL handler for emulated Khepera III robots.

URL format: ``kh3sim://<robot-id>[?option=value[&option=value]...]``

``import sim`` registers the scheme, after which ``serial.serial_for_url`` and
``khepera.Khepera3`` open it like any port.

Options:

* ``world=<name>``: attach to the registered :class:`~sim.world.World` of that
  name (its clock: virtual in mock mode) instead of a standalone world; the
  robot is created there if it does not exist yet;
* ``x``, ``y``, ``theta``: start pose of a robot created by the URL (m, rad);
* ``firmware=<version>[.<revision>]``: firmware answered to ``B`` (default 3.0;
  2.x uses the old units);
* ``battery=<volts>``: initial battery voltage of a created robot;
* ``parser=strict|kh3server``: the parser rule set of a created robot (default ``strict``,
  :mod:`sim.rules`); naming another rule set than an existing robot's is an error;
* ``icrnl=1|0``: whether the robot's port translates CR to LF, so that ``\\r`` ends a
  command too (default 1, a freshly opened tty; 0: a port left raw, only ``\\n`` does);
* ``processing=<seconds>``: firmware time between a command and its answer;
* ``seed=<int>``: seed of the fault injection and sensor noise;
* fault options (:class:`~sim.faults.FaultPlan`): ``drop``, ``corrupt``,
  ``delay``, ``mute``, ``disconnect``, ``blocked``, ``start``, ``stop``.

A bare ``kh3sim://1`` is a robot alone in its own world on the real clock: reads
wait real byte times. In a world on a virtual clock, reads never wait: the
answer is ready at once and its byte time is charged to the link's own
:class:`~khepera.clock.LinkClock` (available as the port's ``link_clock``).
"""

from __future__ import annotations

import urllib.parse
import zlib

import serial
from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from khepera.clock import LinkClock, RealClock, VirtualClock

from .errors import SimError
from .faults import FAULT_OPTIONS, FaultPlan
from .link import LinkEndpoint
from .rules import RULE_SETS
from .world import World, get_world

URL_FORM = (
    "kh3sim://<robot-id>[?world=NAME&x=M&y=M&theta=RAD&firmware=V.R&battery=VOLTS&parser=strict|kh3server"
    "&icrnl=1|0&processing=S&seed=N&<fault>=...]"
)
ROBOT_OPTIONS = ("world", "x", "y", "theta", "firmware", "battery", "parser", "icrnl", "processing", "seed")
SWITCHES = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}


class Serial(SerialBase):
    """A serial port whose far end is an emulated Khepera III."""

    BAUDRATES = SerialBase.BAUDRATES
    is_open: bool

    def __init__(self, *args: object, **kwargs: object) -> None:
        self._link: LinkEndpoint | None = None
        self._world: World | None = None
        self.link_clock: LinkClock | RealClock | None = None
        super().__init__(*args, **kwargs)

    # -- settings ------------------------------------------------------------

    def from_url(self, url: str) -> dict[str, object]:
        """Parse the URL into the robot id and its options."""
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "kh3sim":
            raise SerialException(f"expected a URL of the form {URL_FORM}, got {url!r}")
        robot_id = parts.netloc or parts.path.strip("/")
        if not robot_id:
            raise SerialException(f"{url!r} names no robot; expected {URL_FORM}")
        options: dict[str, str] = {}
        for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
            if key not in ROBOT_OPTIONS and key not in FAULT_OPTIONS:
                raise SerialException(
                    f"{url!r}: unknown option {key!r}; expected {URL_FORM} "
                    f"(options: {', '.join(ROBOT_OPTIONS + FAULT_OPTIONS)})"
                )
            options[key] = values[-1]
        return {"robot_id": robot_id, "options": options}

    def open(self) -> None:
        """Attach to the emulated robot named by the URL."""
        if self._port is None:
            raise SerialException("port must be configured before it can be used")
        if self.is_open:
            raise SerialException("port is already open")
        parsed = self.from_url(self.portstr)
        robot_id: str = parsed["robot_id"]  # type: ignore[assignment]
        options: dict[str, str] = parsed["options"]  # type: ignore[assignment]
        try:
            self._attach(robot_id, options)
        except (SimError, ValueError) as error:
            raise SerialException(f"{self.portstr!r}: {error}") from error
        self.is_open = True

    def _attach(self, robot_id: str, options: dict[str, str]) -> None:
        where = f"URL {self.portstr!r}"
        seed = int(options.get("seed", zlib.crc32(robot_id.encode())))
        world = get_world(options["world"]) if "world" in options else World(RealClock())
        rules = options.get("parser")
        if rules is not None and rules not in RULE_SETS:
            raise SimError(f"option parser={rules!r}: expected one of {', '.join(RULE_SETS)}")
        icrnl = SWITCHES.get(options.get("icrnl", "1").lower())
        if icrnl is None:
            raise SimError(f"option icrnl={options['icrnl']!r}: expected 1 or 0")
        with world.lock:
            if robot_id in world.robots:
                robot = world.robots[robot_id]
                if rules is not None and rules != robot.firmware.rules:
                    raise SimError(
                        f"robot {robot_id!r} already runs the {robot.firmware.rules!r} parser, not {rules!r}"
                    )
            else:
                version, _, revision = options.get("firmware", "3.0").partition(".")
                robot = world.add_robot(
                    robot_id,
                    float(options.get("x", 0.0)),
                    float(options.get("y", 0.0)),
                    float(options.get("theta", 0.0)),
                    firmware_version=(int(version), int(revision or 0)),
                    battery_voltage=float(options.get("battery", 7.9)),
                    seed=seed,
                    rules=rules or "strict",
                )
            fault_options = {k: v for k, v in options.items() if k in FAULT_OPTIONS}
            if fault_options:
                plan = FaultPlan.from_options(fault_options, where)
                # on a real clock (a standalone robot) start/stop count from opening the URL, not from boot
                robot.faults = plan if world.clock.is_virtual else plan.counted_from(world.clock.now())
            if world.clock.is_virtual and isinstance(world.clock, VirtualClock):
                self.link_clock = LinkClock(world.clock)
            else:
                self.link_clock = RealClock()
            if robot.faults_active(world.clock.now()) and robot.faults.disconnect:
                raise SimError(f"robot {robot_id!r} is disconnected (fault injected)")
            self._world = world
            processing = float(options.get("processing", 0.0))
            self._link = LinkEndpoint(
                world, robot, baudrate=self._baudrate, processing=processing, seed=seed, icrnl=icrnl
            )

    def close(self) -> None:
        """Detach from the robot (the robot stays in its world, still moving)."""
        self.is_open = False
        self._link = None

    def _reconfigure_port(self, *args: object, **kwargs: object) -> None:
        if self._link is not None:
            self._link.byte_time = 10.0 / self._baudrate

    # -- I/O -----------------------------------------------------------------

    def _live_link(self) -> LinkEndpoint:
        link = self._link
        if not self.is_open or link is None:
            raise PortNotOpenError()
        assert self.link_clock is not None
        if link.robot.faults.disconnect and link.disconnected(self.link_clock.now()):  # every port call
            self.is_open = False
            raise SerialException(f"{self.portstr}: device disconnected")
        return link

    @property
    def in_waiting(self) -> int:
        link = self._live_link()
        return link.ready_count(self.link_clock.now())  # type: ignore[union-attr]

    def write(self, data: bytes) -> int:
        link = self._live_link()
        data = serial.to_bytes(data)
        with link.world.lock:
            link.feed(data, self.link_clock.now())  # type: ignore[union-attr]
        return len(data)

    def read(self, size: int = 1) -> bytes:
        link = self._live_link()
        clock = self.link_clock
        assert clock is not None
        lock = link.world.lock
        with lock:
            out = link.take(clock.now(), size)
        if len(out) >= size or (out and self._timeout == 0):
            return out
        deadline = None if self._timeout is None else clock.now() + self._timeout
        virtual = isinstance(clock, LinkClock)
        while len(out) < size:
            with lock:
                pending = link.next_ready()
            now = clock.now()
            if deadline is not None and now >= deadline:
                break
            wake = pending if pending is not None else deadline
            if wake is None:
                raise SerialException(f"{self.portstr}: read with no timeout and no answer pending would block forever")
            if deadline is not None and deadline < wake:
                wake = deadline
            if virtual:
                clock.wait_until(wake)  # type: ignore[union-attr]
            else:
                clock.sleep(wake - clock.now())
            link = self._live_link()
            with lock:
                out += link.take(clock.now(), size - len(out))
            if out and self._timeout == 0:
                break
        return bytes(out)

    def read_line_part(self, clock: object, deadline: float, line: int, longest: int) -> bytes | None:
        """In one call, what a host reading byte by byte on this port's virtual link clock would take.

        That host (:class:`khepera.Khepera3`) reads what is waiting, or else one byte within the
        port's timeout, again and again while ``clock`` (its own clock) is before ``deadline`` (s)
        and its line holds at most ``longest`` bytes (``line``: bytes it holds already), up to a line
        end that ends a non-empty line (empty lines skipped). Here the bytes, one byte time apart,
        come in one piece, and the link clock is charged up to the last of them, as that host's reads
        would have charged it (:meth:`sim.link.LinkEndpoint.take_line`). ``None``, having read
        nothing, when ``clock`` is not this port's virtual link clock, a disconnect is planned (each
        of that host's reads would check it), or bytes are waiting already or none comes within the
        timeout: then the host's own reads decide.
        """
        link = self._live_link()
        link_clock = self.link_clock
        timeout = self._timeout
        if clock is not link_clock or not isinstance(link_clock, LinkClock) or link.robot.faults.disconnect:
            return None
        if not timeout:  # None (blocking) or 0 (non-blocking): not the reads modelled here
            return None
        with link.world.lock:
            taken = link.take_line(link_clock.now(), timeout, deadline, line, longest)
        if taken is None:
            return None
        data, last = taken
        link_clock.wait_until(last)
        return data

    def reset_input_buffer(self) -> None:
        link = self._live_link()
        with link.world.lock:
            link.discard_ready(self.link_clock.now())  # type: ignore[union-attr]

    def reset_output_buffer(self) -> None:
        self._live_link()

    @property
    def out_waiting(self) -> int:
        return 0

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
