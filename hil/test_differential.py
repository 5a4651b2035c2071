"""The differential suite: the same bytes to the emulator under each rule set and to kh3server's table.

``hil/kh3server_answers.yaml`` records kh3server's answers (and what it leaves in the robot) for
byte sequences that real clients send; it is written from kh3server's C source (docs/protocol.md
§5.1), not from the emulator. Every case runs through a :class:`sim.LinkEndpoint` (the framing,
the ``icrnl`` port flag and the parser) under both rule sets:

* ``kh3server`` must give the table's answers and state, byte for byte;
* ``strict`` must give its own column, and each of its answers must be kh3server's or ``$``: a
  client tested on ``strict`` never sees a meaning that kh3server would not give it.

A change to the emulator that breaks agreement with kh3server, or makes ``strict`` accept a form
that means something else on kh3server, fails here.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

import sim
from khepera import VirtualClock
from sim.link import LinkEndpoint
from tests.helpers import open_robot

TABLE = Path(__file__).with_name("kh3server_answers.yaml")
CASES: list[dict[str, Any]] = yaml.safe_load(TABLE.read_text(encoding="utf-8"))["cases"]
PAUSE = 0.1
"""Seconds between two writes of a case: each command is answered before the next is sent."""


def run(case: dict[str, Any], rules: str) -> tuple[list[bytes], sim.Khepera3Firmware]:
    """Send the case's writes to a fresh robot under ``rules``; return its answers and its firmware."""
    clock = VirtualClock()
    world = sim.World(clock)
    robot = world.add_robot("1", rules=rules)
    link = LinkEndpoint(world, robot, icrnl=case.get("icrnl", True))
    answers: list[bytes] = []
    t = 0.0
    for write in case["send"]:
        link.feed(write.encode("latin-1"), t)
        t += PAUSE
        clock.advance(PAUSE)
        answers += link.take_answers(t)
    return answers, robot.firmware


def matches(answer: bytes, expected: str | dict[str, Any]) -> bool:
    if isinstance(expected, str):
        return answer == expected.encode("ascii") + b"\r\n"
    if "frame" in expected:
        return len(answer) == expected["frame"] and answer[:1] == b"x" and answer.endswith(b"\n\r")
    return answer.endswith(b"\r\n") and re.fullmatch(expected["re"], answer[:-2].decode("ascii")) is not None


def state_of(firmware: sim.Khepera3Firmware, wanted: dict[str, Any]) -> dict[str, Any]:
    """The firmware's values of the keys in ``wanted`` (see the table's header)."""
    state: dict[str, Any] = {}
    for key, value in wanted.items():
        if key == "setpoint":
            state[key] = [w.setpoint for w in firmware.wheels]
        elif key == "target":
            state[key] = [w.target for w in firmware.wheels]
        elif key == "config":
            state[key] = {index: firmware.config[index] for index in value}
        elif key == "braitenberg":
            state[key] = firmware.braitenberg
        else:
            raise KeyError(f"{TABLE.name}: unknown state key {key!r}")
    return state


def check_answers(answers: list[bytes], expected: list[Any], what: str) -> None:
    assert len(answers) == len(expected), f"{what}: {answers!r}, expected {expected!r}"
    for answer, wanted in zip(answers, expected, strict=True):
        assert matches(answer, wanted), f"{what}: {answer!r}, expected {wanted!r}"


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_kh3server_rule_set_gives_kh3servers_answers(case):
    answers, firmware = run(case, "kh3server")
    check_answers(answers, case["kh3server"], "kh3server")
    state = case.get("state", {})
    assert state_of(firmware, state) == state


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_strict_gives_kh3servers_meaning_or_refuses(case):
    answers, firmware = run(case, "strict")
    check_answers(answers, case["strict"], "strict")
    for mine, theirs in zip(case["strict"], case["kh3server"], strict=True):
        assert mine == theirs or mine == "$", f"strict answers {mine!r} where kh3server answers {theirs!r}"
    refused = case["strict"] != case["kh3server"]
    state = case.get("strict_state") if refused else case.get("state")
    if state:
        assert state_of(firmware, state) == state


def test_the_table_covers_the_forms_the_issue_names():
    sent = "".join(write for case in CASES for write in case["send"])
    for form in ("D,-5000,-5000", "D,5000,5000", "C,0,31", "F,1000,1000", ".025", "D, 100", "l100,\n", "1e-05"):
        assert form in sent, form
    assert {case.get("icrnl", True) for case in CASES} == {True, False}


DRIVER_CALLS = [
    ("version", ()),
    ("configure", (0, 31)),
    ("set_pid", (0, 620, 10, 3)),
    ("set_speed_profile", (15000, 10)),
    ("set_led", (0, 1)),
    ("reset_timestamp", ()),
    ("set_speed", (-20000, 20000)),
    ("read_speed", ()),
    ("set_open_loop", (5000, 5000)),
    ("stop", ()),
    ("set_encoders", (1000, -1000)),
    ("read_encoders", ()),
    ("move_to", (2000, 2000)),
    ("reset_motors", ()),
    ("proximity", ()),
    ("ambient", ()),
    ("ultrasound", (3,)),
    ("battery", ()),
    ("braitenberg", (0,)),
    ("braitenberg", (2,)),
    ("read_velocity", ()),
]
"""Every kind of command the driver sends, with its own line end."""


def drive(world: sim.World, clock: VirtualClock, rules: str) -> list[Any]:
    results = []
    with open_robot(world, query=f"parser={rules}", deadman=None) as robot:
        for name, args in DRIVER_CALLS:
            results.append(getattr(robot, name)(*args))
            clock.advance(0.05)
    return results


def test_the_driver_works_the_same_under_both_rule_sets():
    results = {}
    for rules in ("strict", "kh3server"):
        clock = VirtualClock()
        with sim.World(clock, name=f"differential-{rules}") as world:
            results[rules] = drive(world, clock, rules)
            assert world.robot("1").firmware.rules == rules
    assert results["strict"] == results["kh3server"]
