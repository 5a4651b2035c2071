"""Benchmark: driver round trips per second through a pty at 115200 baud.

Starts ``khepera-sim --pty --spin`` (the emulator models the byte time exactly
and polls, so the operating system's wake-up latency does not hide the
driver's cost; pass ``--no-spin`` to see the figure with an ordinary sleeping
server), then times ``set_speed`` (``D,l20000,l20000`` + ``d``) and
``proximity`` (``N`` + its ~60-byte answer) for one robot, and reports each as
a fraction of the baud-rate limit of its bytes. Baseline: the same exchange by
raw ``os.write``/``os.read`` on the pty, without pyserial or the driver.

Usage: python bench/bench_link.py [--seconds 5] [--no-spin]
"""

from __future__ import annotations

import argparse
import os
import platform
import select
import subprocess
import sys
import time

from khepera import Khepera3

BYTE = 10 / 115200


def raw_round_trip(path: str, command: bytes, seconds: float) -> float:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        count, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            os.write(fd, command)
            buffer = b""
            while b"\r" not in buffer:
                select.select([fd], [], [], 0.1)
                buffer += os.read(fd, 256)
            count += 1
        return (time.perf_counter() - start) / count
    finally:
        os.close(fd)


def driver_round_trip(robot: Khepera3, call, seconds: float) -> float:
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        call()
        count += 1
    return (time.perf_counter() - start) / count


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measuring time per figure")
    parser.add_argument("--no-spin", action="store_true", help="run the emulator without --spin")
    args = parser.parse_args()
    command = [sys.executable, "-m", "sim", "--pty"] + ([] if args.no_spin else ["--spin"])
    server = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        path = server.stdout.readline().split()[1]
        with Khepera3(path) as robot:
            proximity_answer = len(robot.raw_command("N")) + 2
            d_cmd = b"D,l20000,l20000\r"
            d_limit = (len(d_cmd) + 3) * BYTE
            n_limit = (2 + proximity_answer) * BYTE
            d_driver = driver_round_trip(robot, lambda: robot.set_speed(20000, 20000), args.seconds)
            n_driver = driver_round_trip(robot, robot.proximity, args.seconds)
            robot.stop()
        d_raw = raw_round_trip(path, d_cmd, args.seconds)
        print(
            f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, emulator {'sleeping' if args.no_spin else '--spin'}"
        )
        print(
            f"set_speed  D: limit {d_limit * 1e3:.3f} ms ({1 / d_limit:.0f}/s); driver {d_driver * 1e3:.3f} ms "
            f"({1 / d_driver:.0f}/s) = {d_limit / d_driver:.1%} of the limit; raw os {d_raw * 1e3:.3f} ms "
            f"= {d_limit / d_raw:.1%}"
        )
        print(
            f"proximity N: limit {n_limit * 1e3:.3f} ms ({1 / n_limit:.0f}/s); driver {n_driver * 1e3:.3f} ms "
            f"({1 / n_driver:.0f}/s) = {n_limit / n_driver:.1%} of the limit"
        )
    finally:
        server.terminate()
        server.wait(timeout=5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
