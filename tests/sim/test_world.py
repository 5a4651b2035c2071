"""sim.world and the kh3sim:// URL handler: kinematics, registry, links, byte times."""

from __future__ import annotations

import math
import time

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

import sim
from khepera import LinkClock, VirtualClock
from sim.link import LinkEndpoint


def test_unicycle_arc_integration_is_exact():
    world = sim.World(VirtualClock(), physics_dt=0.01)
    robot = world.add_robot("1")
    wheels = robot.firmware.wheels
    for wheel in wheels:
        wheel.mode = "open_loop"
    wheels[0].speed = wheels[0].setpoint = 0.05 * 218720
    wheels[1].speed = wheels[1].setpoint = 0.10 * 218720
    world.clock.advance(2.0)
    world.sync()
    v, omega = 0.075, 0.05 / 0.0885
    theta = omega * 2.0
    assert robot.pose.theta == pytest.approx(theta, abs=1e-6)
    assert robot.pose.x == pytest.approx(v / omega * math.sin(theta), abs=1e-6)
    assert robot.pose.y == pytest.approx(v / omega * (1 - math.cos(theta)), abs=1e-6)


def test_worlds_never_share_state():
    with sim.World(VirtualClock(), name="a") as a, sim.World(VirtualClock(), name="b") as b:
        serial.serial_for_url("kh3sim://1?world=a&x=1.5").write(b"D,l1000,l1000\r")
        assert "1" in a.robots and "1" not in b.robots
        assert a.robot("1").pose.x == 1.5


def test_named_world_must_exist_and_names_are_unique():
    with pytest.raises(serial.SerialException, match="no emulated world named 'nowhere'"):
        serial.serial_for_url("kh3sim://1?world=nowhere")
    with sim.World(VirtualClock(), name="dup"), pytest.raises(sim.SimError, match="already exists"):
        sim.World(VirtualClock(), name="dup")


def test_url_options_are_checked():
    with pytest.raises(serial.SerialException, match="unknown option 'speed'"):
        serial.serial_for_url("kh3sim://1?speed=3")
    with pytest.raises(serial.SerialException, match="fault option drop='lots' is not a valid float"):
        serial.serial_for_url("kh3sim://1?drop=lots")
    with pytest.raises(serial.SerialException, match="names no robot"):
        serial.serial_for_url("kh3sim://")


def test_parser_and_icrnl_url_options():
    with sim.World(VirtualClock(), name="rules") as world:
        port = serial.serial_for_url("kh3sim://1?world=rules&parser=kh3server&icrnl=0", baudrate=115200, timeout=0)
        assert world.robot("1").firmware.rules == "kh3server"
        port.write(b"D,-5000,-5000\r")
        assert port.read(10) == b""  # a bare \r ends no command on a port left raw
        port.write(b"\n")
        port.link_clock.wait_until(port.link_clock.now() + 0.01)
        assert port.read(10) == b"d\r\n"
        assert [w.setpoint for w in world.robot("1").firmware.wheels] == [5000, 5000]
        with pytest.raises(serial.SerialException, match="already runs the 'kh3server' parser, not 'strict'"):
            serial.serial_for_url("kh3sim://1?world=rules&parser=strict")
    with pytest.raises(serial.SerialException, match="parser='lenient': expected one of strict, kh3server"):
        serial.serial_for_url("kh3sim://1?parser=lenient")
    with pytest.raises(serial.SerialException, match="icrnl='maybe': expected 1 or 0"):
        serial.serial_for_url("kh3sim://1?icrnl=maybe")


def test_virtual_reads_charge_byte_times_to_the_link_clock():
    with sim.World(VirtualClock(), name="bytes") as world:
        port = serial.serial_for_url("kh3sim://1?world=bytes", baudrate=115200, timeout=0.5)
        assert isinstance(port.link_clock, LinkClock)
        port.write(b"D,l20000,l20000\r")  # 16 bytes
        answer = port.read(3)
        assert answer == b"d\r\n"
        assert port.link_clock.overrun() == pytest.approx(19 * 10 / 115200)
        assert world.clock.now() == 0.0  # the shared clock did not move
        port.link_clock.wait_until(port.link_clock.now())
        assert port.read(1) == b""  # nothing pending: the timeout is charged, not waited
        assert port.link_clock.overrun() == pytest.approx(19 * 10 / 115200 + 0.5)


def test_a_virtual_read_that_waits_returns_at_the_first_byte_and_charges_only_its_time():
    """Byte by byte, as on a wire: a host's deadline checks between two reads see each byte's own time
    (the fault suite's figures rest on it: an answer whose end comes after a deadline is late)."""
    byte = 10 / 115200
    with sim.World(VirtualClock(), name="bytewise"):
        port = serial.serial_for_url("kh3sim://1?world=bytewise", baudrate=115200, timeout=0.5)
        port.write(b"B\r")  # answer b"b,3,0\r\n": 7 bytes, the first readable 3 byte times after the write
        assert port.in_waiting == 0
        assert port.read(1) == b"b"
        assert port.link_clock.overrun() == pytest.approx(3 * byte)
        assert port.in_waiting == 0  # the second byte has not arrived yet
        assert port.read(6) == b",3,0\r\n"
        assert port.link_clock.overrun() == pytest.approx(9 * byte)


def test_a_virtual_read_whose_timeout_ends_before_the_answer_does_still_gets_its_first_bytes():
    byte = 10 / 115200
    with sim.World(VirtualClock(), name="short"):
        port = serial.serial_for_url(f"kh3sim://1?world=short&processing={byte / 2}", baudrate=115200)
        port.timeout = 4.0 * byte  # the line end arrives at 2 byte times, answer bytes at 3.5, 4.5, ... 9.5
        port.write(b"B\r")
        assert port.read(7) == b"b"  # only the first byte comes before the timeout
        assert port.link_clock.overrun() == pytest.approx(4.0 * byte)  # charged to the timeout, not the answer's end


def test_input_during_processing_is_discarded():
    world = sim.World(VirtualClock())
    robot = world.add_robot("1")
    link = LinkEndpoint(world, robot, processing=0.01)
    link.feed(b"B\r", 0.0)
    link.feed(b"E\r", 0.0002)  # arrives while the firmware is busy with B
    assert link.discarded == 2
    assert link.take(1.0) == b"b,3,0\r\n"


def test_standalone_url_runs_in_real_time():
    port = serial.serial_for_url("kh3sim://alone", timeout=0.1)
    port.write(b"B\r")
    assert port.read(7) == b"b,3,0\r\n"


@given(
    st.lists(st.sampled_from([b"B", b"E", b"R", b"N", b"D,l10,l10", b"Q", b"", b"I,l5,l5"]), max_size=8),
    st.sampled_from([b"\r", b"\n", b"\r\n"]),
)
def test_feeding_in_one_write_or_byte_by_byte_is_the_same(commands, end):
    data = end.join(commands) + end
    answers = []
    for chunks in ([data], [bytes([b]) for b in data]):
        world = sim.World(VirtualClock())
        link = LinkEndpoint(world, world.add_robot("1"), processing=0.0)
        t = 0.0
        for chunk in chunks:
            link.feed(chunk, t)
            t += link.byte_time * len(chunk)  # a host writing back to back
        answers.append(link.take(float("inf")))
    assert answers[0] == answers[1]


def test_fault_times_of_a_standalone_url_count_from_opening_it():
    from khepera import Khepera3, LinkTimeout

    with Khepera3("kh3sim://standalone-mute?mute=1&start=0.6", timeout=0.2, deadman=None) as robot:
        assert robot.version().version == 3  # not muted yet: 0.6 s after opening, not after boot
        time.sleep(0.7)
        with pytest.raises(LinkTimeout):
            robot.version()
