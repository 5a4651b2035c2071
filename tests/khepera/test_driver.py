"""khepera.Khepera3 against the emulator on a virtual clock: answers, faults, dead-man."""

from __future__ import annotations

import gc
import time

import pytest
import serial

import sim
from khepera import (
    Battery,
    CommandRejected,
    Khepera3,
    LinkClosed,
    LinkTimeout,
    ProtocolError,
    protocol,
    stop_robot,
)
from tests.helpers import open_robot


def advance(world: sim.World, seconds: float) -> None:
    world.clock.advance(seconds)
    world.sync()


def assert_fields(reading, kind, field_type):
    """``reading`` is exactly a ``kind`` whose every field is exactly a ``field_type``."""
    assert type(reading) is kind, type(reading)
    for name, value in zip(kind._fields, reading, strict=True):
        assert type(value) is field_type, (kind.__name__, name, value)


def test_reads_are_typed(robot):
    version = robot.version()
    assert_fields(version, protocol.Version, int)
    assert version == (3, 0)
    for pair in (robot.read_speed(), robot.read_encoders()):
        assert_fields(pair, protocol.WheelPair, int)
        assert pair == (0, 0)
    for infrared in (robot.proximity(), robot.ambient()):
        assert_fields(infrared, protocol.InfraRed, int)
        assert infrared._fields == (*protocol.IR_SENSOR_NAMES, "timestamp")
    ultrasound = robot.ultrasound(3)
    assert type(ultrasound) is protocol.Ultrasound
    assert type(ultrasound.sensor) is int and ultrasound.sensor == 3
    assert type(ultrasound.echoes) is tuple and type(ultrasound.noise) is int  # echoes: test_echoes_are_typed
    battery = robot.battery()
    assert_fields(battery, Battery, float)
    assert battery.voltage == pytest.approx(7.9, abs=0.01)
    assert type(robot.battery_reading("relative_capacity")) is float
    v, omega = robot.read_velocity()
    assert type(v) is float and type(omega) is float
    with pytest.raises(ValueError, match="unknown battery reading 'volts'"):
        robot.battery_reading("volts")


def test_echoes_are_typed(world, robot):
    world.add_obstacle(1.0, 0.0, 0.05)
    echoes = robot.ultrasound(3).echoes
    assert len(echoes) >= 1
    for echo in echoes:
        assert_fields(echo, protocol.Echo, int)


def test_set_velocity_moves_the_robot_as_commanded(world, robot):
    sent = robot.set_velocity(0.1, 0.0)
    assert sent.left == sent.right == round(0.1 * 218720)
    for _ in range(50):  # 1 s, feeding the dead-man every 20 ms
        advance(world, 0.02)
        robot.set_velocity(0.1, 0.0)
    pose = world.robot("1").pose
    assert pose.x == pytest.approx(0.1 * 1.0 - 0.1 * 0.03, abs=3e-3)  # minus the motor lag
    v, omega = robot.read_velocity()
    assert v == pytest.approx(0.1, abs=1e-3) and omega == pytest.approx(0.0, abs=1e-3)


def test_old_firmware_changes_the_units(world):
    with open_robot(world, "old", query="firmware=2.1") as old:
        assert old.profile.name == "firmware < 3.0"
        assert old.set_velocity(0.1, 0.0).left == round(0.1 * 144010)


def test_a_mute_robot_times_out_within_the_timeout(world, robot):
    world.robot("1").faults = sim.FaultPlan(mute=True)
    start = robot.clock.now()
    with pytest.raises(LinkTimeout, match="no answer to b'E\\\\n' within 1 s \\(3 attempt") as info:
        robot.read_speed()
    assert isinstance(info.value, TimeoutError)
    assert robot.clock.now() - start <= 1.0 + 0.02


def test_a_late_answer_is_picked_up_by_the_retry(world, robot):
    # 0.4 s is later than one attempt (1 s / 3); the retry arrives while the robot is busy,
    # is discarded, and the retry reads the late answer: the call still ends within 1 s
    world.robot("1").faults = sim.FaultPlan(delay=0.4)
    start = robot.clock.now()
    assert robot.read_speed() == (0, 0)
    assert 0.4 <= robot.clock.now() - start < 1.0


def test_an_answer_later_than_the_timeout_is_a_timeout(world, robot):
    world.robot("1").faults = sim.FaultPlan(delay=1.5)
    with pytest.raises(LinkTimeout):
        robot.read_speed()


def test_non_idempotent_write_waits_the_whole_timeout(world, robot):
    world.robot("1").faults = sim.FaultPlan(delay=0.5)
    robot.configure(1, 2)  # one attempt, 1 s budget: the 0.5 s late answer arrives in time
    assert world.robot("1").firmware.config[1] == 2


def test_corrupted_answers_are_retried_for_reads(world, robot):
    world.robot("1").faults = sim.FaultPlan(corrupt=0.05)
    successes = errors = 0
    for _ in range(40):
        try:
            robot.read_encoders()
            successes += 1
        except (ProtocolError, LinkTimeout):
            errors += 1
    assert successes > 30  # three attempts make most reads succeed
    world.robot("1").faults = sim.FaultPlan()
    assert robot.read_encoders() == (0, 0)


def test_garbage_never_escapes_as_a_bare_exception(world, robot):
    world.robot("1").faults = sim.FaultPlan(corrupt=1.0)
    for call in (robot.version, robot.read_speed, robot.proximity, lambda: robot.ultrasound(1), robot.stop):
        with pytest.raises((ProtocolError, LinkTimeout, CommandRejected)):
            call()


def test_dropped_bytes_end_in_named_errors_not_hangs(world, robot):
    world.robot("1").faults = sim.FaultPlan(drop=1.0)
    with pytest.raises(LinkTimeout):
        robot.set_speed(1000, 1000)


def test_disconnect_is_link_closed(world, robot):
    world.robot("1").faults = sim.FaultPlan(disconnect=True)
    with pytest.raises(LinkClosed, match="robot 1: link lost"):
        robot.read_speed()


def test_dead_man_on_a_dead_link_says_so_once_and_keeps_trying(world, robot, caplog):
    """A trial: a link lost while the pairing check turned a robot printed 17 pairs of dead-man lines
    in 0.8 s, one every tick, ahead of the refusal that mattered."""
    robot.set_velocity(0.0, 0.8)
    world.robot("1").faults = sim.FaultPlan(mute=True)
    with caplog.at_level("WARNING", logger="khepera.driver"):
        advance(world, 2.0)
    tries = [r.getMessage() for r in caplog.records if "dead-man" in r.getMessage()]
    assert robot.deadman_stops > 3  # it kept trying
    assert len(tries) == 2 and "stopping the motors" in tries[0] and "(trying again, said once)" in tries[1], tries


def test_dead_man_stops_a_robot_whose_host_went_silent(world, robot):
    robot.set_velocity(0.1, 0.0)
    advance(world, 0.25)
    assert robot.deadman_stops == 0
    assert world.robot("1").firmware.wheels[0].setpoint > 0
    advance(world, 0.1)
    assert robot.deadman_stops == 1
    assert world.robot("1").firmware.wheels[0].setpoint == 0
    advance(world, 1.0)
    assert robot.deadman_stops == 1  # once stopped, it stays quiet


def setpoints(world: sim.World, robot_id: str = "1") -> list[float]:
    return [w.setpoint for w in world.robot(robot_id).firmware.wheels]


def test_dead_man_stops_a_set_point_whose_answer_was_lost(world, robot):
    # the firmware executes the command, the answer is lost: the dead-man must still cover it
    robot.profile  # noqa: B018  (read before the answers are lost)
    world.robot("1").faults = sim.FaultPlan(drop=1.0)
    with pytest.raises(LinkTimeout):
        robot.set_velocity(0.1, 0.0)
    assert setpoints(world)[0] > 0
    world.robot("1").faults = sim.FaultPlan()
    advance(world, 0.35)
    assert robot.deadman_stops == 1
    assert setpoints(world) == [0, 0]


def test_dead_man_stops_the_braitenberg_mode(world, robot):
    robot.braitenberg(0)
    firmware = world.robot("1").firmware
    advance(world, 0.2)
    robot.keep_moving()  # the caller is alive: the mode goes on
    advance(world, 0.2)
    assert firmware.braitenberg and robot.deadman_stops == 0
    advance(world, 0.2)
    assert robot.deadman_stops == 1
    assert not firmware.braitenberg and setpoints(world) == [0, 0]


@pytest.mark.parametrize("profile", [True, False], ids=["F", "P"])
def test_dead_man_covers_position_moves_unless_kept_moving(world, robot, profile):
    robot.move_to(20000, 20000, profile=profile)
    for _ in range(5):
        advance(world, 0.1)
        robot.keep_moving()
    assert robot.deadman_stops == 0 and world.robot("1").firmware.wheels[0].mode != "speed"
    advance(world, 0.35)
    assert robot.deadman_stops == 1
    assert [w.mode for w in world.robot("1").firmware.wheels] == ["speed", "speed"]
    assert setpoints(world) == [0, 0]


def test_dead_man_covers_open_loop(world, robot):
    robot.set_open_loop(5000, 5000)
    advance(world, 0.35)
    assert robot.deadman_stops == 1 and setpoints(world) == [0, 0]


def test_a_driver_dropped_while_open_stops_the_robot(world):
    robot = open_robot(world)
    robot.set_velocity(0.1, 0.0)
    del robot  # no close(), no with: the finaliser stops the motors
    gc.collect()
    assert setpoints(world) == [0, 0]


def test_dead_man_can_be_switched_off(world):
    with open_robot(world, deadman=None) as robot:
        robot.set_velocity(0.1, 0.0)
        advance(world, 2.0)
        assert world.robot("1").firmware.wheels[0].setpoint > 0


def test_leaving_the_context_stops_the_motors_even_on_exceptions(world):
    with pytest.raises(RuntimeError), open_robot(world, deadman=None) as robot:
        robot.set_velocity(0.1, 0.2)
        raise RuntimeError("controller crashed")
    assert [w.setpoint for w in world.robot("1").firmware.wheels] == [0, 0]
    assert robot.closed
    with pytest.raises(LinkClosed, match="driver is closed"):
        robot.read_speed()
    robot.close()  # idempotent


def test_driver_takes_an_open_serial_object_and_leaves_it_open(world):
    port = serial.serial_for_url(f"kh3sim://9?world={world.name}")
    with Khepera3(port, clock=port.link_clock) as robot:
        robot.set_speed(1000, 1000)
    assert port.is_open
    assert [w.setpoint for w in world.robot("9").firmware.wheels] == [0, 0]


def test_unknown_port_is_link_closed_naming_it():
    with pytest.raises(LinkClosed, match="cannot open port '/dev/does-not-exist'"):
        Khepera3("/dev/does-not-exist")


def test_bad_driver_arguments():
    with pytest.raises(ValueError, match="timeout must be > 0"):
        Khepera3("loop://", timeout=0)
    with pytest.raises(ValueError, match="deadman must be > 0"):
        Khepera3("loop://", deadman=0)


def test_a_loopback_echo_is_skipped_and_ends_in_a_timeout_not_a_hang():
    # loop:// echoes the command and never answers: the echo is not mistaken for a garbled answer
    start = time.monotonic()
    with Khepera3("loop://", timeout=0.2, deadman=None) as robot, pytest.raises(LinkTimeout, match="'d'"):
        robot.set_speed(100, 100)
    assert time.monotonic() - start < 0.2 + 0.2 + 0.1  # the call, then the unconfirmed stop of close()


@pytest.mark.parametrize("icrnl", ["1", "0"], ids=["cr-translated", "raw-tty"])
@pytest.mark.parametrize("rules", ["strict", "kh3server"])
def test_every_command_works_under_both_rule_sets_and_tty_settings(world, rules, icrnl):
    pytest.importorskip("sim.rules", reason="needs the emulator's parser rule sets (issue 11, emulator side)")
    with open_robot(world, query=f"parser={rules}&icrnl={icrnl}", deadman=None) as robot:
        assert robot.version() == (3, 0) and robot.profile.name == "firmware >= 3.0"
        robot.set_velocity(0.05, 0.0)
        robot.set_encoders(1000, -1000)
        assert robot.read_encoders() == (1000, -1000)
        robot.reset_encoders()
        robot.read_speed(), robot.proximity(), robot.ambient(), robot.ultrasound(3), robot.battery()
        robot.configure(0, 31)
        robot.set_pid(0, 620, 10, 3)
        robot.set_speed_profile(15000, 10)
        robot.set_led(0, 1)
        robot.move_to(-500, -500)
        robot.set_open_loop(-3000, 3000)
        firmware = world.robot("1").firmware
        robot.braitenberg(0)
        robot.braitenberg(1)  # kh3server would nest a second A,0: one A,2 would leave only one level
        robot.stop()
        assert not firmware.braitenberg and [w.setpoint for w in firmware.wheels] == [0, 0]
        robot.braitenberg(0)
        robot.reset_motors()  # strict answers $ to M inside the mode
        assert not firmware.braitenberg
        robot.reset_timestamp()
        assert robot.raw_command("Q") == b"$"


def test_rejected_command(world, robot):
    world.robot("1").firmware._handlers.pop("Z")  # a firmware without Z answers '$'
    with pytest.raises(CommandRejected, match="rejected command 'Z'"):
        robot.reset_timestamp()


def test_a_port_another_program_holds_is_refused_at_open():
    """A second bridge on the ptys a run was driving opened every port and turned the robots in its
    pairing check until pyserial's 'multiple access on port?' (a newcomer's trial): the run had 11
    link failures. A port is held exclusively now, and given back on close."""
    from tests.helpers import start_khepera_sim, stop_process

    process, lines = start_khepera_sim("--pty")
    port = lines[0][1]
    try:
        with Khepera3(port, deadman=None) as first:
            with pytest.raises(LinkClosed, match="is in use by another program"):
                Khepera3(port, deadman=None)
            assert first.version().version == 3  # the first is untouched
            # but the emergency stop reaches the robot whatever holds its port (a hung bridge, an agent),
            # and says that something holds it, which may drive the robot again
            first.set_velocity(0.05, 0.0)
            assert stop_robot(port) is True
            time.sleep(0.3)
            assert first.read_speed() == (0, 0)
        with Khepera3(port, deadman=None) as again:  # closed: free again
            assert again.version().version == 3
        assert stop_robot(port) is False  # nothing holds it
    finally:
        stop_process(process)
