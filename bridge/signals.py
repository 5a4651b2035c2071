"""Signals that end a run in order: SIGINT, SIGTERM, SIGHUP, SIGQUIT and SIGTSTP.

Installed before the first port is opened and kept until the last byte is
written. The first signal raises :class:`RunInterrupted` wherever the bridge is
(opening links, the pairing check, the loop, plotting); everything that stops
robots runs under :func:`shielded`, where a signal is only noted, so a person
hammering Ctrl-C or a second SIGTERM cannot cut the stop sequence short. Later
signals never raise: stopping has begun. A process that exits after its run
ignores the handled signals from then on: a default handler put back (by this
module, or by the interpreter as it finalizes) would let the next Ctrl-C kill
the exiting process with the wrong status or a traceback.
"""

from __future__ import annotations

import contextlib
import logging
import signal
from collections.abc import Iterator
from types import FrameType, TracebackType
from typing import Any

log = logging.getLogger(__name__)

HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP)
"""A closed terminal or a dropped SSH session (SIGHUP) must stop the robots as surely as Ctrl-C. So
must Ctrl-Z (SIGTSTP): a suspended bridge sends nothing, and the firmware has no watchdog, so its
robots would drive on at their last speeds (a newcomer's two robots collided); it ends the run
instead of pausing. SIGSTOP cannot be caught: nothing software can do."""


class RunInterrupted(BaseException):
    """A signal ended the run; ``signum`` says which (the exit status is 128 + signum).

    A :class:`BaseException`, as :class:`KeyboardInterrupt` is: the handler raises it wherever the
    main thread is, and an ``except Exception`` there (matplotlib's optional imports, a logging
    handler's ``emit``) would otherwise swallow the one signal that raises, leaving every later
    one only noted, and the robots driving to the end of the run.
    """

    def __init__(self, message: str, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signum = signum


_shield_depth = 0
_received: list[int] = []


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """While inside, a signal is noted but raises nothing (stop sequences run to their end)."""
    global _shield_depth
    _shield_depth += 1
    try:
        yield
    finally:
        _shield_depth -= 1


def received() -> int | None:
    """The first handled signal this process received while a :class:`StopSignals` was installed."""
    return _received[0] if _received else None


def exit_status(signum: int) -> int:
    """The shell's convention: 128 + the signal number (130 SIGINT, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT,
    148 SIGTSTP)."""
    return 128 + signum


def _handle(signum: int, frame: FrameType | None) -> None:
    name = signal.Signals(signum).name
    first = not _received
    _received.append(signum)
    if not first or _shield_depth:
        log.warning("%s received: robots are being stopped, please wait", name)
        return
    raise RunInterrupted(f"interrupted ({name})", signum)


class StopSignals:
    """Context manager: the handled signals raise :class:`RunInterrupted` once, then only wait.

    On exit the previous handlers come back, or, with ``ignore_after`` (a process that exits next,
    its robots stopped and its outputs written), the handled signals are ignored: SIG_IGN is kept
    while the interpreter finalizes, unlike a Python handler.
    """

    def __init__(self, *, ignore_after: bool = False) -> None:
        self._previous: dict[int, Any] = {}
        self._ignore_after = ignore_after

    def __enter__(self) -> StopSignals:
        _received.clear()
        for signum in HANDLED:
            self._previous[signum] = signal.signal(signum, _handle)
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, signal.SIG_IGN if self._ignore_after else handler)
        self._previous.clear()
