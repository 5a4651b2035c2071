"""Link conformance: the driver against a robot, over every exposure or a real port."""

from __future__ import annotations

import time

import pytest

from hil.check_link import CHECKS, check_link
from khepera import CommandRejected, Khepera3, protocol


@pytest.mark.parametrize("check", CHECKS, ids=[c.name for c in CHECKS])
def test_check(check, link_port, allow_motion):
    if check.moves and not allow_motion:
        pytest.skip("moves the robot: pass --allow-motion")
    with Khepera3(link_port) as robot:
        detail = check.run(robot)
    assert detail


def test_check_link_reports_every_check(link_port, allow_motion, capsys):
    results = check_link(link_port, allow_motion=allow_motion)
    report = capsys.readouterr().out
    assert [r.name for r in results] == [c.name for c in CHECKS]
    assert all(r.passed for r in results), report
    assert "0 failing" in report


def test_malformed_command_is_rejected(link_port):
    with Khepera3(link_port) as robot:
        assert robot.raw_command("D,lfast,l1").strip() == b"$"
        with pytest.raises(CommandRejected):
            protocol.parse_ack(robot.raw_command("Q"), "Q")


def test_leaving_the_driver_stops_the_motors(link_port, allow_motion):
    if not allow_motion:
        pytest.skip("moves the robot: pass --allow-motion")
    with Khepera3(link_port) as robot:
        robot.set_velocity(0.02, 0.0)
    with Khepera3(link_port) as robot:
        time.sleep(0.2)
        speed = robot.read_speed()
    assert abs(speed.left) < 500 and abs(speed.right) < 500
