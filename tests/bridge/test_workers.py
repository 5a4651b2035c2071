"""bridge.workers: one thread per link, jobs in order, outcomes that never make the caller wait."""

from __future__ import annotations

import threading
import time

import pytest

from bridge.control.pose import Pose
from bridge.workers import LinkWorker, Pending, WorkerPoses, wait_all
from khepera import LinkClosed, LinkTimeout, RealClock, VirtualClock


@pytest.fixture
def worker():
    started = LinkWorker("link worker of robot 1")
    yield started
    started.close(1.0)


def test_inline_jobs_are_done_on_return_and_keep_link_errors_only():
    assert Pending.run(lambda: 42).result() == 42

    def dead() -> None:
        raise LinkTimeout("no answer")

    failed = Pending.run(dead)
    assert failed.done() and isinstance(failed.error(), LinkTimeout)
    with pytest.raises(LinkTimeout):
        failed.result()
    with pytest.raises(ZeroDivisionError):  # not a link failure: raised at once, as a direct call would
        Pending.run(lambda: 1 / 0)


def test_a_worker_runs_jobs_in_order_on_its_own_thread_and_submit_returns_at_once(worker):
    gate = threading.Event()
    order: list[str] = []

    def blocked() -> str:
        gate.wait(2.0)
        order.append("first")
        return threading.current_thread().name

    started = time.monotonic()
    first = worker.submit(blocked)
    second = worker.submit(lambda: order.append("second"))
    assert time.monotonic() - started < 0.05
    assert not first.done() and not worker.idle
    with pytest.raises(RuntimeError, match="not finished"):
        first.result()
    gate.set()
    assert wait_all([first, second], time.monotonic() + 2.0, RealClock())
    assert first.result() == "link worker of robot 1"
    assert order == ["first", "second"]
    assert worker.idle


def test_a_job_cancelled_before_it_starts_is_skipped(worker):
    gate, started = threading.Event(), threading.Event()
    ran: list[str] = []

    def hung() -> bool:
        started.set()
        return gate.wait(2.0)

    first = worker.submit(hung)
    second = worker.submit(lambda: ran.append("second"))
    assert started.wait(2.0)
    first.cancel()  # running already: no effect
    second.cancel()
    gate.set()
    assert wait_all([first, second], time.monotonic() + 2.0, RealClock())
    assert first.result() is True
    assert isinstance(second.error(), LinkClosed) and ran == []


def test_wait_all_gives_up_at_its_deadline(worker):
    gate = threading.Event()
    hung = worker.submit(lambda: gate.wait(2.0))
    clock = RealClock()
    started = clock.now()
    assert not wait_all([Pending.run(lambda: 1), hung], started + 0.05, clock)
    assert 0.04 < clock.now() - started < 0.5
    gate.set()


def test_a_job_that_raises_gives_its_error_to_the_caller_and_the_worker_goes_on(worker, caplog):
    def broken() -> None:
        raise KeyError("bug")

    failed = worker.submit(broken)
    after = worker.submit(lambda: "still here")
    assert wait_all([failed, after], time.monotonic() + 2.0, RealClock())
    with pytest.raises(KeyError):
        failed.result()
    assert after.result() == "still here"
    assert "a link job failed: KeyError" in caplog.text


def test_a_closed_worker_takes_no_job_and_its_thread_ends(worker):
    assert worker.close(1.0)
    refused = worker.submit(lambda: "never")
    assert refused.done() and isinstance(refused.error(), LinkClosed)


class _Odometry:
    """Poses by robot id; robot 1's reads block until ``gate`` is set, robot 3's link is down."""

    def __init__(self, clock: VirtualClock) -> None:
        self.clock = clock
        self.gate = threading.Event()
        self.reads = {"1": 0, "2": 0, "3": 0}

    def read(self, robot_id: str) -> Pose | None:
        self.reads[robot_id] += 1
        if robot_id == "1" and self.reads["1"] > 1:
            self.gate.wait(2.0)
        if robot_id == "3":
            return None
        return Pose(float(self.reads[robot_id]), 0.0, 0.0, self.clock.now())

    def close(self) -> None:
        pass


def test_worker_poses_keep_a_slow_robot_at_its_last_pose_and_hold_up_no_one():
    clock = VirtualClock()
    source = _Odometry(clock)
    workers = {rid: LinkWorker(f"link worker of robot {rid}") for rid in ("1", "2", "3")}
    try:
        poses = WorkerPoses(source, workers, RealClock(), wait=0.05)
        first = poses.poses(0.0)
        assert set(first) == {"1", "2"}  # robot 3's link is down: absent
        clock.advance(0.02)
        started = time.monotonic()
        second = poses.poses(0.02)  # robot 1's read now hangs
        assert time.monotonic() - started < 0.5
        assert second["1"] == first["1"] and second["1"].stamp == 0.0  # its last pose, with its own stamp
        assert second["2"].x == 2.0 and second["2"].stamp == pytest.approx(0.02)
        poses.poses(0.04)
        assert source.reads["1"] == 2  # its worker is busy: not asked again
        source.gate.set()
        deadline = time.monotonic() + 2.0
        while not workers["1"].idle and time.monotonic() < deadline:
            time.sleep(0.001)
        assert poses.poses(0.06)["1"].x == 2.0  # the late read, taken in
    finally:
        source.gate.set()
        for worker in workers.values():
            worker.close(1.0)
