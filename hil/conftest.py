"""Options and fixtures of the hardware-in-the-loop suite.

By default every link test runs three times, over each exposure of the
emulator: the pyserial URL handler, a pty served by ``khepera-sim --pty`` and a
TCP port served by ``khepera-sim --tcp``. With ``--khepera-port DEVICE`` (or the
environment variable ``KHEPERA_PORT``) they run once, against that robot; the
tests that move it need ``--allow-motion`` too, and every hil test that does not
use the port (scenarios and fault injection, which run on the emulator only) is
deselected, so a run against a robot spends its time on the robot, in one process (the
suite's parallel workers are turned off: one robot, one link).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from khepera import RealClock
from tests.helpers import start_khepera_sim, stop_process

EXPOSURES = ("url", "pty", "tcp")
HERE = Path(__file__).parent
_DESELECTED = pytest.StashKey[int]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("khepera", "Khepera III hardware-in-the-loop")
    group.addoption("--khepera-port", default=os.environ.get("KHEPERA_PORT"), help="real robot port or URL")
    group.addoption(
        "--allow-motion",
        action="store_true",
        default=os.environ.get("KHEPERA_ALLOW_MOTION") == "1",
        help="let tests move a real robot a few centimetres",
    )


def pytest_configure(config: pytest.Config) -> None:
    """With a real port, one process: the suite's parallel workers (``-n``) would each open the robot."""
    if config.getoption("--khepera-port") and getattr(config.option, "dist", "no") != "no":
        config.option.dist, config.option.tx, config.option.numprocesses = "no", [], 0


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "link_port" in metafunc.fixturenames:
        real = metafunc.config.getoption("--khepera-port")
        metafunc.parametrize("link_port", ["real"] if real else list(EXPOSURES), indirect=True)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """With a real port, keep only the hil tests that use it (``link_port``)."""
    if not config.getoption("--khepera-port"):
        return
    emulator_only = [i for i in items if HERE in i.path.parents and "link_port" not in getattr(i, "fixturenames", ())]
    config.stash[_DESELECTED] = len(emulator_only)
    if emulator_only:
        config.hook.pytest_deselected(items=emulator_only)
        items[:] = [i for i in items if i not in emulator_only]


def pytest_report_collectionfinish(config: pytest.Config) -> list[str]:
    deselected = config.stash.get(_DESELECTED, 0)
    if not deselected:
        return []
    return [
        f"--khepera-port {config.getoption('--khepera-port')}: {deselected} hil test(s) that run only on the "
        "emulator (scenarios, fault injection, check_link's own tests) deselected; run pytest hil without "
        "--khepera-port for them"
    ]


@pytest.fixture
def link_port(request: pytest.FixtureRequest) -> Iterator[str]:
    """The port of the robot under test: a real one, or an emulator exposure."""
    import sim  # registers kh3sim://

    if request.param == "real":
        yield request.config.getoption("--khepera-port")
        return
    if request.param == "url":
        # a named world on the real clock, so that a test reopening the port finds the same robot
        # (a bare kh3sim://ID is a new world at every open)
        world = sim.World(RealClock(), name=f"hil-{abs(hash(request.node.nodeid)) % 10**8}")
        try:
            yield f"kh3sim://1?world={world.name}"
        finally:
            world.close()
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
