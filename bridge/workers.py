"""Per-link workers: each robot's link driven from a thread of its own, so one dead link stalls no one else.

A :class:`LinkWorker` runs the jobs given to it (set-points, readings, a last stop, a reconnect
attempt) one at a time, in order, on its own thread; :meth:`LinkWorker.submit` returns at once with
a :class:`Pending`, which the caller looks at when it wants (:meth:`Pending.done`) or waits for up
to a deadline (:func:`wait_all`). A link that hangs for its driver's whole timeout holds up its own
worker only.

Synchronous platforms (the emulator on its virtual clock, test fakes) run a job inline instead
(:meth:`Pending.run`): the result is there when ``submit`` returns, and a run stays deterministic.

:class:`WorkerPoses` reads a per-robot pose source (wheel odometry) on the robots' workers, so a
mute link cannot hold up the poses of the others.
"""

from __future__ import annotations

import functools
import logging
import queue
import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Generic, Protocol, TypeVar

from khepera import Khepera3, KheperaError, LinkClosed
from khepera.clock import Clock

from .control.pose import Pose

__all__ = ["LinkWorker", "Pending", "RobotPoses", "WorkerPoses", "wait_all"]

log = logging.getLogger(__name__)

T = TypeVar("T")

_DONE = threading.Event()
_DONE.set()
"""The event of every pending done where it is made (:meth:`Pending.run`, :meth:`Pending.failed`):
one for all, never cleared (an inline run makes one pending per exchange)."""


class Pending(Generic[T]):
    """The outcome of one job on a robot's link: its value or its error, once :meth:`done`."""

    def __init__(self, done: threading.Event | None = None) -> None:
        self._done = threading.Event() if done is None else done
        self._value: T | None = None
        self._error: BaseException | None = None
        self._cancelled = False

    @classmethod
    def run(cls, job: Callable[[], T]) -> Pending[T]:
        """Run ``job`` here and now; the pending is done when this returns.

        A link error is kept in the pending; anything else (a signal's RunInterrupted, a bug) is
        raised here, as a direct call would.
        """
        pending: Pending[T] = cls(_DONE)
        try:
            pending._value = job()
        except KheperaError as error:
            pending._error = error
        return pending

    @classmethod
    def failed(cls, error: BaseException) -> Pending[T]:
        """A pending that is done already, with ``error``."""
        pending: Pending[T] = cls(_DONE)
        pending._error = error
        return pending

    def _execute(self, job: Callable[[], T], where: str) -> None:
        """Run ``job`` on the worker thread ``where`` (unless cancelled): whatever it raises is kept for the caller."""
        try:
            if self._cancelled:
                raise LinkClosed(f"{where}: the job was cancelled before it started")
            self._value = job()
        except KheperaError as error:
            self._error = error
        except Exception as error:  # a bug in a job: kept for the caller, and said here (a caller may not look)
            log.error("a link job failed: %s: %s", type(error).__name__, error, exc_info=True)
            self._error = error
        finally:
            self._done.set()

    def done(self) -> bool:
        """Whether the job has finished (with a value or an error)."""
        return self._done.is_set()

    def cancel(self) -> None:
        """Skip the job if it has not started yet (it then ends with a LinkClosed); no effect once it has."""
        self._cancelled = True

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s (real time) for the job; whether it is done."""
        return self._done.wait(max(0.0, timeout))

    def result(self) -> T:
        """The job's value; raises the job's error. Only once :meth:`done`."""
        if not self._done.is_set():
            raise RuntimeError("the link job has not finished (look at done() first)")
        if self._error is not None:
            raise self._error
        return self._value  # type: ignore[return-value]

    def error(self) -> BaseException | None:
        """The job's error, or None (also while it runs)."""
        return self._error if self._done.is_set() else None


def wait_all(pendings: Iterable[Pending[Any]], deadline: float, clock: Clock) -> bool:
    """Wait until every pending is done or ``clock`` reaches ``deadline`` (s); whether all are done.

    Returns at once when all are done already (inline jobs on a virtual clock never wait).
    """
    complete = True
    for pending in pendings:
        if not pending.done() and not pending.wait(deadline - clock.now()):
            complete = False
    return complete


class LinkWorker:
    """One robot's link, driven from its own daemon thread: jobs run one at a time, in submission order.

    Args:
        name: the thread's name (says which robot).
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._jobs: queue.SimpleQueue[tuple[Pending[Any], Callable[[], Any]] | None] = queue.SimpleQueue()
        """Jobs in order; None ends the thread."""
        self._lock = threading.Lock()
        self._unfinished = 0
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self._thread.start()

    @property
    def idle(self) -> bool:
        """No job running nor waiting: a job submitted now starts at once."""
        with self._lock:
            return self._unfinished == 0

    def submit(self, job: Callable[[], T]) -> Pending[T]:
        """Queue ``job`` behind the jobs already given; returns at once. After :meth:`close`: a LinkClosed."""
        with self._lock:
            if self._closed:
                return Pending.failed(LinkClosed(f"{self.name}: the link worker is closed"))
            self._unfinished += 1
            pending: Pending[T] = Pending()
            self._jobs.put((pending, job))
        return pending

    def _serve(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            pending, job = item
            try:
                pending._execute(job, self.name)
            finally:
                with self._lock:
                    self._unfinished -= 1

    def close(self, timeout: float) -> bool:
        """Take no more jobs; let the queued ones finish for up to ``timeout`` s; whether the thread ended.

        A thread still stuck in a call (a dead link) is left to end with its driver's timeout: it is a
        daemon, it holds nothing the caller still needs, and it cannot reach a closed driver's robot.
        """
        with self._lock:
            if not self._closed:
                self._closed = True
                self._jobs.put(None)
        self._thread.join(max(0.0, timeout))
        return not self._thread.is_alive()


class RobotPoses(Protocol):
    """A pose source read one robot at a time (wheel odometry: each robot's encoders, on its own link)."""

    def read(self, robot_id: str) -> Pose | None:
        """The robot's pose now, or None when it cannot be had (its link is down)."""
        ...

    def close(self) -> None: ...


class WorkerPoses:
    """A :class:`RobotPoses` read on each robot's :class:`LinkWorker`, waited for at most ``wait`` s.

    Every call asks each idle worker for its robot's pose, waits up to ``wait`` s for the answers, and
    gives each robot's latest pose with its own stamp: a robot whose link is slow keeps the pose it
    had (older, so the runtime's pose-age check sees it), a robot whose read failed is absent until a
    read succeeds again. A busy worker (a hung call, a reconnect attempt) is not asked.

    Args:
        source: reads one robot's pose (on that robot's worker thread).
        workers: robot id → its link's worker.
        clock: the run's clock.
        wait: s, the longest a call waits for the reads (a part of the control period).
        initial: the poses to give until each robot's first read here lands (a start-up read).
    """

    def __init__(
        self,
        source: RobotPoses,
        workers: Mapping[str, LinkWorker],
        clock: Clock,
        wait: float,
        initial: Mapping[str, Pose] | None = None,
    ) -> None:
        self.source = source
        self.workers = workers
        self.clock = clock
        self.wait = wait
        self._latest: dict[str, Pose] = dict(initial or {})
        self._reads: dict[str, Pending[Pose | None]] = {}

    def poses(self, now: float) -> dict[str, Pose]:
        """Each robot's latest pose; waits on :attr:`clock` (not ``now``) for at most :attr:`wait` s."""
        for robot_id, worker in self.workers.items():
            if robot_id not in self._reads and worker.idle:
                self._reads[robot_id] = worker.submit(functools.partial(self.source.read, robot_id))
        wait_all(self._reads.values(), self.clock.now() + self.wait, self.clock)
        for robot_id, pending in list(self._reads.items()):
            if not pending.done():
                continue
            del self._reads[robot_id]
            pose = pending.result()  # read() says a link failure with None: an error here is a bug
            if pose is None:
                self._latest.pop(robot_id, None)
            else:
                self._latest[robot_id] = pose
        return dict(self._latest)

    def same_robot(self, robot_id: str, driver: Khepera3, until: float) -> str:
        """The source's word on a reopened link (:meth:`bridge.platform.Platform.same_robot`), read on
        the robot's worker like its poses."""
        check = getattr(self.source, "same_robot", None)
        return "" if check is None else str(check(robot_id, driver, until))

    def close(self) -> None:
        self.source.close()
