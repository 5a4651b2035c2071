"""The runtime against a fake platform: only the seam, no emulator, no ports, virtual time."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable

import pytest
import yaml

from bridge.config import Config, parse_config
from bridge.control.pose import Pose
from bridge.links import INCONCLUSIVE, RejoinCheck
from bridge.platform import Platform
from bridge.poses import OdometryPoses
from bridge.runlog import RunLog
from bridge.runtime import RunInterrupted, Runtime, scale_speeds
from bridge.workers import Pending
from khepera import KheperaError, LinkClosed, LinkTimeout, VirtualClock
from khepera.protocol import WheelPair
from khepera.units import profile_for_version, wheel_speeds

SCENE = """
control_period: 0.02
arena: {x_min: 0.0, x_max: 3.0, y_min: 0.0, y_max: 2.0}
robots:
  - {id: "1", priority: 1}
  - {id: "2", priority: 2}
formation: {nodes: [{distance: 0.3, angle: 3.14159}, {distance: 0.3, angle: 1.5708}]}
trajectory: {type: line, start: [1.0, 1.0], heading: 0.0, speed: 0.02}
"""


class FakeDriver:
    """What the runtime asks of a robot's driver, on the fake platform's clock; fails on request."""

    def __init__(self, clock: VirtualClock, fail: Callable[[float], bool] = lambda t: False) -> None:
        self.clock = clock
        self.profile = profile_for_version(3)
        self.fail = fail
        self.closed = False
        self.setpoint = WheelPair(0, 0)
        self.velocity = (0.0, 0.0)
        self.stops = 0

    def _check(self) -> None:
        if self.closed:
            raise KheperaError("closed")
        if self.fail(self.clock.now()):
            raise LinkTimeout("no answer")

    def set_velocity(self, v: float, omega: float) -> WheelPair:
        self._check()
        self.velocity = (v, omega)
        left, right = wheel_speeds(v, omega)
        self.setpoint = WheelPair(round(self.profile.mps_to_speed(left)), round(self.profile.mps_to_speed(right)))
        return self.setpoint

    def stop(self) -> None:
        self._check()
        self.velocity = (0.0, 0.0)
        self.setpoint = WheelPair(0, 0)
        self.stops += 1

    def battery_reading(self, what: str) -> float:
        self._check()
        return 7.9

    def read_speed(self) -> WheelPair:
        self._check()
        return self.setpoint

    def close(self, *, stop: bool = True) -> None:
        self.closed = True


class FakePlatform(Platform):
    """Unicycles integrated from each driver's last (v, ω); poses stamped now unless a test says otherwise."""

    def __init__(self, config: Config, *, fail: dict[str, Callable[[float], bool]] | None = None) -> None:
        super().__init__()
        self.config = config
        self.clock = VirtualClock()
        self.ports = {r.robot_id: f"fake:{r.robot_id}" for r in config.robots}
        self.state = {"1": [0.5, 0.8, 0.0], "2": [0.6, 1.3, 0.0]}
        self.fail = fail or {}
        self.opened: dict[str, int] = {}
        self.pose_age: Callable[[str, float], float] = lambda rid, t: 0.0
        self.before_wait: Callable[[float], None] = lambda t: None
        self.released = False
        self._open_all()

    def _open(self, robot_id: str) -> FakeDriver:  # type: ignore[override]
        self.opened[robot_id] = self.opened.get(robot_id, 0) + 1
        return FakeDriver(self.clock, self.fail.get(robot_id, lambda t: False))

    def poses(self) -> dict[str, Pose]:
        now = self.clock.now()
        return {rid: Pose(x, y, th, now - self.pose_age(rid, now)) for rid, (x, y, th) in self.state.items()}

    def wait_until(self, t: float) -> float:
        self.before_wait(t)
        dt = t - self.clock.now()
        for rid, pose in self.state.items():
            driver = self._drivers.get(rid)
            v, omega = driver.velocity if driver is not None else (0.0, 0.0)
            pose[0] += v * dt * math.cos(pose[2])
            pose[1] += v * dt * math.sin(pose[2])
            pose[2] += omega * dt
        self.clock.advance_to(t)
        return 0.0

    def _release(self) -> None:
        self.released = True


def _config() -> Config:
    return parse_config(yaml.safe_load(SCENE), "scene.yaml")


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as file:
        return list(csv.DictReader(file))


def test_a_run_reaches_its_duration_and_ends_with_a_stop_row_per_robot(tmp_path):
    platform = FakePlatform(_config())
    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(_config(), platform, log).run(1.0)
    log.close()
    rows = _rows(tmp_path / "run.csv")
    assert summary["end_reason"] == "duration reached"
    assert summary["steps"] == 51
    assert len(rows) == 51 * 2 + 2
    assert [(r["robot"], r["mode"], r["left"], r["right"]) for r in rows[-2:]] == [
        ("1", "stopped", "0", "0"),
        ("2", "stopped", "0", "0"),
    ]
    assert all(r["mode"] == "attract" for r in rows[:-2])
    assert all(platform.driver(rid).stops == 1 for rid in ("1", "2"))


class CameraPlatform(FakePlatform):
    """Poses as a camera gives them; with ``other_robot``, robot 1's reopened port reaches another robot
    (its driver's commands move nothing the camera sees)."""

    def __init__(self, config: Config, *, other_robot: bool, fail: dict[str, Callable[[float], bool]]) -> None:
        self.other_robot = other_robot
        super().__init__(config, fail=fail)

    @property
    def poses_from(self) -> str:
        return "camera"

    @property
    def has_camera(self) -> bool:
        return True

    def wait_until(self, t: float) -> float:
        if self.other_robot and self.opened.get("1", 0) > 1:
            self._drivers["1"].velocity = (0.0, 0.0)  # what robot 1's port drives is not robot 1
        return super().wait_until(t)


@pytest.mark.parametrize("other_robot", [False, True], ids=["same robot", "another robot"])
def test_where_a_camera_sees_the_robots_a_link_that_comes_back_turns_its_robot_first(tmp_path, other_robot):
    platform = CameraPlatform(_config(), other_robot=other_robot, fail={"1": lambda t: 0.2 <= t < 0.5})
    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(_config(), platform, log).run(3.5)
    log.close()
    events = [(e["t"], e["robot"], e["event"]) for e in summary["events"]]
    assert events[2][:2] == (0.7, "1") and "turning on the spot, to see that its reopened link" in events[2][2]
    rows = [r for r in _rows(tmp_path / "run.csv")[:-2] if r["robot"] == "1"]
    check = [r for r in rows if 0.7 <= float(r["t"]) < 2.5 - 1e-9]  # 0.75 s one way, 0.75 s back, 0.3 s still
    assert check and all(r["mode"] == "stopped" and "to rejoin: turning" in r["safety"] for r in check)
    assert all(float(r["v"]) == 0 for r in check)
    assert [float(r["omega"]) for r in check[::5]] == pytest.approx([0.8] * 8 + [-0.8] * 7 + [0.0] * 3)
    after = [r for r in rows if float(r["t"]) >= 2.5]
    if other_robot:
        assert events[3][:2] == (2.5, "1") and events[3][2].startswith("not rejoining: its marker did not turn")
        assert "robot 1 itself may still be moving at its last speed" in events[3][2]
        assert all(r["mode"] == "stopped" and float(r["v"] or 0) == 0 for r in after)
        assert list(summary["failed_robots"]) == ["1"] and "may still be moving" in summary["failed_robots"]["1"]
        assert platform.opened["1"] == 2  # not tried again: the port would reach that robot again
    else:
        assert events[3][:2] == (2.5, "1") and events[3][2].startswith("its marker turned 0.6")
        assert events[3][2].endswith("rad and back: the same robot; rejoining with priority 3")
        assert any(r["mode"] == "attract" for r in after) and summary["failed_robots"] == {}


def _spun(check: RejoinCheck, rate: float, seconds: float = 2.0) -> str | None:
    """Feed ``check`` the marker of a robot that spins on at ``rate`` rad/s whatever it is told, every
    20 ms from the check's start; its verdict at the end."""
    theta, t = 0.0, check.since
    while t < check.since + seconds:
        check.see(t, Pose(0.5, 1.0, math.remainder(theta, math.tau), t), True)
        theta += rate * 0.02
        t = round(t + 0.02, 9)
    return check.verdict(t)


@pytest.mark.parametrize("rate", [0.3, 0.5, 0.8, -4.0, 6.0])
def test_a_lost_robot_spinning_on_at_its_last_speed_does_not_pass_for_the_robot_its_port_reaches(rate):
    """A review: a robot left spinning (its stop never sent) passed a one-way turn whatever the port
    reached, at 0.5 rad/s, and at -4 rad/s through the heading's wrap; told to turn there and back, it cannot."""
    verdict = _spun(RejoinCheck("2", "/dev/ttyUSB1", 1.0, 1), rate)
    assert verdict, verdict
    assert verdict.startswith(("its marker did not turn", "its marker turned")), verdict


@pytest.mark.parametrize("v", [0.0, 0.05])
def test_a_robot_that_turns_there_and_back_when_told_passes_and_one_that_also_drives_does_not(v):
    check = RejoinCheck("2", "/dev/ttyUSB1", 1.0, 1)
    x = theta = 0.0
    t = 1.0
    while t < 2.9:
        check.see(t, Pose(x, 1.0, theta, t), True)
        theta += check.omega(t) * 0.02
        x += v * 0.02
        t = round(t + 0.02, 9)
    verdict = check.verdict(t)
    assert check.peak == pytest.approx(0.6, abs=0.03)
    assert verdict == "" if v == 0 else "rad and 9 cm from where it began" in verdict, verdict


def test_a_rejoin_check_the_camera_cannot_watch_starts_again_then_gives_up_inconclusive():
    check = RejoinCheck("2", "/dev/ttyUSB1", 1.0, 1)
    for k in range(40):  # 0.8 s of a good turn, then the marker hidden for good
        check.see(1.0 + k * 0.02, Pose(0.5, 1.0, check.omega(1.0 + k * 0.02) * k * 0.02, 1.0 + k * 0.02), True)
    check.see(1.8, None, True)
    assert check.since == 1.8 and check.first is None  # a new try
    assert check.verdict(5.9) is None
    verdict = check.verdict(6.0)
    assert verdict is not None and verdict.startswith(INCONCLUSIVE), verdict


def test_a_run_that_ends_while_a_link_that_came_back_is_checked_says_its_robot_may_still_be_moving(tmp_path):
    """A newcomer's trial: a run ended (Ctrl-C, SIGHUP, its duration) while a robot was being turned;
    its stop at the end went to whatever the reopened port reached, and the summary no longer said that
    the lost robot, whose last stop never went out, might still be driving: it was, 4 times in 4."""
    platform = CameraPlatform(_config(), other_robot=True, fail={"1": lambda t: 0.2 <= t < 0.5})
    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(_config(), platform, log).run(1.2)  # the check runs from 0.7 s to 2.5 s
    log.close()
    assert "turning on the spot" in summary["events"][-1]["event"]
    why = summary["failed_robots"]["1"]
    assert why == "link back, the check that it reaches the same robot unfinished: not stopped, may still be moving"
    assert "robot 1 not on its node (rejoin check unfinished, not stopped: may still be moving)" in summary["verdict"]
    last = _rows(tmp_path / "run.csv")[-2]
    assert last["robot"] == "1" and last["mode"] == "stopped" and last["safety"] == why


def test_a_stale_pose_stops_that_robot_alone_until_poses_are_fresh(tmp_path):
    platform = FakePlatform(_config())
    platform.pose_age = lambda rid, t: 0.5 if rid == "1" and 0.2 <= t < 0.4 else 0.0
    log = RunLog(tmp_path / "run.csv")
    Runtime(_config(), platform, log).run(0.6)
    log.close()
    rows = [r for r in _rows(tmp_path / "run.csv")[:-2]]
    for row in rows:
        stale = row["robot"] == "1" and 0.2 <= float(row["t"]) < 0.4 - 1e-9
        assert (row["mode"] == "stopped") == stale, row
        if stale:
            assert "500 ms old" in row["safety"] and float(row["v"]) == 0.0


def test_a_failed_link_leaves_alone_and_rejoins_with_the_lowest_priority(tmp_path):
    platform = FakePlatform(_config(), fail={"1": lambda t: 0.2 <= t < 0.5})
    log = RunLog(tmp_path / "run.csv")
    runtime = Runtime(_config(), platform, log)
    summary = runtime.run(1.2)
    log.close()
    events = [(e["t"], e["robot"], e["event"].split(":")[0]) for e in summary["events"]]
    assert events[0] == (0.2, "1", "link failed, leaving the formation")
    # its last stop met the dead link too: the robot may be driving on, and the run says so at once
    assert events[1] == (0.2, "1", "its last stop could not be sent (no answer)")
    assert "it may still be moving at its last speed; stop it by hand" in summary["events"][1]["event"]
    assert events[2][:2] == (0.7, "1") and "rejoining with priority 3" in summary["events"][2]["event"]
    assert platform.opened == {"1": 2, "2": 1}
    assert runtime.priorities["1"] == 3
    rows = _rows(tmp_path / "run.csv")[:-2]
    gap = [r for r in rows if r["robot"] == "1" and 0.2 <= float(r["t"]) < 0.7 - 1e-9]
    assert gap and all(r["mode"] == "stopped" and r["safety"].startswith("link failed") for r in gap)
    assert gap[-1]["safety"].endswith("not stopped, may still be moving") and gap[-1]["x"]  # and where it is seen
    assert all(r["mode"] == "attract" for r in rows if r["robot"] == "2")
    assert summary["failed_robots"] == {}


def test_a_link_that_lags_counts_as_failed(tmp_path):
    class Slow(FakePlatform):
        def link_lag(self, robot_id: str, since: float) -> float:
            return 0.15 if robot_id == "2" else 0.0

    log = RunLog(None)
    summary = Runtime(_config(), Slow(_config()), log).run(0.1)
    assert summary["events"][0]["robot"] == "2"
    assert "lags 150 ms" in summary["events"][0]["event"]
    assert summary["overruns"]["link"] == 1


def test_an_interruption_stops_every_robot_and_completes_the_summary(tmp_path):
    platform = FakePlatform(_config())

    def interrupt(t: float) -> None:
        if t >= 0.5:
            raise RunInterrupted("interrupted (SIGTERM)")

    platform.before_wait = interrupt
    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(_config(), platform, log).run(5.0)
    log.close()
    assert summary["end_reason"] == "interrupted (SIGTERM)"
    assert summary["end_time"] == pytest.approx(0.5)
    assert all(platform.driver(rid).stops == 1 for rid in ("1", "2"))
    assert [r["mode"] for r in _rows(tmp_path / "run.csv")[-2:]] == ["stopped", "stopped"]


def test_an_error_mid_run_still_stops_every_robot_and_says_why(tmp_path):
    platform = FakePlatform(_config())

    def broken(t: float) -> None:
        if t >= 0.3:
            raise RuntimeError("camera thread died")

    platform.before_wait = broken
    runtime = Runtime(_config(), platform, RunLog(None))
    summary = runtime.run(5.0)
    assert summary["end_reason"] == "error: RuntimeError: camera thread died"
    assert isinstance(runtime.error, RuntimeError)
    assert all(platform.driver(rid).stops == 1 for rid in ("1", "2"))


def test_clearances_come_from_ground_truth_when_the_platform_offers_it():
    class Truthful(FakePlatform):
        def truth(self) -> dict[str, Pose]:
            now = self.clock.now()
            return {"1": Pose(1.0, 1.0, 0.0, now), "2": Pose(1.05, 1.0, 0.0, now)}  # bodies overlap

    truthful = Runtime(_config(), Truthful(_config()), RunLog(None)).run(0.1)["collisions"]
    assert truthful["robot_robot"] == 1 and truthful["measured_on"] == "truth"
    estimated = Runtime(_config(), FakePlatform(_config()), RunLog(None)).run(0.1)["collisions"]
    assert estimated["robot_robot"] == 0 and estimated["measured_on"] == _config().pose_source  # its own poses


def test_speed_scale_slows_the_controller_and_the_trajectory():
    config = _config()
    slow = scale_speeds(config, 0.5)
    assert slow.controller.v_max == pytest.approx(config.controller.v_max / 2)
    assert slow.formation.trajectory.speed == pytest.approx(config.formation.trajectory.speed / 2)
    assert scale_speeds(config, 1.0) is config
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        scale_speeds(config, 1.5)


def test_a_full_disk_mid_run_is_an_orderly_stop_with_its_reason(tmp_path):
    import errno

    class FullDisk(RunLog):
        def __init__(self) -> None:
            super().__init__(None)
            self.steps = 0

        def write_step(self, rows):
            self.steps += 1
            if self.steps > 10:
                raise OSError(errno.ENOSPC, "No space left on device")

    platform = FakePlatform(_config())
    runtime = Runtime(_config(), platform, FullDisk())
    summary = runtime.run(5.0)
    assert summary["end_reason"] == "error: OSError: [Errno 28] No space left on device"
    assert summary["end_time"] == pytest.approx(0.2)
    assert all(platform.driver(rid).stops == 1 for rid in ("1", "2"))


def test_a_robot_that_makes_no_progress_is_reported_stuck_as_it_happens(caplog):
    platform = FakePlatform(_config())
    platform.pose_age = lambda rid, t: 0.5 if rid == "2" else 0.0  # robot 2 is never seen fresh: always stopped
    summary = Runtime(_config(), platform, RunLog(None)).run(11.0)
    stuck = [e for e in summary["events"] if e["event"].startswith("stuck:")]
    assert [(e["t"], e["robot"]) for e in stuck] == [(10.0, "2")]
    assert stuck[0]["event"].endswith("m from node 1, no progress for 10.0 s (stopped)")
    assert "robot 2: stuck: " in caplog.text  # logged when it happens, not only in the summary
    robot = summary["robots"]["2"]
    assert robot["holds_node"] is False and robot["stuck_time"] == pytest.approx(11.0)
    assert robot["stopped_time"] == pytest.approx(11.02) and set(robot["stopped_reasons"]) == {"pose too old"}
    assert summary["ok"] is False and summary["verdict"].startswith("FAILED: robot 2 not on its node (")
    assert "(pose too old at the end, so not known to hold it; last seen 0.6" in summary["verdict"]
    assert summary["verdict"].endswith("m from it), robot 2 stuck 11 s")
    assert summary["robots"]["1"]["holds_node"] is True and summary["robots"]["1"]["stuck_time"] == 0.0


def test_a_robot_whose_node_disappears_has_no_node_to_hold():
    data = yaml.safe_load(SCENE)
    data["formation"]["nodes"][1]["active_until"] = 1.0
    config = parse_config(data, "scene.yaml")
    summary = Runtime(config, FakePlatform(config), RunLog(None)).run(6.0)
    assert summary["robots"]["2"]["holds_node"] is None
    assert summary["robots"]["1"]["holds_node"] is True
    assert summary["verdict"] == "OK"


class _Later:
    """A job on a hung link: done once the link answers again (a worker stuck in a call, in virtual time)."""

    def __init__(self, job: Callable[[], object]) -> None:
        self.job = job
        self.outcome: Pending[object] | None = None
        self.started = False
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = not self.started  # a call under way cannot be taken back

    def done(self) -> bool:
        return self.outcome is not None

    def result(self) -> object:
        assert self.outcome is not None
        return self.outcome.result()


class HungLink(FakePlatform):
    """Robot 1's link hangs while ``hung(t)``: its jobs wait, in order, as they would on its worker thread."""

    def __init__(self, config: Config, hung: Callable[[float], bool]) -> None:
        self.hung = hung
        self.queue: list[_Later] = []
        self.waits: list[float] = []
        self.stopping = False
        self.skipped = 0
        super().__init__(config)

    def submit(self, robot_id, job):
        if robot_id != "1" or not (self.queue or self.hung(self.clock.now())):
            return Pending.run(job)
        later = _Later(job)
        later.started = not self.queue  # the first in line is the call the worker is stuck in
        self.queue.append(later)
        return later

    def wait_for(self, pendings, deadline):
        if not self.stopping:
            self.waits.append(deadline - self.clock.now())
        return all(p.done() for p in pendings)  # time does not pass while the loop waits

    def stop_all(self):
        self.stopping = True  # the end of the run: waiting up to STOP_WAIT for the stops is allowed
        return super().stop_all()

    def wait_until(self, t: float) -> float:
        while self.queue and not self.hung(t):
            later = self.queue.pop(0)
            if later.cancelled:
                self.skipped += 1
                later.outcome = Pending.failed(LinkClosed("cancelled"))
            else:
                later.outcome = Pending.run(later.job)
        return super().wait_until(t)


def test_a_hung_link_is_that_robots_failure_alone_and_the_loop_never_waits_on_it(tmp_path):
    data = yaml.safe_load(SCENE)
    data["safety"] = {"max_link_lag": 0.09}
    config = parse_config(data, "scene.yaml")
    platform = HungLink(config, hung=lambda t: 0.21 <= t < 0.89)
    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(config, platform, log).run(1.2)
    log.close()
    rows = _rows(tmp_path / "run.csv")[:-2]
    assert all(w <= config.control_period + 1e-9 for w in platform.waits)  # never longer than a period
    assert all(r["mode"] == "attract" and r["left"] for r in rows if r["robot"] == "2")  # robot 2 never noticed
    one = {round(float(r["t"]), 2): r for r in rows if r["robot"] == "1"}
    assert one[0.22]["left"] == "" and one[0.22]["mode"] == "attract"  # sent, not answered within its step
    assert one[0.24]["left"] == "" and one[0.24]["safety"] == ""  # queued behind it
    assert one[0.26]["safety"] == "link busy (40 ms): not sent" and one[0.26]["v"] == ""  # two on the link: no more
    assert one[0.3]["safety"] == "link busy (80 ms): not sent"
    assert one[0.34]["mode"] == "stopped" and one[0.34]["safety"].startswith("link failed")
    events = [(e["t"], e["robot"], e["event"]) for e in summary["events"]]
    failure = "link failed, leaving the formation: robot 1: no answer for 100 ms (more than max_link_lag)"
    assert events[0] == (0.32, "1", failure)
    # the last stop, the release and the reconnect attempt (due at 0.82) queue behind the hung call;
    # the loop polls the attempt and takes robot 1 back at the first step after it ended
    assert events[1][:2] == (0.9, "1") and "link back after 1 attempt(s)" in events[1][2]
    assert platform.skipped == 1  # the set-point queued behind the hung one was never sent
    assert summary["overruns"] == {"compute": 0, "link": 2}  # each exchange that took more than a period
    assert summary["failed_robots"] == {}
    assert one[0.88]["mode"] == "stopped" and one[0.92]["mode"] == "attract" and one[0.92]["left"]


def test_every_row_has_its_actual_time_beside_the_nominal_one(tmp_path):
    class Late(FakePlatform):
        def wait_until(self, t: float) -> float:
            lateness = max(0.0, self.clock.now() - t)
            super().wait_until(max(t, self.clock.now(), 0.35 if t >= 0.3 else 0.0))  # the wait for 0.3 overshoots
            return lateness

    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(_config(), Late(_config()), log).run(0.5)
    log.close()
    rows = _rows(tmp_path / "run.csv")
    for row in rows[:-2]:
        t = float(row["t"])
        assert float(row["t_actual"]) == pytest.approx(max(t, 0.35) if t >= 0.3 else t), row  # late, then catching up
    assert [float(r["t_actual"]) for r in rows[-2:]] == pytest.approx([0.5, 0.5])  # the stop rows: when they stopped
    assert summary["overruns"]["compute"] == 1  # the step at 0.32 began more than a period late


def test_an_answer_a_step_late_costs_no_step_the_next_set_point_waits_behind_it(tmp_path):
    platform = HungLink(_config(), hung=lambda t: 0.21 <= t < 0.25)  # robot 1 answers the 0.22 set-point at 0.26
    log = RunLog(tmp_path / "run.csv")
    summary = Runtime(_config(), platform, log).run(0.5)
    log.close()
    one = {round(float(r["t"]), 2): r for r in _rows(tmp_path / "run.csv")[:-2] if r["robot"] == "1"}
    assert one[0.24]["mode"] == "attract" and one[0.24]["safety"] == ""  # sent, behind the late one: not skipped
    assert one[0.24]["left"] == "" and one[0.26]["left"]
    assert not [r for r in one.values() if "busy" in r["safety"] or r["mode"] == "stopped"]
    assert summary["events"] == []


class EncoderDriver(FakeDriver):
    """A fake driver with encoder counters (pulses)."""

    counts = (0, 0)

    def reset_encoders(self) -> None:
        self.counts = (0, 0)

    def read_encoders(self) -> WheelPair:
        return WheelPair(*self.counts)


class EncoderPlatform(FakePlatform):
    def _open(self, robot_id: str) -> EncoderDriver:  # type: ignore[override]
        return EncoderDriver(self.clock)


def _odometry() -> tuple[EncoderPlatform, OdometryPoses]:
    """Wheel odometry on the fake platform with encoder counters, the robots placed apart."""
    scene = yaml.safe_load(SCENE)
    for k, robot in enumerate(scene["robots"]):
        robot["initial_pose"] = [0.5 + 0.5 * k, 1.0, 0.0]
    config = parse_config({**scene, "pose_source": "odometry"}, "scene.yaml")
    platform = EncoderPlatform(config)
    return platform, OdometryPoses(platform, config)


@pytest.mark.parametrize(
    ("travel", "stopped", "same"),
    [(0.015, True, True), (0.03, True, False), (0.2, False, True), (0.3, False, False)],
    ids=["stopped, nudged", "stopped, moved", "driving on", "farther than it can drive"],
)
def test_odometry_takes_a_reopened_link_for_its_robot_only_if_its_encoders_read_what_it_can_have_driven(
    travel, stopped, same
):
    """2 cm of slack once a robot was stopped; its top wheel speed for the whole gap when its stop was lost."""
    platform, odometry = _odometry()
    platform.clock.advance_to(platform.clock.now() + 1.0)  # a second since the last reading
    profile = platform.driver("1").profile
    assert profile.max_wheel_speed == pytest.approx(0.197, abs=0.001)  # m/s: 0.217 m allowed, driving on
    reopened = EncoderDriver(platform.clock)
    pulses = round(travel / profile.pulses_to_m(1))
    reopened.counts = (pulses, pulses)
    now = platform.clock.now()
    until = now - 1.0 if stopped else now  # its stop acknowledged right after that reading, or never
    verdict = odometry.same_robot("1", reopened, until)  # type: ignore[arg-type]
    assert (verdict == "") == same, verdict
    if not same:
        assert verdict.startswith(f"its encoders read +{travel:.2f} m and +{travel:.2f} m of wheel travel")


def test_odometry_refuses_a_robot_started_afresh_in_the_place_of_one_that_was_driving_on():
    """A re-check: a robot started afresh (its counters at 0) passed for one whose stop was lost and which
    had driven less than its top speed times the outage; its wheels read backwards, and it was driving on."""
    platform, odometry = _odometry()
    driver = platform.driver("1")
    assert isinstance(driver, EncoderDriver)
    forward = round(0.1 / driver.profile.pulses_to_m(1))  # 10 cm in 1 s: 0.1 m/s forward
    platform.clock.advance_to(platform.clock.now() + 1.0)
    driver.counts = (forward, forward)
    odometry.read("1")
    platform.clock.advance_to(platform.clock.now() + 2.0)  # 2 s without a link: up to 0.39 m more
    fresh = EncoderDriver(platform.clock)
    verdict = odometry.same_robot("1", fresh, platform.clock.now())  # type: ignore[arg-type]
    assert verdict.startswith("its encoders read -0.10 m and -0.10 m of wheel travel"), verdict
    assert "its left wheel could have gone -0.02 to +0.41 m" in verdict, verdict
    drove_on = EncoderDriver(platform.clock)
    drove_on.counts = (3 * forward, 3 * forward)  # the same robot, on at its speed
    assert odometry.same_robot("1", drove_on, platform.clock.now()) == ""  # type: ignore[arg-type]
    late_stop = EncoderDriver(platform.clock)
    late_stop.counts = (2 * forward, 2 * forward)  # 10 cm more: its stop went out 0.6 s after the reading
    assert odometry.same_robot("1", late_stop, platform.clock.now() - 1.4) == ""  # type: ignore[arg-type]
    assert odometry.same_robot("1", late_stop, platform.clock.now() - 2.0)  # type: ignore[arg-type]
