"""One dead link of three, on the real path in real time: the other robots' control periods hold.

Three robots, each served by its own ``khepera-sim --pty`` process, driven by ``RealPlatform`` (ports,
the real clock, wheel odometry) and the runtime. One second in, robot 2's emulator is frozen
(SIGSTOP: the port stays open and nothing answers, as a hung robot or a radio out of range) or
killed (the port is gone, as a pulled adapter). From the log's ``t_actual`` column, robots 1 and 3
must be sent an acknowledged set-point at least every two periods (within one period of nominal)
all along, and their own dead-men must never have had to stop them. ``bench/bench_dead_link.py``
measures the same at 20 ms for README.
"""

from __future__ import annotations

import csv
import gc
import itertools
import os
import signal
import threading
from pathlib import Path

import pytest

from bridge.config import parse_config
from bridge.platform import RealPlatform
from bridge.runlog import RunLog
from bridge.runtime import Runtime
from hil.labs import odometry_table
from tests.helpers import start_khepera_sim, stop_process

PERIOD = 0.05
"""s: long enough that a loaded CI machine's scheduling does not count, short against a driver timeout (1 s)."""
LAB = odometry_table(control_period=PERIOD)


@pytest.mark.parametrize("fault", [signal.SIGSTOP, signal.SIGKILL], ids=["mute", "killed"])
def test_one_dead_link_of_three_stretches_no_other_robots_period_beyond_one_period(tmp_path: Path, fault: int):
    robots = {rid: start_khepera_sim("--pty") for rid in ("1", "2", "3")}
    victim = robots["2"][0]
    # each port by a link, as a lab names its adapters (/dev/serial/by-id/…); a killed robot's link
    # goes with it: a bare pty number goes to the next pty opened anywhere (under pytest-xdist another
    # test's emulator, which robot 2's reconnect attempts would reach and drive)
    links = {rid: tmp_path / f"robot-{rid}" for rid in robots}
    for rid, (_, lines) in robots.items():
        os.symlink(lines[0][1], links[rid])

    def fail() -> None:
        if fault == signal.SIGKILL:
            links["2"].unlink()
        os.kill(victim.pid, fault)

    try:
        config = parse_config(LAB, "lab.yaml")
        with RealPlatform(config, {rid: str(link) for rid, link in links.items()}) as platform:
            log = RunLog(tmp_path / "run.csv")
            dies = threading.Timer(1.0, fail)
            dies.start()
            # the runtime runs in the pytest worker: a full collection of the worker's heap (every
            # collected test: 46 ms on a quiet machine) is not a pause of the bridge's
            gc.freeze()
            try:
                summary = Runtime(config, platform, log).run(3.0)
            finally:
                gc.unfreeze()
                dies.cancel()
                log.close()
            deadman = {rid: platform.driver(rid).deadman_stops for rid in ("1", "3")}
    finally:
        if victim.poll() is None:
            os.kill(victim.pid, signal.SIGCONT)
        for process, _ in robots.values():
            stop_process(process)
    with (tmp_path / "run.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))[:-3]  # the stop rows at the end
    assert {e["robot"] for e in summary["events"] if "link failed" in e["event"]} == {"2"}
    for rid in ("1", "3"):
        sent = [float(r["t_actual"]) for r in rows if r["robot"] == rid and r["left"]]
        periods = [(b - a, a) for a, b in itertools.pairwise(sent)]
        longest, after = max(periods)
        assert sent[-1] > 2.9 and longest <= 2 * PERIOD, f"robot {rid}: {longest:.3f} s after the send at {after:.2f} s"
    assert deadman == {"1": 0, "3": 0}
