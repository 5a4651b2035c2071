"""Shared fixtures: emulated robots in worlds on a virtual clock."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest
import serial

import sim
from khepera import Khepera3, VirtualClock

_names = itertools.count()


@pytest.fixture
def world() -> Iterator[sim.World]:
    """A fresh registered world on a virtual clock, unregistered afterwards."""
    w = sim.World(VirtualClock(), name=f"test-world-{next(_names)}")
    yield w
    w.close()


def open_robot(world: sim.World, robot_id: str = "1", query: str = "", **driver_options) -> Khepera3:
    """A driver on the link clock of a ``kh3sim://`` port into ``world``."""
    port = serial.serial_for_url(f"kh3sim://{robot_id}?world={world.name}{'&' + query if query else ''}")
    return Khepera3(port, clock=port.link_clock, name=f"robot {robot_id}", **driver_options)


@pytest.fixture
def robot(world: sim.World) -> Iterator[Khepera3]:
    """A driver connected to robot "1" of ``world``."""
    driver = open_robot(world)
    yield driver
    driver.close()
