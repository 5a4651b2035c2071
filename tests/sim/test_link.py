"""The emulated serial line as a UART, not a pipe: bounded buffers, floods, whole answers, physics
that does not wait for a command, and the pty and TCP exposures under a host that stops reading."""

from __future__ import annotations

import errno
import fcntl
import math
import os
import random
import select
import socket
import struct
import termios
import time
import tty

import pytest

import sim
from khepera import RealClock, VirtualClock
from sim import world as world_module
from sim.link import RX_BACKLOG, TX_BUFFER, LinkEndpoint
from sim.rules import MAX_LINE
from sim.servers import WORLD_TICK, PtyServer, RobotServer, TcpServer

RULES = ["strict", "kh3server"]


def endpoint(rules: str = "strict", **options) -> LinkEndpoint:
    world = sim.World(VirtualClock())
    return LinkEndpoint(world, world.add_robot("1", rules=rules), **options)


# --------------------------------------------------------------------------- bounded buffers


@pytest.mark.parametrize("rules", RULES)
def test_a_host_that_does_not_read_loses_answers_and_the_robot_keeps_executing(rules):
    link = endpoint(rules)
    t = 0.0
    for _ in range(200):  # ~75-byte answers, never read
        link.feed(b"N\n", t)
        t += 0.01
    assert link.pending_output <= TX_BUFFER
    assert link.output_dropped > 0
    link.feed(b"D,l1000,l1000\n", t)
    assert [w.setpoint for w in link.robot.firmware.wheels] == [1000, 1000]  # executed all the same


@pytest.mark.parametrize("rules", RULES)
def test_a_flood_of_random_bytes_keeps_buffers_bounded_and_the_robot_answers_right_after(rules):
    link = endpoint(rules)
    link.feed(random.Random(1).randbytes(2_000_000), 0.0)
    assert link.input_dropped >= 2_000_000 - RX_BACKLOG
    assert link.buffered_input <= MAX_LINE + 1 and link.pending_output <= TX_BUFFER
    link.take(1.0)  # the host reads what has come
    link.feed(b"\nB\n", 1.0)
    assert link.take(1.0 + 12 * link.byte_time).endswith(b"b,3,0\r\n")  # its byte time, not the flood's


@pytest.mark.parametrize("rules", RULES)
def test_a_flood_without_a_line_end_leaves_the_robot_deaf_for_the_backlogs_byte_time_only(rules):
    link = endpoint(rules)
    link.feed(b"x" * 1_000_000, 0.0)
    assert link.buffered_input <= MAX_LINE + 1
    deaf = RX_BACKLOG * link.byte_time  # 0.36 s at 115200 baud
    link.feed(b"\n", deaf)
    link.feed(b"B\n", deaf + 0.01)
    assert link.take(deaf + 0.02) == b"$\r\nb,3,0\r\n"  # the long line is refused, then B answered


def test_answers_are_handed_over_whole():
    link = endpoint()
    link.feed(b"B\n", 0.0)
    last_byte = link.next_flush()
    assert last_byte == pytest.approx((2 + 7) * link.byte_time)
    assert link.take_answers(last_byte - link.byte_time) == []  # the \n is not there yet
    assert link.take_answers(last_byte) == [b"b,3,0\r\n"]


# --------------------------------------------------------------------------- physics after idle


def drive_four_robots(world: sim.World) -> list[sim.EmulatedRobot]:
    robots = [world.add_robot(str(i), y=i * 0.5) for i in range(4)]
    lines = [b"D,l20000,l20000", b"D,l20000,l10000", b"L,l-5000,l9000", b"F,l9000,l9000"]
    for robot, line in zip(robots, lines, strict=True):
        robot.firmware.handle(line)
    return robots


def count_steps(monkeypatch) -> list[float]:
    steps: list[float] = []
    original = sim.World._step

    def counting(self, dt):
        steps.append(dt)
        original(self, dt)

    monkeypatch.setattr(sim.World, "_step", counting)
    return steps


@pytest.mark.parametrize("idle", [60.0, 240.0])
def test_the_first_answer_after_an_idle_spell_costs_no_catching_up(monkeypatch, idle):
    world = sim.World(VirtualClock())
    robots = drive_four_robots(world)
    world.clock.advance(5.0)
    world.sync()
    steps = count_steps(monkeypatch)
    world.clock.advance(idle)
    assert robots[0].firmware.handle(b"B") == b"b,3,0\r\n"
    assert len(steps) <= 10  # before: idle / 5 ms = 12000 or 48000 steps


def test_one_long_step_lands_where_many_short_ones_do(monkeypatch):
    poses = []
    for long_gap in (world_module.LONG_GAP, math.inf):
        monkeypatch.setattr(world_module, "LONG_GAP", long_gap)
        world = sim.World(VirtualClock())
        robots = drive_four_robots(world)
        world.clock.advance(7.0)
        world.sync()
        poses.append([(r.pose.x, r.pose.y, r.pose.theta, r.firmware.wheels[0].position) for r in robots])
        poses[-1].append(robots[0].firmware.used_mah)
    for fast, slow in zip(*poses, strict=True):
        assert fast == pytest.approx(slow, abs=1e-6)


def test_a_fault_starting_in_the_gap_is_not_jumped_over():
    world = sim.World(VirtualClock())
    robot = world.add_robot("1")
    robot.firmware.handle(b"D,l21872,l21872")  # 0.1 m/s
    world.clock.advance(2.0)
    world.sync()
    robot.faults = sim.FaultPlan(blocked="both", start=100.0)
    x = robot.pose.x
    world.clock.advance(200.0)
    world.sync()
    assert robot.pose.x - x == pytest.approx(0.1 * 98.0, rel=1e-3)  # stopped at 100 s


# --------------------------------------------------------------------------- pty and TCP servers


def serve(kind: str, **options) -> tuple[RobotServer, sim.World]:
    world = sim.World(RealClock())
    robot = world.add_robot("1")
    settings = {"baudrate": 4_000_000, "processing": 0.0, "seed": 0, **options}
    if kind == "pty":
        server: RobotServer = PtyServer(world, robot, **settings)
    else:
        server = TcpServer(world, robot, "127.0.0.1", 0, **settings)
    server.start()
    return server, world


def open_host(server: RobotServer):
    """The host's end: a raw pty slave fd, or a connected socket; returns (fd, closer)."""
    if isinstance(server, PtyServer):
        fd = os.open(server.address, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        return fd, lambda: os.close(fd)
    host, port = server.address.removeprefix("socket://").rsplit(":", 1)
    client = socket.socket()
    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # commands go out at once, as from a serial port
    client.connect((host, int(port)))
    return client.fileno(), client.close


@pytest.mark.parametrize("kind", ["pty", "tcp"])
def test_each_answer_is_written_in_one_piece(kind, monkeypatch):
    server, _ = serve(kind, baudrate=115200)
    fd, close = open_host(server)
    writes: list[bytes] = []
    real_write = os.write

    def recording(target: int, data: bytes) -> int:
        if target != fd:
            writes.append(bytes(data))
        return real_write(target, data)

    monkeypatch.setattr(os, "write", recording)
    try:
        for _ in range(20):
            os.write(fd, b"B\n")
            assert select.select([fd], [], [], 2.0)[0]
            assert os.read(fd, 100) == b"b,3,0\r\n"
    finally:
        close()
        server.stop()
    assert writes == [b"b,3,0\r\n"] * 20  # before: b"b,3,0\r", then b"\n" a byte time later


def wait_for(condition, seconds: float = 2.0) -> bool:
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)
    return condition()


def test_a_pty_never_blocks_on_a_host_that_does_not_read():
    server, world = serve("pty")
    fd, close = open_host(server)
    try:
        deadline = time.monotonic() + 5.0
        while server.output_dropped == 0 and time.monotonic() < deadline:
            os.write(fd, b"N\n" * 8)  # ~600 bytes of answers, never read
            time.sleep(0.002)
        assert server.output_dropped > 0
        os.write(fd, b"D,l1000,l1000\n")
        wheels = world.robot("1").firmware.wheels
        assert wait_for(lambda: wheels[0].setpoint == 1000)  # before: the server hung in write() at ~20 KiB
    finally:
        close()
        server.stop()


def test_tcp_loses_answers_whole_when_the_kernel_holds_too_many(monkeypatch):
    """The kernel's socket buffers hold MBs for a host that does not read: the limit is tested, not reached."""
    monkeypatch.setattr(TcpServer, "_room", lambda self, fd: 0)
    server, world = serve("tcp")
    fd, close = open_host(server)
    try:
        os.write(fd, b"B\nD,l1000,l1000\n")
        wheels = world.robot("1").firmware.wheels
        assert wait_for(lambda: wheels[0].setpoint == 1000 and server.output_dropped == len(b"b,3,0\r\nd\r\n"))
    finally:
        close()
        server.stop()


def test_a_pty_flood_leaves_the_emulator_bounded_and_answering():
    server, _ = serve("pty", baudrate=115200)
    fd, close = open_host(server)
    try:
        flood = random.Random(2).randbytes(1_000_000)
        for start in range(0, len(flood), 65536):
            os.write(fd, flood[start : start + 65536])  # the server reads as fast as the host writes
        link = server.link
        assert link.input_dropped > 900_000
        assert link.buffered_input <= MAX_LINE + 1 and link.pending_output <= TX_BUFFER
        time.sleep(RX_BACKLOG * link.byte_time + 0.1)  # the backlog's byte time
        termios.tcflush(fd, termios.TCIFLUSH)  # the host drops the answers to the garbage
        os.write(fd, b"\nB\n")
        answer = b""
        while not answer.endswith(b"b,3,0\r\n") and select.select([fd], [], [], 1.0)[0]:
            answer += os.read(fd, 100)
        assert answer.endswith(b"b,3,0\r\n")  # before: deaf for the flood's 87 s of byte time
    finally:
        close()
        server.stop()


def test_the_world_moves_on_its_own_while_the_host_is_quiet():
    server, world = serve("pty")
    fd, close = open_host(server)
    try:
        os.write(fd, b"D,l20000,l20000\n")
        time.sleep(0.1)
        commanded = world.time
        time.sleep(0.5)
        assert world.time - commanded > 0.5 - 2 * WORLD_TICK  # before: integrated only at the next command
    finally:
        close()
        server.stop()


def test_a_pty_cannot_take_the_modem_line_ioctls_that_dotnet_sends():
    """Linux's pty driver has no modem lines: setting DTR (TIOCMBIS) fails with ENOTTY (docs/protocol.md §1)."""
    server, _ = serve("pty")
    fd, close = open_host(server)
    try:
        with pytest.raises(OSError) as error:
            fcntl.ioctl(fd, termios.TIOCMBIS, struct.pack("I", termios.TIOCM_DTR))
        assert error.value.errno == errno.ENOTTY
    finally:
        close()
        server.stop()
