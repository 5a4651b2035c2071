"""Helpers the test suites share (imported from here, never from a conftest)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import serial
from mcap.reader import make_reader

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


def read_mcap(path: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, bytes]]], dict[str, dict[str, str]]]:
    """(topic → schema name, topic → [(log time ns, data)], metadata name → record) of an MCAP file."""
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None, f"{path}: no summary section (the file was not closed)"
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        messages: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in schemas}
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            messages[channel.topic].append((message.log_time, message.data))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return schemas, messages, metadata
