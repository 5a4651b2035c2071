"""Options and fixtures of the hardware-in-the-loop suite.

By default every link test runs three times, over each exposure of the
emulator: the pyserial URL handler, a pty served by ``khepera-sim --pty`` and a
TCP port served by ``khepera-sim --tcp``. With ``--khepera-port DEVICE`` (or the
environment variable ``KHEPERA_PORT``) they run once, against that robot; the
tests that move it need ``--allow-motion`` too.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers import start_khepera_sim, stop_process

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


@pytest.fixture(autouse=True)
def _run_folders_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """formation-bridge writes runs/ in the working directory: keep the checkout clean."""
    monkeypatch.chdir(tmp_path)
