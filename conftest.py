"""How the suite shares a small machine: the wall-clock tests in two lanes, the rest at idle priority.

The real-time tests (rehearsals, links on ptys and TCP, distributed agents, recordings) run the
product's own processes on the wall clock and must keep their periods: a bridge starved of its CPU
for 100 ms declares a link lagging, as it should. The scenario and fault tests run on a virtual
clock and only need CPU time. So:

- the modules of :data:`WALL_CLOCK_LANES` run in two lanes (``xdist_group``; with ``--dist
  loadgroup`` each lane is one worker's, one test at a time): never more than two of them at once,
  as on two workers, however many workers the suite has;
- the modules of :data:`WALL_CLOCK_ALONE` measure the periods themselves: each of their tests waits
  for the other lane's test to end and holds the other lane until it ends (a file lock);
- the tests of :data:`VIRTUAL_CLOCK` (marked ``virtual_clock`` here, or by hand elsewhere) run
  their bodies (and whatever processes and threads they start) under Linux's ``SCHED_IDLE``
  policy: they take only CPU that no wall-clock test wants.

The other workers then fill the cores with the virtual-clock tests without taking a rehearsal's
period: ``-n auto`` is four workers. Elsewhere (no ``SCHED_IDLE``), or with the environment
variable ``TESTS_IDLE_PRIORITY=0`` (to measure what the policy buys: ``bench/bench_suite.py``), the
mark changes nothing and ``-n auto`` is two workers, the lanes alone.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from collections.abc import Iterator

import pytest

try:
    import fcntl
except ImportError:  # not POSIX
    fcntl = None  # type: ignore[assignment]

WALL_CLOCK_LANES = {
    # lane 1: about 155 s of wall clock on a 2-core machine
    "hil/test_rehearsal.py": 1,
    "hil/test_link.py": 1,
    "hil/test_frame_sources.py": 1,
    "tests/bridge/test_replay.py": 1,
    "tests/bridge/test_workers.py": 1,
    "tests/sim/test_stream.py": 1,
    "tests/sim/test_link.py": 1,
    "tests/sim/test_world.py": 1,
    # lane 2: about 155 s
    "tests/bridge/test_bridge_cli.py": 2,
    "tests/sim/test_sim_cli.py": 2,
    "hil/test_distributed.py": 2,
    "hil/test_recording.py": 2,
    "hil/test_dead_link.py": 2,
    "hil/test_platforms.py": 2,
    "tests/khepera/test_link_guarantees.py": 2,
    "tests/khepera/test_driver.py": 2,
    "tests/bridge/test_record.py": 2,
    "tests/bridge/test_live.py": 2,
    "tests/bridge/test_distributed_keys.py": 2,
    "tests/bridge/test_config.py": 2,
    "tests/tracker/test_sources.py": 2,
}
"""Test module (relative to the checkout) → its wall-clock lane (see the module's docstring)."""
VIRTUAL_CLOCK = {
    "hil/test_scenarios.py",
    "hil/test_failure_classes.py",
    "hil/test_faults.py",
    "tests/bridge/test_moving_obstacles.py",
    "tests/bridge/test_mock_pose_sources.py",
    "tests/bridge/test_control_robustness.py",
    "tests/bridge/test_identify.py",
    "tests/bridge/test_plot.py",
    "tests/bridge/test_plot_recording.py",
    "tests/tracker/test_calibration.py",
    "tests/tracker/test_rehearsal.py",
}
"""Test modules on a virtual clock only, with the most CPU (hypothesis modules are not here: their
deadlines are wall clock)."""
MARKED_WALL_CLOCK_LANE = 2
"""The lane of a test marked ``wall_clock`` in a virtual-clock module."""
WALL_CLOCK_ALONE = {"hil/test_dead_link.py"}
"""Wall-clock modules whose tests run with the other lane idle: they assert the other robots'
periods within one period, and a camera rehearsal beside them on two cores stretched one to 150 ms."""

_IDLE = getattr(os, "SCHED_IDLE", None) if os.environ.get("TESTS_IDLE_PRIORITY", "1") != "0" else None
_ROOT = os.path.dirname(os.path.abspath(__file__))


def _lanes_lock(config: pytest.Config) -> str:
    """The lanes' shared lock file of this run (one per run, named by pytest-xdist's run id): every
    wall-clock test holds it shared, a :data:`WALL_CLOCK_ALONE` test alone."""
    workerinput = getattr(config, "workerinput", None)
    run = workerinput["testrunuid"] if workerinput else getattr(config.option, "testrunuid", None)
    return os.path.join(tempfile.gettempdir(), f"pytest-wall-clock-{run or os.getpid()}.lock")


def pytest_configure(config: pytest.Config) -> None:
    """The main process names the run (pytest-xdist hands the id to its workers), so that it finds
    the lock file its workers share."""
    if not hasattr(config, "workerinput") and getattr(config.option, "testrunuid", "") is None:
        config.option.testrunuid = uuid.uuid4().hex


def _module(item: pytest.Item) -> str:
    return os.path.relpath(item.path, _ROOT).replace(os.sep, "/")


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto`` (the default): four workers where the virtual-clock tests can yield the CPU
    (``SCHED_IDLE``), else two, as many as the lanes (four at one priority starve the lanes)."""
    return 4 if _IDLE is not None else 2


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Put each test of a wall-clock module in its lane, and mark each of a virtual-clock module."""
    for item in items:
        module = _module(item)
        lane = WALL_CLOCK_LANES.get(module)
        if lane is None and item.get_closest_marker("wall_clock") is not None:
            lane = MARKED_WALL_CLOCK_LANE  # paced on the real clock: at idle priority it starved under load
        if lane is not None:
            item.add_marker(pytest.mark.xdist_group(f"wall-clock-{lane}"))
        elif module in VIRTUAL_CLOCK:
            item.add_marker(pytest.mark.virtual_clock)


def pytest_unconfigure(config: pytest.Config) -> None:
    """The main process, once every worker has ended: the lanes' lock file goes."""
    lock = _lanes_lock(config)
    if not hasattr(config, "workerinput") and os.path.exists(lock):
        os.remove(lock)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item) -> Iterator[None]:
    """Hold the lanes' lock around a wall-clock test (set-up, call and teardown): shared, or alone
    for a :data:`WALL_CLOCK_ALONE` one. Without ``fcntl`` (not POSIX) the tests run unlocked."""
    module = _module(item)
    marked = item.get_closest_marker("wall_clock") is not None
    if (module not in WALL_CLOCK_LANES and not marked) or fcntl is None:
        yield
        return
    with open(_lanes_lock(item.config), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX if module in WALL_CLOCK_ALONE else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    """Run a ``virtual_clock`` test's body at idle CPU priority, then restore the policy it had."""
    if _IDLE is None or item.get_closest_marker("virtual_clock") is None:
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    os.sched_setscheduler(0, _IDLE, os.sched_param(0))
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)
