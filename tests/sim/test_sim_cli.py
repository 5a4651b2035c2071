"""khepera-sim: address lines first on stdout, real pyserial paths, clean shutdown."""

from __future__ import annotations

import os
import select
import signal
import time
import tty

import pytest

from khepera import Khepera3, LinkTimeout
from tests.helpers import start_khepera_sim, stop_process


def test_pty_prints_one_line_per_robot_then_serves():
    process, robots = start_khepera_sim("--pty", "--robots", "3")
    try:
        assert [robot_id for robot_id, _ in robots] == ["1", "2", "3"]
        for _, path in robots:
            assert os.path.exists(path)
            with Khepera3(path) as robot:
                assert robot.version() == (3, 0)
    finally:
        stop_process(process)
    assert process.returncode == 0


def test_tcp_prints_socket_urls_and_sigint_stops_it():
    process, robots = start_khepera_sim("--tcp", "127.0.0.1:0", "--robots", "2")
    try:
        addresses = [address for _, address in robots]
        assert all(a.startswith("socket://127.0.0.1:") for a in addresses)
        assert len(set(addresses)) == 2
        with Khepera3(addresses[1]) as robot:
            assert robot.read_encoders() == (0, 0)
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=5)
        stop_process(process)
    assert process.returncode == 0


def test_fault_options_reach_the_robots():
    process, robots = start_khepera_sim("--tcp", "127.0.0.1:0", "--mute")
    try:
        with Khepera3(robots[0][1], timeout=0.3, deadman=None) as robot, pytest.raises(LinkTimeout):
            robot.version()
    finally:
        stop_process(process)


def test_fault_window_counts_from_the_emulators_start():
    """--start/--stop are seconds since khepera-sim started, not since the machine booted."""
    launched = time.monotonic()
    process, robots = start_khepera_sim("--pty", "--mute", "--start", "0.8", "--stop", "1.6")
    ready = time.monotonic()  # the emulator started between launched and ready
    port = robots[0][1]
    try:
        assert ready - launched < 0.7, "khepera-sim started too slowly for this test's windows"
        with Khepera3(port, timeout=0.3, deadman=None) as robot:
            assert robot.version() == (3, 0)  # before --start
            time.sleep(max(0.0, ready + 0.85 - time.monotonic()))
            with pytest.raises(LinkTimeout):
                robot.version()  # muted: between --start and --stop
        time.sleep(max(0.0, launched + 1.7 - time.monotonic()))
        with Khepera3(port, timeout=0.3, deadman=None) as robot:
            assert robot.version() == (3, 0)  # after --stop
    finally:
        stop_process(process)


def read_answer(fd: int, timeout: float = 1.0) -> bytes:
    """Bytes up to the next ``\\r\\n`` from ``fd``, or what came before ``timeout``."""
    out = b""
    deadline = time.monotonic() + timeout
    while not out.endswith(b"\r\n") and select.select([fd], [], [], max(0.0, deadline - time.monotonic()))[0]:
        out += os.read(fd, 100)
    return out


def test_parser_and_icrnl_options_reach_the_robots():
    process, robots = start_khepera_sim("--pty", "--parser", "kh3server", "--icrnl", "off")
    fd = os.open(robots[0][1], os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(fd)
        os.write(fd, b"B\r")
        assert read_answer(fd, 0.3) == b""  # a port left raw: a bare \r ends no command
        os.write(fd, b"\n")
        assert read_answer(fd) == b"b,3,0\r\n"
        os.write(fd, b"D,-5000,-5000\n")  # kh3server drops the '-'
        assert read_answer(fd) == b"d\r\n"
        time.sleep(0.3)
        os.write(fd, b"E\n")
        left, right = (int(v) for v in read_answer(fd).strip().split(b",")[1:])
        assert left > 4000 and right > 4000  # forward, not reverse
    finally:
        os.close(fd)
        stop_process(process)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tcp", "nowhere"], "--tcp expects HOST:PORT"),
        (["--pty", "--robots", "0"], "--robots must be at least 1"),
        (["--pty", "--drop", "2"], "fault drop is a probability"),
        (["--pty", "--obstacle", "1,2"], "--obstacle expects X,Y,R"),
    ],
)
def test_bad_arguments_are_named(args, message, capsys):
    from sim.cli import main

    assert main(args) == 2
    assert message in capsys.readouterr().err
