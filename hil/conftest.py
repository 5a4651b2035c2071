"""Options and fixtures of the hardware-in-the-loop suite.

By default every link test runs three times, over each exposure of the
emulator: the pyserial URL handler, a pty served by ``khepera-sim --pty`` and a
TCP port served by ``khepera-sim --tcp``. With ``--khepera-port DEVICE`` (or the
environment variable ``KHEPERA_PORT``) they run once, against that robot; the
tests that move it need ``--allow-motion`` too.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

EXPOSURES = ("url", "pty", "tcp")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("khepera", "Khepera III hardware-in-the-loop")
    group.addoption("--khepera-port", default=os.environ.get("KHEPERA_PORT"), help="real robot port or URL")
    group.addoption(
        "--allow-motion",
        action="store_true",
        default=os.environ.get("KHEPERA_ALLOW_MOTION") == "1",
        help="let tests move a real robot a few centimetres",
    )


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "link_port" in metafunc.fixturenames:
        real = metafunc.config.getoption("--khepera-port")
        metafunc.parametrize("link_port", ["real"] if real else list(EXPOSURES), indirect=True)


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
    assert process.stdout is not None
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


@pytest.fixture
def link_port(request: pytest.FixtureRequest) -> Iterator[str]:
    """The port of the robot under test: a real one, or an emulator exposure."""
    import sim  # noqa: F401  (registers kh3sim://)

    if request.param == "real":
        yield request.config.getoption("--khepera-port")
        return
    if request.param == "url":
        yield f"kh3sim://hil-{abs(hash(request.node.nodeid)) % 10**8}"
        return
    args = ["--pty"] if request.param == "pty" else ["--tcp", "127.0.0.1:0"]
    process, robots = start_khepera_sim(*args)
    try:
        yield robots[0][1]
    finally:
        stop_process(process)


@pytest.fixture
def allow_motion(request: pytest.FixtureRequest, link_port: str) -> bool:
    """Whether tests may move the robot: always on the emulator, on request on a real one."""
    return not request.config.getoption("--khepera-port") or request.config.getoption("--allow-motion")
