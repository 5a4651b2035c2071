"""Stop the robots when the process leaves without closing its drivers.

The firmware has no watchdog (docs/protocol.md §5): a robot keeps its last
set-point when its host goes away. Every open :class:`~khepera.Khepera3` is
registered here (weakly), and its motors are stopped

* at interpreter exit (``atexit``): the end of the script, ``sys.exit``, an
  uncaught exception, and Ctrl-C (SIGINT raises ``KeyboardInterrupt``, which
  ends the same way);
* on SIGTERM and SIGHUP, when the process had no handler of its own for them
  (the default action) at the time a driver was opened in the main thread: the
  handler stops every robot, then lets the signal take its default course (the
  process ends with that signal). A handler installed by the caller, before or
  after, is never replaced: the caller then owns the exit (``bridge`` does so);
* when an open driver is garbage-collected (its finaliser calls ``close()``).

Not caught: SIGKILL, SIGQUIT and any other signal left at its default action,
``os._exit``, a crash of the interpreter, a power cut of the host, or a link that
is already dead. For those only the driver's dead-man (in a live process) or the
robot's own protection helps.
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import threading
import weakref
from types import FrameType
from typing import Protocol

log = logging.getLogger(__name__)

HANDLED_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
"""Signals whose default action (ending the process) is preceded by stopping the robots."""


class Closable(Protocol):
    """What the registry needs of a driver: a name and a ``close()`` that stops the motors."""

    name: str

    def close(self) -> None: ...


_open: weakref.WeakSet[Closable] = weakref.WeakSet()


def register(driver: Closable) -> None:
    """Stop ``driver``'s robot when the process leaves; claim the signals still at their default."""
    _open.add(driver)
    if threading.current_thread() is threading.main_thread():
        for signum in HANDLED_SIGNALS:
            if signal.getsignal(signum) is signal.SIG_DFL:
                signal.signal(signum, _on_signal)


def unregister(driver: Closable) -> None:
    """Forget ``driver`` (it was closed)."""
    _open.discard(driver)


def stop_all() -> None:
    """Close, and so stop, every driver still open; never raises."""
    for driver in list(_open):
        try:
            driver.close()
        except Exception as error:  # a finaliser path: log whatever it was and go on with the others
            log.error("%s: could not stop the robot while the process leaves: %s", driver.name, error)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    name = signal.Signals(signum).name
    log.warning("%s received: stopping %d robot(s) before the process ends", name, len(_open))
    stop_all()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


atexit.register(stop_all)
