"""Helpers the test suites share (imported from here, never from a conftest)."""

from __future__ import annotations

import subprocess
import sys

import serial

import sim
from khepera import Khepera3


def open_robot(world: sim.World, robot_id: str = "1", query: str = "", **driver_options) -> Khepera3:
    """A driver on the link clock of a ``kh3sim://`` port into ``world``."""
    port = serial.serial_for_url(f"kh3sim://{robot_id}?world={world.name}{'&' + query if query else ''}")
    return Khepera3(port, clock=port.link_clock, name=f"robot {robot_id}", **driver_options)


def start_khepera_sim(*args: str) -> tuple[subprocess.Popen[str], list[tuple[str, str]]]:
    """Start ``khepera-sim`` with ``args``; return the process and its (id, address) lines."""
    process = subprocess.Popen(
        [sys.executable, "-m", "sim", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    robots = int(args[args.index("--robots") + 1]) if "--robots" in args else 1
    lines = []
    assert process.stdout is not None and process.stderr is not None
    for _ in range(robots):
        line = process.stdout.readline()
        if not line:
            process.kill()
            raise RuntimeError(f"khepera-sim {' '.join(args)} printed no address: {process.stderr.read()}")
        robot_id, address = line.split()
        lines.append((robot_id, address))
    return process, lines


def stop_process(process: subprocess.Popen[str]) -> None:
    """SIGTERM the process and wait for it (killed after 5 s)."""
    process.terminate()
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    for stream in (process.stdout, process.stderr):
        if stream is not None:
            stream.close()
