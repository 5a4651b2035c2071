"""Shared fixtures: emulated robots in worlds on a virtual clock."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest

import sim
from khepera import Khepera3, VirtualClock
from tests.helpers import open_robot

_names = itertools.count()


@pytest.fixture
def world() -> Iterator[sim.World]:
    """A fresh registered world on a virtual clock, unregistered afterwards."""
    w = sim.World(VirtualClock(), name=f"test-world-{next(_names)}")
    yield w
    w.close()


@pytest.fixture
def robot(world: sim.World) -> Iterator[Khepera3]:
    """A driver connected to robot "1" of ``world``."""
    driver = open_robot(world)
    yield driver
    driver.close()


@pytest.fixture(autouse=True)
def _run_folders_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """formation-bridge writes runs/ in the working directory: keep the checkout clean."""
    monkeypatch.chdir(tmp_path)
