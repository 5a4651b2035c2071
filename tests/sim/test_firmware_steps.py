"""The firmware's motors over many physics steps at once (issue 14): exactly :meth:`step`, step by step."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from khepera import VirtualClock
from sim.faults import FaultPlan

speeds = st.floats(-60000, 60000, allow_nan=False)


def _robot(modes: tuple[str, str], setpoints: tuple[float, float], start: tuple[float, float]) -> sim.World:
    world = sim.World(VirtualClock())
    robot = world.add_robot("1")
    for wheel, mode, setpoint, speed in zip(robot.firmware.wheels, modes, setpoints, start, strict=True):
        wheel.mode, wheel.setpoint, wheel.speed = mode, setpoint, speed
    return world


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(st.sampled_from(["speed", "open_loop"]), st.sampled_from(["speed", "open_loop"])),
    st.tuples(speeds, speeds),
    st.tuples(speeds, speeds),
    st.lists(st.sampled_from([0.005, 0.005, 0.003, 0.0049999]), min_size=1, max_size=25),
)
def test_the_motors_over_many_steps_are_the_steps_one_by_one(modes, setpoints, start, durations) -> None:
    world = _robot(modes, setpoints, start)
    twin = _robot(modes, setpoints, start)
    steps, t = [], 0.0
    for dt in durations:
        steps.append((t, dt))
        t += dt
    fast, slow = world.robots["1"].firmware, twin.robots["1"].firmware
    assert fast.speeds_over(steps) == [slow.step(dt, t) for t, dt in steps]
    for a, b in zip(fast.wheels, slow.wheels, strict=True):
        assert (a.speed, a.position) == (b.speed, b.position)
    assert fast.used_mah == slow.used_mah


def test_position_moves_blocked_wheels_and_braitenberg_go_step_by_step() -> None:
    world = _robot(("position", "speed"), (0.0, 100.0), (0.0, 0.0))
    firmware = world.robots["1"].firmware
    assert firmware.speeds_over([(0.0, 0.005)]) is None
    world = _robot(("speed", "speed"), (100.0, 100.0), (0.0, 0.0))
    robot = world.robots["1"]
    robot.faults = FaultPlan(blocked="left", start=5.0, stop=6.0)
    assert robot.firmware.speeds_over([(0.0, 0.005)]) is None
    robot.faults = FaultPlan()
    assert robot.firmware.speeds_over([(0.0, 0.005)]) is not None
    robot.firmware.braitenberg_depth = 1
    assert robot.firmware.speeds_over([(0.0, 0.005)]) is None
