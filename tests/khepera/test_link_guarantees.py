"""khepera.Khepera3 against peers it does not control: real ttys, echoes, late answers, stalls, signals.

Real time, on fake peers (tests/khepera/fake_robot.py) with short timeouts; every test
here failed before the behaviour it names was built.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from khepera import FIRMWARE_BEFORE_3, FIRMWARE_FROM_3, Khepera3, LinkTimeout, ProtocolError
from tests.khepera.fake_robot import Answer, FakeRobot, kh3server

ROOT = Path(__file__).parent.parent.parent
TIMEOUT = 0.3


def scripted(script: dict[bytes, list[Answer]]):
    """Answers from ``script`` (command line → answers in turn, the last repeats), kh3server's otherwise."""

    def respond(line: bytes) -> Answer:
        answers = script.get(line)
        if not answers:
            return kh3server(line)
        return answers.pop(0) if len(answers) > 1 else answers[0]

    return respond


# --------------------------------------------------------------------------- line ends and echo


@pytest.mark.parametrize("icrnl", [True, False], ids=["cr-translated", "raw-tty"])
def test_the_default_line_end_ends_a_line_on_every_tty(icrnl):
    with FakeRobot(icrnl=icrnl) as fake, Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot:
        assert robot.version() == (3, 0)
        robot.set_speed(1000, 1000)
    assert fake.lines == [b"B", b"D,l1000,l1000", b"D,l0,l0"]


def test_a_cr_alone_never_ends_a_line_on_a_tty_without_cr_translation():
    # why the default is \n: kh3server's canonical tty, left raw by whoever used it before
    with FakeRobot(icrnl=False) as fake, Khepera3(fake.path, timeout=TIMEOUT, deadman=None, eol="\r") as robot:
        with pytest.raises(LinkTimeout, match=r"no answer to b'B\\r'"):
            robot.version()
        robot.close(stop=False)
        assert fake.lines == []
    with pytest.raises(ValueError, match="eol must be one of"):
        Khepera3("loop://", eol="\n\r")


@pytest.mark.parametrize("icrnl", [True, False], ids=["cr-translated", "raw-tty"])
def test_an_echo_of_the_command_is_skipped(icrnl, caplog):
    with FakeRobot(icrnl=icrnl, echo=True) as fake:
        with Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot:
            assert robot.version() == (3, 0)
            robot.set_speed(1000, -1000)
            assert robot.read_speed() == (0, 0)
            assert robot.raw_command("Q") == b"$"
        assert fake.lines[-1] == b"D,l0,l0"
    assert "could not stop" not in caplog.text  # the stop of close() was acknowledged too


# --------------------------------------------------------------------------- answers matched to their command


def test_a_late_answer_is_not_returned_by_the_next_call():
    # the first E is answered 0.1 s after its call gave up, while the next E waits for its answer:
    # before, that next call returned the stale answer
    script = {b"E": [(0.7, b"e,111,111\r\n"), b"e,222,222\r\n"]}
    with FakeRobot(scripted(script)) as fake, Khepera3(fake.path, timeout=0.6, retries=0, deadman=None) as robot:
        with pytest.raises(LinkTimeout):
            robot.read_speed()
        assert robot.read_speed() == (222, 222)
        assert fake.lines == [b"E", b"B", b"E"]  # resynchronised with B before asking again


def test_a_late_voltage_is_not_returned_as_the_temperature():
    script = {b"V,0": [(0.7, b"v,7,9000\r\n")], b"V,4": [b"v,31,5000\r\n"]}
    with FakeRobot(scripted(script)) as fake, Khepera3(fake.path, timeout=0.6, retries=0, deadman=None) as robot:
        with pytest.raises(LinkTimeout):
            robot.battery_reading("voltage")
        assert robot.battery_reading("temperature") == pytest.approx(31.5)  # the late v,7,9000 comes meanwhile
        assert fake.lines == [b"V,0", b"B", b"V,4"]


def test_a_late_rejection_is_skipped_while_resynchronising():
    script = {b"Q": [(0.7, b"$\r\n"), b"$\r\n"]}
    with FakeRobot(scripted(script)) as fake, Khepera3(fake.path, timeout=0.6, retries=0, deadman=None) as robot:
        with pytest.raises(LinkTimeout):
            robot.raw_command("Q")
        assert robot.raw_command("Q") == b"$"
        assert fake.lines == [b"Q", b"B", b"Q"]  # the late $ came before b: skipped, B was enough


def test_a_stop_is_sent_even_when_the_link_cannot_be_resynchronised():
    mute = {letter: [None] for letter in (b"B", b"E", b"R", b"N", b"O", b"D,l1000,l1000", b"D,l0,l0")}
    with FakeRobot(scripted(mute)) as fake, Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot:
        with pytest.raises(LinkTimeout):
            robot.set_speed(1000, 1000)
        started = time.monotonic()
        with pytest.raises(LinkTimeout, match="the stop was sent, unconfirmed"):
            robot.stop()
        assert time.monotonic() - started < TIMEOUT + 0.05
        lines = fake.wait_for(7)  # three D attempts, three resynchronising queries, the stop
        assert lines[:3] == [b"D,l1000,l1000"] * 3 and lines[-1] == b"D,l0,l0", lines
        with pytest.raises(LinkTimeout, match="the command was not sent"):
            robot.set_speed(2000, 2000)
        robot.close(stop=False)
    assert b"D,l2000,l2000" not in fake.lines


def test_a_link_owing_every_resynchronising_answer_recovers_when_the_robot_answers_again():
    silent = threading.Event()
    silent.set()

    def respond(line: bytes) -> Answer:
        return None if silent.is_set() else kh3server(line)

    with FakeRobot(respond) as fake, Khepera3(fake.path, timeout=0.1, retries=0, deadman=None) as robot:
        for _ in range(7):  # each failed call leaves its query's answer owed: B, E, R, N, O, then none is free
            with pytest.raises(LinkTimeout):
                robot.read_speed()
        silent.clear()
        assert robot.read_speed() == (0, 0)
        assert {b"B", b"E", b"R", b"N", b"O"} <= set(fake.lines)
        robot.close(stop=False)


# --------------------------------------------------------------------------- the Braitenberg mode


def test_leaving_the_braitenberg_mode_takes_a2_before_any_other_motion():
    # kh3server leaves the mode only on A,2: a D inside it is overwritten 20 ms later, an A,0 nests
    with FakeRobot() as fake, Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot:
        robot.braitenberg(0)
        robot.stop()
        robot.braitenberg(1)
        robot.braitenberg(0)
        robot.set_speed(1000, 1000)
        robot.braitenberg(0)
        robot.reset_motors()
        robot.set_speed(0, 0)
    assert fake.lines == [
        *(b"A,0", b"A,2", b"D,l0,l0"),
        *(b"A,1", b"A,2", b"A,0", b"A,2", b"D,l1000,l1000"),
        *(b"A,0", b"A,2", b"M", b"D,l0,l0"),
        b"D,l0,l0",  # close()
    ]


def test_a_braitenberg_mode_whose_answer_was_lost_is_still_left_by_stop():
    with FakeRobot(scripted({b"A,0": [None]})) as fake, Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot:
        with pytest.raises(LinkTimeout):
            robot.braitenberg(0)
        robot.stop()
        robot.close(stop=False)
    assert fake.lines == [b"A,0", b"B", b"A,2", b"D,l0,l0"]  # B: the a owed to A,0 might still come


# --------------------------------------------------------------------------- the unit profile


def test_the_profile_needs_two_agreeing_version_answers():
    script = {b"B": [b"b,2,0\r\n", b"b,3,0\r\n", b"b,3,0\r\n", b"b,2,0\r\n", b"b,3,0\r\n"]}
    with FakeRobot(scripted(script)) as fake, Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot:
        assert robot.profile is FIRMWARE_FROM_3  # one garbled digit no longer makes it the old firmware
        assert robot.version() == (3, 0)  # a later b,2,0 is garbled: retried, the profile stays
        assert robot.profile is FIRMWARE_FROM_3
        assert fake.lines.count(b"B") == 5


def test_version_answers_that_never_agree_are_a_protocol_error():
    script = {b"B": [b"b,2,0\r\n", b"b,3,0\r\n", b"b,4,0\r\n"]}
    with (
        FakeRobot(scripted(script)) as fake,
        Khepera3(fake.path, timeout=TIMEOUT, deadman=None) as robot,
        pytest.raises(ProtocolError, match=r"3 answers to 'B' disagree \(2.0, 3.0, 4.0\)"),
    ):
        robot.profile  # noqa: B018
    with FakeRobot(scripted(script)) as fake, Khepera3(fake.path, profile=FIRMWARE_BEFORE_3, deadman=None) as robot:
        assert robot.profile is FIRMWARE_BEFORE_3  # fixed by the caller: no B read
        assert b"B" not in fake.lines


# --------------------------------------------------------------------------- every call within its timeout


def fill(fd: int) -> None:
    """Write to ``fd`` until the tty takes no more, even after the kernel had time to move its buffers."""
    full = 0
    while full < 3:
        try:
            os.write(fd, b"x" * 4096)
            full = 0
        except BlockingIOError:
            full += 1
            time.sleep(0.02)


def test_a_write_the_peer_does_not_read_raises_within_the_timeout():
    master, slave = os.openpty()  # nobody reads the master: the tty's buffer fills up
    try:
        robot = Khepera3(os.ttyname(slave), timeout=TIMEOUT, deadman=None)
        filler = os.open(os.ttyname(slave), os.O_WRONLY | os.O_NONBLOCK | os.O_NOCTTY)
        fill(filler)
        outcome: list[BaseException] = []

        def call() -> None:
            try:
                robot.set_speed(1000, 1000)
            except BaseException as error:
                outcome.append(error)

        started = time.monotonic()
        caller = threading.Thread(target=call, daemon=True)
        caller.start()
        caller.join(TIMEOUT + 1.0)
        elapsed = time.monotonic() - started
        assert not caller.is_alive(), "the write hung"
        assert isinstance(outcome[0], LinkTimeout) and "the link takes no bytes" in str(outcome[0])
        assert elapsed < TIMEOUT + 0.1
        robot.close(stop=False)
        os.close(filler)
    finally:
        os.close(master)  # also frees a hung write, so that a failing run ends
        os.close(slave)


@pytest.fixture
def full_listener():
    """A TCP port on 127.0.0.1 that listens but whose backlog is full: a connection to it hangs."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(0)
    queued = []
    for _ in range(8):
        client = socket.socket()
        client.settimeout(0.2)
        try:
            client.connect(listener.getsockname())
        except TimeoutError:
            client.close()
            break
        queued.append(client)
    else:
        pytest.skip("the backlog of a listening socket never filled up on this system")
    yield listener
    for client in queued:
        client.close()
    listener.close()


def test_opening_a_socket_that_never_connects_raises_within_the_timeout(full_listener):
    host, port = full_listener.getsockname()
    started = time.monotonic()
    with pytest.raises(LinkTimeout, match=f"port 'socket://{host}:{port}' did not open within 0.3 s"):
        Khepera3(f"socket://{host}:{port}", timeout=TIMEOUT)
    assert time.monotonic() - started < TIMEOUT + 0.1  # pyserial alone waits 5 s


def test_a_socket_that_connects_after_the_driver_gave_up_is_closed(full_listener):
    host, port = full_listener.getsockname()
    with pytest.raises(LinkTimeout):
        Khepera3(f"socket://{host}:{port}", timeout=0.1)
    full_listener.accept()[0].close()  # room in the backlog: the kernel's next SYN (after ~1 s) gets in
    full_listener.settimeout(3.0)
    late, _ = full_listener.accept()
    late.settimeout(3.0)
    assert late.recv(16) == b""  # the helper thread closed the port it opened too late
    late.close()


def test_a_call_waiting_for_the_command_in_flight_still_ends_within_its_timeout():
    script = {b"E": [(0.25, b"e,1,1\r\n"), (0.25, b"e,2,2\r\n")]}
    with FakeRobot(scripted(script)) as fake, Khepera3(fake.path, timeout=TIMEOUT, retries=0, deadman=None) as robot:
        first = threading.Thread(target=robot.read_speed)
        first.start()
        time.sleep(0.1)  # the first E is in flight until its answer at 0.25 s
        started = time.monotonic()
        with pytest.raises(LinkTimeout):
            robot.read_speed()  # waited 0.15 s for the first: 0.15 s left for an answer that takes 0.25 s
        assert time.monotonic() - started < TIMEOUT + 0.05
        first.join()


# --------------------------------------------------------------------------- leaving the process

CHILD = """
import signal, sys, time
from khepera import Khepera3
# the dispositions a shell gives a program it starts: the suite may itself run under nohup, whose
# ignored SIGHUP a child inherits (the driver then rightly leaves it ignored)
signal.signal(signal.SIGHUP, signal.SIG_DFL)
signal.signal(signal.SIGTERM, signal.SIG_DFL)
{before}
robot = Khepera3(sys.argv[1], deadman=None, timeout=0.5)
robot.set_speed(1000, 1000)
print("ready", flush=True)
{after}
"""


def run_child(fake: FakeRobot, *, before: str = "", after: str = "", send: int | None = None) -> int:
    """Run a driver in a child process on ``fake``; return its exit status."""
    code = CHILD.format(before=before, after=after)
    child = subprocess.Popen(
        [sys.executable, "-c", code, fake.path], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert child.stdout is not None
    assert child.stdout.readline() == "ready\n", child.communicate()[1]
    if send is not None:
        child.send_signal(send)
    try:
        _, errors = child.communicate(timeout=10)
    finally:
        child.kill()
        child.communicate()  # reaped and its pipes closed, whatever happened
    assert "Traceback" not in errors or "RuntimeError: controller crashed" in errors, errors
    return child.returncode


@pytest.mark.parametrize(
    "after", ["pass", "raise RuntimeError('controller crashed')", "sys.exit(0)"], ids=["end", "exception", "exit"]
)
def test_a_driver_left_open_stops_the_robot_at_interpreter_exit(after):
    with FakeRobot() as fake:
        run_child(fake, after=after)
        assert fake.wait_for(2) == [b"D,l1000,l1000", b"D,l0,l0"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_termination_signal_stops_the_robot_then_ends_the_process(signum):
    with FakeRobot() as fake:
        assert run_child(fake, after="time.sleep(30)", send=signum) == -signum
        assert fake.wait_for(2) == [b"D,l1000,l1000", b"D,l0,l0"]


def test_a_handler_of_the_callers_own_is_left_alone():
    before = "signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(3))"
    after = "assert signal.getsignal(signal.SIGTERM).__name__ == '<lambda>'\ntime.sleep(30)"
    with FakeRobot() as fake:
        assert run_child(fake, before=before, after=after, send=signal.SIGTERM) == 3
        # the caller's handler ran; it exited through sys.exit, so the exit hook stopped the robot
        assert fake.wait_for(2) == [b"D,l1000,l1000", b"D,l0,l0"]


def test_a_caller_who_ignores_a_signal_keeps_it_ignored():
    before = "signal.signal(signal.SIGHUP, signal.SIG_IGN)"
    after = "assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN\nprint('ignored', flush=True)\ntime.sleep(30)"
    with FakeRobot() as fake:
        code = CHILD.format(before=before, after=after)
        child = subprocess.Popen([sys.executable, "-c", code, fake.path], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None
        assert child.stdout.readline() == "ready\n"
        assert child.stdout.readline() == "ignored\n"
        child.send_signal(signal.SIGHUP)
        time.sleep(0.2)
        assert child.poll() is None  # still running, still driving: the caller asked for that
        child.terminate()
        assert child.wait(timeout=10) == -signal.SIGTERM
        child.stdout.close()
        assert fake.wait_for(2) == [b"D,l1000,l1000", b"D,l0,l0"]
