"""Benchmark: the first answer after an idle spell, with 1 and 4 emulated robots.

A robot's answer after any quiet time should cost its byte time, not the physics of the
quiet time. Two measurements:

* integration cost, on a virtual clock (idle 0, 60 and 240 s, simulated): the robots drive
  (straight, turning, open loop, a finished position move), the clock jumps by the idle
  time, then ``B`` goes through a :class:`sim.LinkEndpoint`; the figure is the wall time of
  that exchange. ``catch-up`` is the same with the one-step integration of settled gaps
  disabled, i.e. physics stepped every 5 ms as before;
* a short real-time check: ``khepera-sim --pty --robots N``, the robots set driving, a real
  idle spell, then ``B`` to every robot by raw ``os.write``/``os.read``; the figure is the
  slowest robot's latency from the write to the whole answer, against its byte time
  (9 bytes at 115200 baud = 0.78 ms).

Usage: python bench/bench_idle.py [--real-idle 5]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import select
import subprocess
import sys
import time
import tty

import sim
from khepera import VirtualClock
from sim import world as world_module
from sim.link import LinkEndpoint

IDLE = (0.0, 60.0, 240.0)
ROBOTS = (1, 4)
MOTIONS = (b"D,l20000,l20000", b"D,l20000,l10000", b"L,l-5000,l9000", b"F,l9000,l9000")
BYTE = 10 / 115200


def virtual_first_answer(robots: int, idle: float, *, catch_up: bool) -> float:
    """Wall seconds of the first ``B`` exchange after ``idle`` virtual seconds."""
    world_module.LONG_GAP = math.inf if catch_up else 1.0
    clock = VirtualClock()
    world = sim.World(clock)
    emulated = [world.add_robot(str(i), y=0.5 * i) for i in range(robots)]
    for robot, motion in zip(emulated, MOTIONS, strict=False):
        robot.firmware.handle(motion)
    clock.advance(5.0)
    world.sync()
    link = LinkEndpoint(world, emulated[0])
    clock.advance(idle)
    start = time.perf_counter()
    link.feed(b"B\n", clock.now())
    answer = link.take(math.inf)
    elapsed = time.perf_counter() - start
    world_module.LONG_GAP = 1.0
    assert answer == b"b,3,0\r\n", answer
    return elapsed


def real_first_answer(robots: int, idle: float) -> float:
    """Wall seconds from writing ``B`` to the whole answer, the slowest of ``robots``, after ``idle`` s."""
    server = subprocess.Popen([sys.executable, "-m", "sim", "--pty", "--robots", str(robots)], stdout=subprocess.PIPE)
    assert server.stdout is not None
    fds = []
    try:
        for index in range(robots):
            fd = os.open(server.stdout.readline().split()[1], os.O_RDWR | os.O_NOCTTY)
            tty.setraw(fd)
            fds.append(fd)
            os.write(fd, MOTIONS[index % len(MOTIONS)] + b"\n")
        time.sleep(0.2)
        for fd in fds:
            os.read(fd, 100)
        time.sleep(idle)
        worst = 0.0
        for fd in fds:
            start = time.perf_counter()
            os.write(fd, b"B\n")
            answer = b""
            while not answer.endswith(b"\r\n"):
                select.select([fd], [], [], 2.0)
                answer += os.read(fd, 100)
            worst = max(worst, time.perf_counter() - start)
        return worst
    finally:
        for fd in fds:
            os.close(fd)
        server.terminate()
        server.wait(timeout=5)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-idle", type=float, default=5.0, help="seconds of real idle time (default 5)")
    args = parser.parse_args()
    machine = platform.processor() or platform.machine()
    print(f"machine: {machine}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("integration cost of the first answer (virtual clock), ms:")
    print("robots | idle s | now | catch-up (5 ms steps)")
    for robots in ROBOTS:
        for idle in IDLE:
            now = virtual_first_answer(robots, idle, catch_up=False)
            before = virtual_first_answer(robots, idle, catch_up=True)
            print(f"{robots} | {idle:.0f} | {now * 1e3:.2f} | {before * 1e3:.1f}")
    print(f"real time, khepera-sim --pty, after {args.real_idle:g} s idle (byte time {9 * BYTE * 1e3:.2f} ms), ms:")
    for robots in ROBOTS:
        for idle in (0.0, args.real_idle):
            latency = real_first_answer(robots, idle)
            print(f"{robots} robot(s), idle {idle:g} s: slowest first answer {latency * 1e3:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
