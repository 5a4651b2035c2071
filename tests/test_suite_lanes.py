"""The suite's own scheduling (conftest.py): its tables name real modules, and no module is in two."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_SPEC = importlib.util.spec_from_file_location("suite_conftest", ROOT / "conftest.py")
assert _SPEC is not None and _SPEC.loader is not None
_CONFTEST = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(_CONFTEST)  # the checkout's conftest.py ("conftest" is tests/conftest.py here)
LANES: dict[str, int] = _CONFTEST.WALL_CLOCK_LANES
VIRTUAL: set[str] = _CONFTEST.VIRTUAL_CLOCK
ALONE: set[str] = _CONFTEST.WALL_CLOCK_ALONE


def test_every_module_the_tables_name_exists():
    missing = [module for module in [*LANES, *VIRTUAL] if not (ROOT / module).is_file()]
    assert not missing, f"conftest.py names modules that are gone (renamed?): {missing}"
    assert set(LANES.values()) == {1, 2}


def test_no_module_is_both_on_the_wall_clock_and_on_a_virtual_clock():
    assert not VIRTUAL & set(LANES)
    assert ALONE.issubset(LANES)
