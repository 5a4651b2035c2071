"""Benchmark: what recording (run.mcap) and the live view cost the control loop.

The control loop's period, measured in wall time between consecutive steps of a mock run of the fig7
scenario (3 robots, two obstacles; the virtual clock does not wait, so the interval is what one step
costs: controller, emulated links, log, and the recording when on), in five set-ups run
interleaved in one session (a busy machine slows them alike):

* ``off``: no recording (``--no-record``);
* ``mcap``: run.mcap written (the default);
* ``mcap+live``: and the live server, no client;
* ``mcap+live+client``: and a client (the ``websockets`` package, Foxglove WebSocket protocol)
  subscribed to every channel, reading in another thread;
* with ``--camera``: the same with the synthetic camera and the tracker in the loop, off and on
  (JPEG images at recording.camera_rate 5 Hz and the marker annotations).

Prints the median, mean and 99th percentile step (ms), and each set-up's ratio to ``off`` (of the
medians; the mean also counts the few steps that record a camera image).

Usage: python bench/bench_record.py [--seconds 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from bridge.config import load_config
from bridge.live import LiveView
from bridge.mock import MockPlatform
from bridge.record import Recorder
from bridge.runlog import RunLog
from bridge.runtime import Runtime
from bridge.scenarios import scenario_path

SETUPS = ("off", "mcap", "mcap+live", "mcap+live+client")


class Stamps:
    """A row listener that notes the wall time of every step."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def step(self, rows: list[dict[str, Any]]) -> None:
        self.times.append(time.perf_counter())

    def close(self) -> None:
        """Nothing to release."""


class Reader:
    """A Foxglove WebSocket client subscribed to every channel, counting what it receives in a thread."""

    def __init__(self, url: str) -> None:
        self._connection = connect(url, subprotocols=[Subprotocol("foxglove.sdk.v1")], open_timeout=5)
        self.socket = self._connection.__enter__()
        channels: list[dict[str, Any]] = []
        while not channels:
            message = self.socket.recv(timeout=5)
            if isinstance(message, str) and json.loads(message)["op"] == "advertise":
                channels = json.loads(message)["channels"]
        subscriptions = [{"id": n, "channelId": c["id"]} for n, c in enumerate(channels)]
        self.socket.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        self.received = 0
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            while True:
                if isinstance(self.socket.recv(), bytes):
                    self.received += 1
        except ConnectionClosed:
            pass

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
        self.thread.join(timeout=5)


def run(setup: str, seconds: float, camera: bool, folder: Path) -> tuple[list[float], int]:
    """Step intervals (s) of one mock run in ``setup``; messages the client received (0 without one)."""
    config = load_config(scenario_path("fig7_obstacles"), require_simulation=True)
    stamps = Stamps()
    live = reader = None
    with MockPlatform(config, camera=camera) as mock:
        run_log = RunLog(None)
        recorder = None
        if setup != "off":
            path = folder / f"{setup}-{time.monotonic_ns()}.mcap"
            recorder = Recorder(config, path, now=mock.now, camera=mock.camera_view, truth=not camera)
            run_log.listeners.append(recorder)
            if "live" in setup:
                live = LiveView(recorder.context, "127.0.0.1", 0)
                if "client" in setup:
                    reader = Reader(live.url)
                    live.wait_for_client(5)
                    time.sleep(0.2)  # every subscription in
        run_log.listeners.append(stamps)
        runtime = Runtime(config, mock, run_log)
        if recorder is not None:
            runtime.event_listeners.append(recorder.event)
        runtime.run(seconds)
        run_log.close()
    received = 0
    if reader is not None:
        time.sleep(0.2)
        received = reader.received
        reader.close()
    if live is not None:
        live.close()
    times = stamps.times
    return [b - a for a, b in itertools.pairwise(times)], received


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds (default 3)")
    args = parser.parse_args()
    print(f"host: {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    cases = [(setup, False) for setup in SETUPS] + [("off", True), ("mcap", True)]
    intervals: dict[tuple[str, bool], list[float]] = {case: [] for case in cases}
    received: dict[tuple[str, bool], int] = {}
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(args.repeat):
            for case in cases:
                setup, camera = case
                steps, count = run(setup, args.seconds, camera, Path(folder))
                intervals[case] += steps
                received[case] = max(received.get(case, 0), count)
    print(f"fig7, 3 robots, {args.seconds:.0f} s simulated (20 ms period), {args.repeat} interleaved rounds")
    print(f"{'set-up':<28}{'median ms':>10}{'mean ms':>9}{'p99 ms':>9}{'ratio':>8}")
    for camera in (False, True):
        base = statistics.median(intervals[("off", camera)])
        for setup in SETUPS if not camera else ("off", "mcap"):
            steps = intervals[(setup, camera)]
            if not steps:
                continue
            median = statistics.median(steps)
            name = f"{setup}{' (camera)' if camera else ''}"
            extra = f"  client got {received[(setup, camera)]} messages" if received.get((setup, camera)) else ""
            mean, p99 = statistics.fmean(steps), percentile(steps, 0.99)
            print(f"{name:<28}{median * 1e3:>10.3f}{mean * 1e3:>9.3f}{p99 * 1e3:>9.3f}{median / base:>8.2f}{extra}")


if __name__ == "__main__":
    main()
