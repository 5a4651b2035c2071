"""bridge.runlog: a summary that cannot say success when there was none."""

from __future__ import annotations

import math

import pytest

from bridge.cli import _describe_robot
from bridge.control.avoidance import Circle
from bridge.runlog import SummaryBuilder, stop_kind

PERIOD = 0.02


def run(rows_at, until: float, robots=("1",), **build):
    """A SummaryBuilder fed ``rows_at(t)`` (rows of one step) every period from 0 to ``until`` s; its summary."""
    summary = SummaryBuilder()
    for rid in robots:
        summary.robot(rid, 0.0)
    for k in range(round(until / PERIOD) + 1):
        t = k * PERIOD
        summary.record_rows(rows_at(t), PERIOD)
        summary.steps += 1
    reason, stuck = build.pop("reason", "duration reached"), build.pop("stuck", None)
    return summary, summary.build(until, reason, {"events": [], **build}, stuck)


def attract(rid: str, t: float, d: float, node: int | None = 0) -> dict:
    return {"t": t, "robot": rid, "mode": "attract", "node": node, "d": d, "safety": ""}


def stopped(rid: str, t: float, d: float, reason: str, node: int | None = 0) -> dict:
    return {"t": t, "robot": rid, "mode": "stopped", "node": node, "d": d, "safety": reason}


def test_a_robot_on_its_node_for_the_last_second_holds_it_and_the_run_is_ok():
    _, result = run(lambda t: [attract("1", t, max(0.005, 0.5 - 0.1 * t))], 10.0)
    assert result["robots"]["1"]["holds_node"] is True
    assert result["ok"] is True and result["verdict"] == "OK"


def test_a_robot_that_arrives_in_the_last_second_does_not_hold_yet():
    _, result = run(lambda t: [attract("1", t, 0.5 if t < 9.5 else 0.01)], 10.0)
    stats = result["robots"]["1"]
    assert stats["holds_node"] is False and stats["settle_time"] == pytest.approx(9.48)
    assert result["verdict"] == "FAILED: robot 1 not on its node (within 2 cm for less than the last 1 s)"


def test_a_robot_the_camera_lost_at_the_end_is_not_known_to_hold_its_node():
    """Not "within 2 cm for less than the last 1 s": its place is not known, and the verdict says so."""
    _, result = run(
        lambda t: [attract("1", t, 0.01) if t < 9.5 else stopped("1", t, math.nan, "no pose: robot not seen")], 10.0
    )
    assert result["robots"]["1"]["holds_node"] is False
    assert result["verdict"] == ("FAILED: robot 1 not on its node (not seen at the end, so not known to hold it)")


def test_a_run_shorter_than_a_second_holds_a_node_it_never_left():
    _, result = run(lambda t: [attract("1", t, 0.003)], 0.6)
    assert result["robots"]["1"]["holds_node"] is True and result["ok"]


def test_a_robot_whose_node_disappeared_has_none_to_hold():
    def rows(t: float) -> list[dict]:
        return [attract("1", t, 0.01), attract("2", t, 0.01) if t < 5 else attract("2", t, math.nan, None)]

    _, result = run(rows, 10.0, robots=("1", "2"))
    assert result["robots"]["2"]["holds_node"] is None and result["robots"]["2"]["final_error"] is None
    assert result["verdict"] == "OK"


def test_safety_stops_are_timed_by_kind_and_name_why_a_robot_is_off_its_node():
    def rows(t: float) -> list[dict]:
        if t < 2.0:
            return [attract("1", t, 1.5 - 0.2 * t)]
        if t < 4.0 - 1e-9:
            return [stopped("1", t, 1.1, f"pose {300 + t:.0f} ms old (limit 200 ms)")]
        return [stopped("1", t, 1.1, f"0.{int(t * 10) % 5} cm from a obstacle body (limit 0.5 cm)")]

    _, result = run(rows, 49.98, stuck={"1": 45.0})
    stats = result["robots"]["1"]
    assert stats["stopped_time"] == pytest.approx(48.0, abs=0.03)
    assert stats["stopped_reasons"] == {
        "pose too old": pytest.approx(2.0, abs=0.03),
        "next to an obstacle": pytest.approx(46.0, abs=0.03),
    }
    assert stats["holds_node"] is False and stats["stuck_time"] == 45.0
    assert result["ok"] is False
    assert (
        result["verdict"]
        == "FAILED: robot 1 not on its node (1.10 m off, stopped: next to an obstacle), robot 1 stuck 45 s"
    )


def test_the_verdict_names_every_failure_and_counts_collisions_on_truth():
    summary = SummaryBuilder()
    for rid in ("3", "4"):
        summary.robot(rid, 0.0)
    summary.record_rows([attract("3", 0.0, 1.1), attract("4", 0.0, 0.005)], PERIOD)
    summary.record_clearances({"3": (1.0, 1.0), "4": (2.0, 1.0)}, [Circle("obstacle 0", 2.0, 1.1, 0.05)], 0.065)
    result = summary.build(0.0, "duration reached", {"events": []}, {"4": 45.2})
    assert result["collisions"]["total"] == 1
    assert result["verdict"] == "FAILED: robot 3 not on its node (1.10 m off), robot 4 stuck 45 s, 1 collision"


def test_a_robot_whose_link_is_down_at_the_end_does_not_hold_its_node():
    def rows(t: float) -> list[dict]:
        if t < 3:
            return [attract("1", t, 0.005)]
        return [{"t": t, "robot": "1", "mode": "stopped", "safety": "link failed: LinkClosed: gone"}]

    _, result = run(rows, 5.0, failed_robots={"1": "LinkClosed: gone"})
    assert result["robots"]["1"]["holds_node"] is False
    assert result["robots"]["1"]["stopped_reasons"] == {"link failed": pytest.approx(2.0, abs=0.03)}
    assert result["verdict"] == "FAILED: robot 1 not on its node (link down)"


def test_a_robot_whose_agent_is_out_is_said_so_not_link_down():
    """A newcomer's SIGKILLed agent: main's verdict blamed the link, and the stop reason carried a
    placeholder ("agent out (no state for # ms)")."""

    def rows(t: float) -> list[dict]:
        if t < 3:
            return [attract("1", t, 0.005)]
        return [{"t": t, "robot": "1", "mode": "stopped", "safety": "agent out (no state for 513 ms)"}]

    _, result = run(rows, 5.0, failed_robots={"1": "agent out (no state for 513 ms)"})
    assert result["robots"]["1"]["stopped_reasons"] == {"agent out": pytest.approx(2.0, abs=0.03)}
    assert result["verdict"] == "FAILED: robot 1 not on its node (agent out)"
    # its place is not known since: not "settled 5.0 s after start, final error 0.005 m" (the run's
    # end and the error from before its agent died, as a newcomer's trial printed)
    stats = result["robots"]["1"]
    assert stats["settle_time"] is None and stats["final_error"] is None
    assert stats["last_known_error"] == {"t": pytest.approx(2.98), "error": 0.005}
    assert "settled never, final error – (last known 0.005 m at t=2.98 s)" in _describe_robot(stats)


def test_an_agent_waiting_for_the_bridge_is_not_safety_stopped():
    """Every healthy robot of a distributed run printed "safety-stopped 0.0 s (waiting for the
    bridge's structure 0.0 s)": its first period, before the bridge's first structure reached it."""

    def rows(t: float) -> list[dict]:
        if t < 0.05:
            return [{"t": t, "robot": "1", "mode": "stopped", "safety": "waiting for the bridge's structure"}]
        return [attract("1", t, 0.005)]

    _, result = run(rows, 3.0)
    assert result["robots"]["1"]["stopped_time"] == 0 and result["robots"]["1"]["stopped_reasons"] == {}
    assert "safety-stopped" not in _describe_robot(result["robots"]["1"]) and result["verdict"] == "OK"


def test_a_run_that_ended_early_is_not_ok_and_keeps_the_existing_keys():
    _, result = run(lambda t: [attract("1", t, 0.005)], 3.0, reason="interrupted (SIGINT)")
    assert result["verdict"] == "FAILED: ended early (interrupted (SIGINT))"
    for key in ("end_time", "end_reason", "steps", "collisions", "overruns", "robots", "events"):
        assert key in result
    for key in ("settle_time", "settle_time_after_start", "final_error", "min_obstacle_clearance", "switches"):
        assert key in result["robots"]["1"]


@pytest.mark.parametrize(
    ("reason", "kind"),
    [
        ("pose 512 ms old (limit 200 ms)", "pose too old"),
        ("no pose: robot not seen", "not seen"),
        ("outside the arena by 1.2 cm", "outside the arena"),
        ("0.3 cm from a robot body (limit 0.5 cm)", "next to a robot"),
        ("battery low: 6.50 V < 6.80 V", "battery low"),
        ("left motor blocked: measured speed under 30% of the set-point for 1.0 s", "motor blocked"),
        ("link failed: LinkTimeout: no answer", "link failed"),
        ("a new reason at 1.5 m", "a new reason at # m"),
    ],
)
def test_stop_kinds(reason, kind):
    assert stop_kind(reason) == kind


def test_clearances_of_many_robots_at_once_are_those_of_the_pair_loop(monkeypatch):
    """40 robots crowding and parting over 60 steps, some absent now and then: the all-pairs computation
    gives every robot the same minimum clearances and contacts, and the run the same collision count."""
    import random

    import bridge.runlog

    def feed(summary: SummaryBuilder) -> list[tuple]:
        rng = random.Random(14)
        xy = {str(i): [rng.uniform(0, 1.5), rng.uniform(0, 1.0)] for i in range(40)}
        for rid in xy:
            summary.robot(rid, 0.0)
        for _ in range(60):
            for point in xy.values():
                point[0] += rng.uniform(-0.03, 0.03)
                point[1] += rng.uniform(-0.03, 0.03)
            seen = {rid: (p[0], p[1]) for rid, p in xy.items() if rng.random() > 0.1}
            summary.record_clearances(seen, [Circle("o", 0.7, 0.5, 0.05)], 0.065)
        return [
            (rid, s.min_robot_clearance, s.min_obstacle_clearance, sorted(s.in_robot_contact))
            for rid, s in sorted(summary.robots.items())
        ]

    at_once = SummaryBuilder()
    expected = feed(at_once)
    monkeypatch.setattr(bridge.runlog, "VECTOR_CLEARANCES", 10**9)
    one_by_one = SummaryBuilder()
    assert feed(one_by_one) == expected
    assert at_once.collisions == one_by_one.collisions and at_once.collisions["robot_robot"] > 5


def test_nearest_gaps_among_a_few_candidates_are_the_all_pairs_gaps(monkeypatch):
    """At scale each robot's nearest gap is looked for among its nearest centres (a k-d tree): the same
    floats as all pairs, with crowds, twins on one spot, a lone robot and a ring of equally near ones."""
    import math
    import random

    import numpy as np

    import bridge.runlog

    rng = random.Random(3)
    points = [(rng.uniform(0, 3), rng.uniform(0, 3)) for _ in range(250)]
    points += [points[0], (40.0, 40.0)]  # twins, and one far from everyone
    points += [(10 + 0.2 * math.cos(a * math.pi / 6), 10 + 0.2 * math.sin(a * math.pi / 6)) for a in range(12)]
    points.append((10.0, 10.0))  # 12 equally near robots around it: more than the candidates
    xy = np.array(points)
    body = 0.065
    all_pairs = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1]) - 2 * body
    np.fill_diagonal(all_pairs, np.inf)
    assert len(xy) >= bridge.runlog.NEAREST_CLEARANCES
    nearest, gaps = bridge.runlog.nearest_gaps(xy, body)
    assert nearest.tobytes() == all_pairs.min(axis=1).tobytes()
    for i in (0, 1, 250, 251, len(xy) - 1):
        assert gaps(i).tobytes() == all_pairs[i].tobytes()
    monkeypatch.setattr(bridge.runlog, "NEAREST_CLEARANCES", 10**9)  # the all-pairs path itself
    nearest_all, gaps_all = bridge.runlog.nearest_gaps(xy, body)
    assert nearest_all.tobytes() == nearest.tobytes() and gaps_all(5).tobytes() == all_pairs[5].tobytes()


def test_a_robot_whose_agent_is_out_and_out_of_reach_is_not_called_stopped():
    """A by-hand agent SIGKILLed: its robot drove on into an obstacle while the summary said
    'safety-stopped 24.1 s (agent out)' (a newcomer's trial)."""
    reason = "agent out (no state for 513 ms): not stopped, may still be moving"

    def rows(t: float) -> list[dict]:
        return [attract("1", t, 0.005)] if t < 3 else [{"t": t, "robot": "1", "mode": "stopped", "safety": reason}]

    _, result = run(rows, 5.0, failed_robots={"1": reason})
    stats = result["robots"]["1"]
    assert stats["stopped_time"] == 0 and stats["stopped_reasons"] == {} and stats["last_stop"] == ""
    assert result["verdict"] == "FAILED: robot 1 not on its node (agent out, not stopped: may still be moving)"
    assert "safety-stopped" not in _describe_robot(stats)
