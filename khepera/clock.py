"""One clock abstraction for everything that waits or times out.

Real hardware runs on :class:`RealClock` (``time.monotonic``). Mock mode runs on a
:class:`VirtualClock` that only moves when the owner advances it, so a 60 s
scenario runs in a second and every run is deterministic. Emulated links get a
:class:`LinkClock` on top of the virtual clock: the link's own byte-time budget,
running ahead of the shared clock within one control period, like a serial port
that works in parallel with the others.

All times are in seconds.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable


class Timer:
    """Handle of a periodic callback registered with :meth:`Clock.every`."""

    def __init__(self) -> None:
        self.cancelled = False

    def cancel(self) -> None:
        """Stop the callback; it will not be called again."""
        self.cancelled = True


class Clock(ABC):
    """Source of time (seconds) for waits, timeouts and periodic callbacks."""

    @abstractmethod
    def now(self) -> float:
        """Current time in seconds (monotonic, arbitrary origin)."""

    @abstractmethod
    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of this clock's time pass."""

    @abstractmethod
    def every(self, period: float, callback: Callable[[], None], name: str) -> Timer:
        """Call ``callback`` every ``period`` seconds until the timer is cancelled."""

    @property
    def is_virtual(self) -> bool:
        """True when time only moves when the owner advances it."""
        return False


class RealClock(Clock):
    """Wall-clock time from ``time.monotonic``; callbacks run in daemon threads."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def every(self, period: float, callback: Callable[[], None], name: str) -> Timer:
        if period <= 0:
            raise ValueError(f"timer period must be > 0 s, got {period!r}")
        timer = _ThreadTimer(period, callback, name)
        timer.thread.start()
        return timer


class _ThreadTimer(Timer):
    def __init__(self, period: float, callback: Callable[[], None], name: str) -> None:
        super().__init__()
        self._wake = threading.Event()
        self._period = period
        self._callback = callback
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        while not self._wake.wait(self._period):
            if self.cancelled:
                return
            self._callback()

    def cancel(self) -> None:
        super().cancel()
        self._wake.set()


class VirtualClock(Clock):
    """Lockstep time that moves only through :meth:`advance` / :meth:`advance_to`.

    Periodic callbacks fire, in time order, while the clock is advanced past their
    due times, on the thread that advances it.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._queue: list[tuple[float, int, float, Callable[[], None], Timer]] = []
        self._order = itertools.count()
        self._lock = threading.RLock()

    @property
    def is_virtual(self) -> bool:
        return True

    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    def advance(self, seconds: float) -> None:
        """Move time forward by ``seconds`` (>= 0), firing due callbacks."""
        if seconds < 0:
            raise ValueError(f"virtual time cannot go back ({seconds!r} s)")
        self.advance_to(self._now + seconds)

    def advance_to(self, t: float) -> None:
        """Move time forward to ``t``, firing every callback due on the way."""
        with self._lock:
            while self._queue and self._queue[0][0] <= t:
                due, _, period, callback, timer = heapq.heappop(self._queue)
                if timer.cancelled:
                    continue
                self._now = max(self._now, due)
                heapq.heappush(self._queue, (due + period, next(self._order), period, callback, timer))
                callback()
            self._now = max(self._now, t)

    def every(self, period: float, callback: Callable[[], None], name: str) -> Timer:
        if period <= 0:
            raise ValueError(f"timer period must be > 0 s, got {period!r}")
        timer = Timer()
        with self._lock:
            heapq.heappush(self._queue, (self._now + period, next(self._order), period, callback, timer))
        return timer


class LinkClock(Clock):
    """One emulated link's time: the shared virtual clock plus the link's busy time.

    Bytes on a link take time; in lockstep that time is charged here instead of
    being waited for. ``now()`` is never behind the shared clock, and
    :meth:`overrun` tells how far the link has run past it (the traffic of this
    control period that did not fit).
    """

    def __init__(self, base: VirtualClock) -> None:
        self.base = base
        self._busy_until = base.now()

    @property
    def is_virtual(self) -> bool:
        return True

    def now(self) -> float:
        base = self.base._now
        return base if base > self._busy_until else self._busy_until

    def sleep(self, seconds: float) -> None:
        self.wait_until(self.now() + max(0.0, seconds))

    def wait_until(self, t: float) -> None:
        """Charge the link's budget up to time ``t``."""
        self._busy_until = max(self._busy_until, t)

    def overrun(self) -> float:
        """Seconds by which this link's traffic runs ahead of the shared clock."""
        return max(0.0, self._busy_until - self.base._now)

    def every(self, period: float, callback: Callable[[], None], name: str) -> Timer:
        return self.base.every(period, callback, name)
