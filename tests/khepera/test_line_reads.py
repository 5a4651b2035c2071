"""A kh3sim:// port on a virtual clock hands the driver an answer's bytes in one piece
(``read_line_part``): the driver must see what reading them byte by byte gives, the same answers,
errors and clock times, deadlines between two bytes and faults included."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from khepera import Khepera3, KheperaError, VirtualClock
from sim.protocol_kh3sim import Serial

_names = itertools.count()
BYTE = 10 / 115200

CALLS: dict[str, Callable[[Khepera3], object]] = {
    "speed": lambda robot: robot.set_speed(1200, -800),
    "velocity": lambda robot: robot.set_velocity(0.05, 0.3),
    "read_speed": lambda robot: robot.read_speed(),
    "battery": lambda robot: robot.battery_reading("voltage"),
    "version": lambda robot: robot.version(),
    "proximity": lambda robot: robot.proximity(),
    "stop": lambda robot: robot.stop(),
}
FAULTS = st.fixed_dictionaries(
    {},
    optional={
        "delay": st.sampled_from([0.0, 3 * BYTE, 0.004, 0.011, 0.03]),
        "drop": st.sampled_from([0.05, 0.3]),
        "corrupt": st.sampled_from([0.05, 0.3]),
    },
)


def _session(calls: list[str], faults: dict[str, float], timeout: float, processing: float, bytewise: bool) -> list:
    """What each call returned or raised, and the link clock after it."""
    seen: list[object] = []
    with sim.World(VirtualClock(), name=f"line-reads-{next(_names)}") as world:
        robot = world.add_robot("1")
        robot.faults = sim.FaultPlan(**faults)
        port = serial.serial_for_url(f"kh3sim://1?world={world.name}&processing={processing}&seed=3")
        if bytewise:
            port.read_line_part = lambda *args: None  # the driver's own byte-by-byte reads
        driver = Khepera3(port, clock=port.link_clock, name="r", timeout=timeout, deadman=None)
        for name in calls:
            try:
                seen.append(repr(CALLS[name](driver)))
            except KheperaError as error:
                seen.append(f"{type(error).__name__}: {error}")
            seen.append(port.link_clock.now())
            world.clock.advance(0.02)
            world.sync()
        driver.close(stop=False)
    return seen


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.sampled_from(sorted(CALLS)), min_size=1, max_size=12),
    FAULTS,
    st.sampled_from([0.0005, 0.0012, 0.002, 0.005, 0.05, 1.0]),
    st.sampled_from([0.0, BYTE / 2, 0.002]),
)
def test_answers_in_one_piece_are_the_answers_byte_by_byte(calls, faults, timeout, processing) -> None:
    fast = _session(calls, faults, timeout, processing, bytewise=False)
    assert fast == _session(calls, faults, timeout, processing, bytewise=True)


def test_a_deadline_between_two_bytes_of_an_answer_ends_the_read_there(world) -> None:
    port = serial.serial_for_url(f"kh3sim://1?world={world.name}", baudrate=115200, timeout=0.01)
    port.write(b"B\n")  # answer b"b,3,0\r\n": its bytes readable 3, 4, ... 9 byte times after the write
    start = port.link_clock.now()
    assert port.read_line_part(port.link_clock, start + 4.5 * BYTE, 0, 512) == b"b,3"
    assert port.link_clock.now() == pytest.approx(start + 5 * BYTE)  # up to the first byte at or after the deadline
    assert port.read_line_part(port.link_clock, start + 1.0, 3, 512) == b",0\r"  # up to the line end
    assert port.read_line_part(port.link_clock, start + 1.0, 0, 512) == b"\n"  # an empty line: nothing after it
    assert port.read_line_part(port.link_clock, start + 1.0, 0, 512) is None  # nothing within the poll


def test_bytes_already_waiting_and_other_clocks_are_left_to_the_reader(world) -> None:
    port = serial.serial_for_url(f"kh3sim://1?world={world.name}", baudrate=115200, timeout=0.01)
    port.write(b"B\n")
    port.link_clock.wait_until(port.link_clock.now() + 0.005)
    assert port.read_line_part(port.link_clock, 1.0, 0, 512) is None  # all 7 bytes are waiting: read(in_waiting)
    assert port.read_line_part(world.clock, 1.0, 0, 512) is None  # not the port's own link clock
    assert port.read(port.in_waiting) == b"b,3,0\r\n"
    assert isinstance(port, Serial)
