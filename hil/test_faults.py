"""Fault injection: each fault mid-run, the safety behaviour it must trigger, in mock mode.

Every test here fails if the safety behaviour it names is removed.
"""

from __future__ import annotations

import pytest

from hil.faults import (
    DURATION,
    FAULT_START,
    FAULTS,
    VICTIM,
    max_error,
    resumed,
    run_with_fault,
    time_to_standstill,
    time_to_stop,
)

BY_NAME = {f.name.split(" (")[0]: f for f in FAULTS}
OTHERS = ("2", "3")


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run_with_fault(BY_NAME[name])
        return cache[name]

    return get


def assert_others_go_on(rows, summary):
    """No collision; the other robots keep being controlled and end on their nodes."""
    assert summary["collisions"]["total"] == 0
    for robot in OTHERS:
        assert time_to_stop(rows, robot) is None, robot
        assert max_error(rows, robot, DURATION - 3, DURATION) < 0.02, robot


LINK_FAULTS = {
    # name: does the stop sent when the link is given up reach the firmware?
    "dropped bytes": True,
    "corrupted bytes": True,
    "delayed answers": True,
    "robot stops answering": False,
    "disconnect and reconnect": False,
}


@pytest.mark.parametrize("name", LINK_FAULTS)
def test_link_faults_stop_only_that_robot_and_it_rejoins(runs, name):
    rows, summary = runs(name)
    assert_others_go_on(rows, summary)
    events = [e["event"] for e in summary["events"] if e["robot"] == VICTIM]
    # every one of these faults (seeded, so the same every run) ends in the link being given up
    assert any("link failed" in e for e in events), events
    assert any("rejoining with priority" in e for e in events), events
    delay = time_to_stop(rows, VICTIM)
    assert delay is not None and delay <= 1.1, delay
    standstill = time_to_standstill(rows, VICTIM)
    if LINK_FAULTS[name]:
        # commands still reach the firmware: the stop sent when the link is given up takes effect
        assert standstill is not None and standstill < 0.5, standstill
    else:
        # the documented limit (README, "kept moving"): the stop cannot reach it, it keeps its last speed
        assert standstill is None, standstill
    assert resumed(rows, VICTIM, FAULT_START + 3.0)
    # the victim is controlled again at the end and converges: the run is a success
    assert max_error(rows, VICTIM, DURATION - 2, DURATION) < 0.02
    assert summary["verdict"] == "OK", summary["verdict"]


def test_disconnect_releases_the_node_while_the_robot_is_away(runs):
    rows, _ = runs("disconnect and reconnect")
    away = [r for r in rows if r["robot"] == VICTIM and FAULT_START + 0.1 < r["t"] < FAULT_START + 1.9]
    assert away and all(r["mode"] == "stopped" and "link failed" in r.get("safety", "") for r in away)


def test_blocked_motor_stops_the_robot_for_good_with_a_message(runs):
    rows, summary = runs("blocked motor")
    assert_others_go_on(rows, summary)
    delay = time_to_stop(rows, VICTIM)
    assert delay is not None and 0.9 <= delay <= 1.3
    messages = [e["event"] for e in summary["events"] if e["robot"] == VICTIM]
    assert any("left motor blocked" in m for m in messages), messages
    assert not resumed(rows, VICTIM, FAULT_START + 1.3)
    # the safety did its job, the formation did not: a person must come, the run FAILED (exit 1)
    assert any(m.startswith("stuck: ") for m in messages), messages
    assert summary["robots"][VICTIM]["holds_node"] is False and not summary["ok"]
    assert (
        summary["verdict"].startswith("FAILED: robot 1 not on its node (")
        and "stopped: motor blocked" in (summary["verdict"])
    )


def test_dropped_camera_frames_stop_every_robot_within_one_period(runs):
    rows, summary = runs("camera frames dropped")
    assert summary["collisions"]["total"] == 0 and summary["verdict"] == "OK", summary["verdict"]
    for robot in ("1", "2", "3"):
        delay = time_to_stop(rows, robot)
        # the last frame came up to one frame (40 ms) before the drop; stop when it is 200 ms old, at a period
        assert delay is not None and 0.2 - 0.04 <= delay <= 0.2 + 0.021, (robot, delay)
        assert resumed(rows, robot, FAULT_START + 0.5)


def test_an_occluded_marker_stops_only_that_robot(runs):
    rows, summary = runs("one marker occluded")
    assert summary["collisions"]["total"] == 0 and summary["verdict"] == "OK", summary["verdict"]
    delay = time_to_stop(rows, VICTIM)
    assert delay is not None and 0.2 - 0.04 <= delay <= 0.2 + 0.021
    assert resumed(rows, VICTIM, FAULT_START + 1.0)
    for robot in OTHERS:
        assert time_to_stop(rows, robot) is None
        assert max_error(rows, robot, FAULT_START, FAULT_START + 2) < 0.02


def test_a_duplicated_marker_id_does_not_move_the_robot(runs):
    rows, summary = runs("a marker id seen twice")
    assert summary["collisions"]["total"] == 0 and summary["verdict"] == "OK", summary["verdict"]
    assert time_to_stop(rows, VICTIM) is None
    during = [r for r in rows if r["robot"] == VICTIM and FAULT_START <= r["t"] < FAULT_START + 2 and "x" in r]
    assert during and max(abs(r["x"] - r["x_true"]) + abs(r["y"] - r["y_true"]) for r in during) < 0.01


def test_low_battery_stops_the_robot_within_three_periods_with_a_message(runs):
    rows, summary = runs("low battery")
    messages = [e["event"] for e in summary["events"] if e["robot"] == VICTIM]
    assert any(m.startswith("battery low: 6.50 V < 6.80 V") for m in messages), messages
    # the first reading is at the first period, confirmed by two more, one per period
    delay = time_to_stop(rows, VICTIM, start=0.0)
    assert delay is not None and delay <= 0.061, delay
    assert not resumed(rows, VICTIM, 0.1)
    assert_others_go_on(rows, summary)
    assert "robot 1 not on its node (" in summary["verdict"] and "stopped: battery low" in summary["verdict"]


def test_with_the_camera_a_link_that_comes_back_is_turned_there_and_back_and_a_hidden_marker_turns_it_again():
    """A reconnect under the camera: the robot is turned there and back before it rejoins; its marker
    hidden in the middle of the turn (a review: that refused the right robot for good, saying it was
    another) starts the turn again, and it rejoins once the camera saw it all."""
    from hil.faults import Fault

    link = {"disconnect": True, "start": FAULT_START, "stop": FAULT_START + 2}
    _, plain = run_with_fault(Fault("disconnect under the camera", link=link, camera_mode=True))
    events = [e for e in plain["events"] if e["robot"] == VICTIM]
    back = next(e["t"] for e in events if "turning on the spot" in e["event"])
    joined = next(e for e in events if "rejoining with priority" in e["event"])
    assert joined["event"].startswith("its marker turned 0.") and joined["t"] == pytest.approx(back + 1.8, abs=0.03)
    hidden = [{"kind": "occlude", "marker": 1, "start": back + 0.4, "stop": back + 0.7}]
    fault = Fault("disconnect, marker hidden mid-check", link=link, camera=hidden, camera_mode=True)
    rows, summary = run_with_fault(fault)
    events = [e for e in summary["events"] if e["robot"] == VICTIM]
    assert not any(e["event"].startswith("not rejoining") for e in events), events
    again = next(e for e in events if "rejoining with priority" in e["event"])
    assert again["t"] > back + 0.7 + 1.8 - 0.05, events  # a whole turn after the marker came back
    assert summary["failed_robots"] == {} and summary["collisions"]["total"] == 0
    turned = [r for r in rows if r["robot"] == VICTIM and back <= r["t"] < again["t"]]
    assert all(r["mode"] == "stopped" and r["v"] == 0 for r in turned)
