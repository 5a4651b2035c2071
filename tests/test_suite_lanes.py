"""The suite's own scheduling (conftest.py): the lanes name real modules, and no module is in both."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_SPEC = importlib.util.spec_from_file_location("suite_conftest", ROOT / "conftest.py")
assert _SPEC is not None and _SPEC.loader is not None
_CONFTEST = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(_CONFTEST)  # the checkout's conftest.py ("conftest" is tests/conftest.py here)
WALL_CLOCK_LANES: dict[str, int] = _CONFTEST.WALL_CLOCK_LANES
MARKED = re.compile(r"^pytestmark = pytest\.mark\.virtual_clock$", re.MULTILINE)


def test_every_wall_clock_module_of_the_lanes_exists():
    missing = [module for module in WALL_CLOCK_LANES if not (ROOT / module).is_file()]
    assert not missing, f"conftest.py WALL_CLOCK_LANES names modules that are gone (renamed?): {missing}"
    assert set(WALL_CLOCK_LANES.values()) == {1, 2}


def test_no_module_is_both_in_a_wall_clock_lane_and_marked_virtual_clock():
    marked = {
        path.relative_to(ROOT).as_posix()
        for folder in ("hil", "tests")
        for path in (ROOT / folder).rglob("test_*.py")
        if MARKED.search(path.read_text())
    }
    assert marked, "no module is marked virtual_clock: the pattern no longer matches"
    assert not marked & set(WALL_CLOCK_LANES)
