"""sim.firmware: the command grammar and the motor and sensor models."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from khepera import VirtualClock
from khepera.protocol import parse_battery


@pytest.fixture
def fw():
    world = sim.World(VirtualClock())
    robot = world.add_robot("1")
    return robot.firmware


def run(firmware, seconds):
    firmware.world.clock.advance(seconds)
    firmware.world.sync()


@pytest.mark.parametrize("end", [b"\r", b"\n", b"\r\n", b""])
def test_line_ends_and_answers_end_in_crlf(fw, end):
    assert fw.handle(b"B" + end) == b"b,3,0\r\n"


def test_the_manuals_prefixed_forms_are_accepted(fw):
    assert fw.handle(b"D,l1000,l-1000") == b"d\r\n"
    assert [w.setpoint for w in fw.wheels] == [1000, -1000]
    assert fw.handle(b"C,0,d31") == b"c\r\n" and fw.config[0] == 31
    assert fw.handle(b"H,d1,d200,d5,d10") == b"h\r\n" and fw.pid[1] == (200, 5, 10)


@pytest.mark.parametrize(
    "line",
    [b"Q", b"S", b"d", b"D", b"D,1", b"D,1,2,3", b"D,x,1", b"Dx", b"G,6", b"V,9", b"A,3", b"\xff", b"D," + b"1" * 90],
)
def test_unknown_or_malformed_commands_answer_dollar(fw, line):
    assert fw.handle(line) == b"$\r\n"


def test_motor_first_order_response_and_encoders(fw):
    fw.handle(b"D,l21872,l21872")  # 0.1 m/s on firmware 3
    run(fw, 0.03)
    left_speed = int(fw.handle(b"E").split(b",")[1])
    assert left_speed == pytest.approx(21872 * (1 - math.exp(-1)), rel=0.05)
    run(fw, 1.0)
    assert int(fw.handle(b"E").split(b",")[1]) == pytest.approx(21872, abs=5)
    pulses = int(fw.handle(b"R").split(b",")[1])
    travelled = fw.world.robot("1").pose.x
    assert pulses * 0.03068e-3 == pytest.approx(travelled, rel=1e-3)
    assert fw.handle(b"I,l0,l0") == b"i\r\n"
    assert fw.handle(b"R") == b"r,0,0\r\n"


def test_trapezoidal_and_direct_position_moves_end_on_target(fw):
    assert fw.handle(b"F,l5000,l-3000") == b"f\r\n"
    run(fw, 3.0)
    assert fw.handle(b"R") == b"r,5000,-3000\r\n"
    assert fw.handle(b"E") == b"e,0,0\r\n"
    assert fw.handle(b"P,l0,l0") == b"p\r\n"
    run(fw, 3.0)
    assert fw.handle(b"R") == b"r,0,0\r\n"


def test_blocked_wheel_does_not_turn(fw):
    fw.world.robot("1").faults = sim.FaultPlan(blocked="left")
    fw.handle(b"D,l20000,l20000")
    run(fw, 0.5)
    assert fw.handle(b"E").startswith(b"e,0,")
    assert fw.handle(b"R").startswith(b"r,0,")


def test_ir_sees_an_obstacle_in_front(fw):
    world = fw.world
    before = fw.proximity_values()
    world.add_obstacle(0.065 + 0.03 + 0.05, 0.0, 0.05)
    after = fw.proximity_values()
    front = (3, 4)
    assert all(after[i] > 1000 for i in front)
    assert all(before[i] < 50 for i in front)
    assert after[8] < 50  # the back sensor sees nothing


def test_ultrasound_echo_distance_and_mask(fw):
    fw.world.add_obstacle(1.0, 0.0, 0.05)
    fields = fw.handle(b"G,3").decode().strip().split(",")
    assert fields[1] == "1" and int(fields[2]) == round((1.0 - 0.05 - 0.065) * 100)
    fields = fw.handle(b"G,1").decode().strip().split(",")  # US1 is off in the default mask
    assert fields[1] == "0"


def battery(fw, selector):
    """The decoded value of the firmware's answer to ``V,<selector>``."""
    return parse_battery(fw.handle(b"V,%d" % selector), selector).value


def test_battery_drains_with_use(fw):
    volts, capacity = battery(fw, 0), battery(fw, 5)
    fw.handle(b"D,l40000,l40000")
    run(fw, 600.0)
    assert battery(fw, 0) < volts - 0.01  # volts, compared as numbers
    assert battery(fw, 5) < capacity  # percent
    assert -1.0 < battery(fw, 1) < 0.0  # amperes, discharging


def test_timestamp_counts_milliseconds_since_z(fw):
    run(fw, 1.5)
    assert fw.handle(b"N").strip().endswith(b",1500")
    fw.handle(b"Z")
    run(fw, 0.25)
    assert fw.handle(b"O").strip().endswith(b",250")


def test_braitenberg_mode_drives_and_stops(fw):
    assert fw.handle(b"A,0") == b"a\r\n"
    run(fw, 1.0)
    assert fw.world.robot("1").pose.x > 0.02
    fw.handle(b"A,2")
    run(fw, 0.5)
    assert fw.handle(b"E") == b"e,0,0\r\n"


@settings(max_examples=300)
@given(st.binary(max_size=100))
def test_arbitrary_bytes_get_an_answer_never_an_exception(data):
    world = sim.World(VirtualClock())
    firmware = world.add_robot("1").firmware
    for line in data.replace(b"\n", b"\r").split(b"\r"):
        answer = firmware.handle(line)
        assert answer == b"" or answer.endswith(b"\r\n")
