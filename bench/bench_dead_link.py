"""Benchmark: how much one dead link stretches the other robots' control periods (real path, real time).

Three robots, each served by its own ``khepera-sim --pty`` process, driven by the bridge's real
platform (``RealPlatform``: ports, real clock, wheel odometry) and runtime, in this process. At
``--at`` s one robot's link dies:

* ``kill``: its ``khepera-sim`` is killed (SIGKILL): the port is gone, as a pulled USB adapter;
* ``mute``: its ``khepera-sim`` is stopped (SIGSTOP): the port stays open and nothing answers, as a
  hung robot or a radio link out of range (continued at the end, then terminated).

Measured for the two other robots: the time between consecutive steps in which each was sent a
set-point the robot acknowledged (its control period; nominal: ``control_period``), by a run-log
listener's wall clock (works on any version of the code) and, where the log has it, from the
``t_actual`` column; how many periods were stretched beyond one period of nominal; how often their
own dead-men stopped them; the run's overrun counters.

The before figure is the code before per-link workers: run this script with ``PYTHONPATH`` at an
export of that commit (``git archive 68abbf3 | tar -x -C /tmp/before``)::

    PYTHONPATH=/tmp/before python bench/bench_dead_link.py
    PYTHONPATH=$PWD python bench/bench_dead_link.py

Usage: python bench/bench_dead_link.py [--fault kill|mute|both] [--period 0.02] [--duration 8] [--at 2]
"""

from __future__ import annotations

import argparse
import csv
import itertools
import logging
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import bridge
from bridge.config import parse_config
from bridge.platform import RealPlatform
from bridge.runlog import RunLog
from bridge.runtime import Runtime
from hil.labs import odometry_table

ROBOTS = ("1", "2", "3")
DEAD = "2"
LAB = odometry_table()


class Stamps:
    """A run-log listener: the wall-clock time (s, monotonic) each step's rows were written."""

    def __init__(self) -> None:
        self.steps: list[tuple[float, list[dict[str, Any]]]] = []

    def step(self, rows: list[dict[str, Any]]) -> None:
        self.steps.append((time.monotonic(), rows))

    def close(self) -> None:
        pass


def start_robot() -> tuple[subprocess.Popen[str], str]:
    """One ``khepera-sim --pty`` process and its robot's pty."""
    process = subprocess.Popen(
        [sys.executable, "-m", "sim", "--pty"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    assert process.stdout is not None
    line = process.stdout.readline()
    if not line:
        raise RuntimeError("khepera-sim --pty printed no address")
    return process, line.split()[1]


def periods(times: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(times)]


def acknowledged(row: dict[str, Any]) -> bool:
    """Whether the row's set-point was acknowledged by the robot within its step (a stop counts)."""
    return row.get("left") not in (None, "")


def run_once(fault: str, period: float, duration: float, at: float, folder: Path) -> dict[str, Any]:
    """One run with robot 2's link dying at ``at`` s; the figures of the two other robots."""
    robots = {rid: start_robot() for rid in ROBOTS}
    try:
        config = parse_config({**LAB, "control_period": period, "duration": duration}, "bench-dead-link.yaml")
        platform_ = RealPlatform(config, {rid: port for rid, (_, port) in robots.items()})
        try:
            path = folder / f"{fault}.csv"
            log, stamps = RunLog(path), Stamps()
            log.listeners.append(stamps)
            victim = robots[DEAD][0]
            kill = threading.Timer(at, os.kill, (victim.pid, signal.SIGKILL if fault == "kill" else signal.SIGSTOP))
            kill.start()
            try:
                summary = Runtime(config, platform_, log).run(duration)
            finally:
                kill.cancel()
                log.close()
            deadman = {rid: platform_.driver(rid).deadman_stops for rid in ROBOTS if rid != DEAD}
        finally:
            platform_.close()
    finally:
        for process, _ in robots.values():
            if process.poll() is None:
                os.kill(process.pid, signal.SIGCONT)
                process.terminate()
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:  # an emulator blocked writing answers no one reads
                process.kill()
                process.wait()
            if process.stdout is not None:
                process.stdout.close()
    return figures(path, stamps, summary, deadman, period)


def figures(
    path: Path, stamps: Stamps, summary: dict[str, Any], deadman: dict[str, int], period: float
) -> dict[str, Any]:
    """The healthy robots' control periods, from the listener's clock and from the log's ``t_actual``."""
    listener: list[float] = []
    logged: list[float] = []
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    for rid in ROBOTS:
        if rid == DEAD:
            continue
        sent = [stamp for stamp, step in stamps.steps[:-1] for r in step if r["robot"] == rid and acknowledged(r)]
        listener += periods(sent)
        if rows and "t_actual" in rows[0]:
            logged += periods([float(r["t_actual"]) for r in rows[:-3] if r["robot"] == rid and acknowledged(r)])
    failed = [float(r["t"]) for r in rows if r["robot"] == DEAD and r["safety"].startswith("link failed")]
    return {
        "listener": listener,
        "logged": logged,
        "deadman": sum(deadman.values()),
        "overruns": summary["overruns"],
        "failed_at": min(failed) if failed else None,
        "period": period,
    }


def describe(values: list[float], period: float) -> str:
    if not values:
        return "-"
    stretched = sum(1 for v in values if v > 2 * period)
    return f"max {max(values) * 1000:.0f} ms, {stretched} of {len(values)} beyond one period"


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fault", choices=("kill", "mute", "both"), default="both")
    parser.add_argument("--period", type=float, default=0.02, help="control period, s (default 0.02)")
    parser.add_argument("--duration", type=float, default=8.0, help="run length, s (default 8)")
    parser.add_argument("--at", type=float, default=2.0, help="when robot 2's link dies, s into the run (default 2)")
    parser.add_argument("--keep", metavar="DIR", help="keep the run logs (FAULT.csv) in DIR")
    args = parser.parse_args()
    print(f"code: {Path(bridge.__file__).resolve().parent.parent}")
    print(f"machine: {machine()}")
    print(
        "| robot 2's link | failed at (log t) | robots 1 and 3: control period (listener) | (log t_actual) | "
        "their dead-man stops | overruns compute / link |"
    )
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="bench-dead-link-") as scratch:
        folder = Path(args.keep or scratch)
        folder.mkdir(parents=True, exist_ok=True)
        logging.basicConfig(filename=folder / "bench.log", level=logging.INFO)  # the table alone on stdout
        for fault in ("kill", "mute") if args.fault == "both" else (args.fault,):
            result = run_once(fault, args.period, args.duration, args.at, folder)
            failed = "-" if result["failed_at"] is None else f"{result['failed_at']:.2f} s"
            overruns = result["overruns"]
            print(
                f"| {fault} at {args.at:g} s | {failed} | {describe(result['listener'], args.period)} | "
                f"{describe(result['logged'], args.period)} | {result['deadman']} | "
                f"{overruns['compute']} / {overruns['link']} |"
            )
    nominal, twice = args.period * 1000, args.period * 2000
    print(f"\nnominal period {nominal:.0f} ms; 'beyond one period' = longer than {twice:.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
