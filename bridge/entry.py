"""The processes: ``formation-bridge``, ``formation-agent``, ``tracker-calibrate`` and ``khepera-sim``.

Their modules (numpy, scipy, OpenCV, pyserial) take a moment to import; a Ctrl-C in that moment
ends the process quietly with status 130 (nothing has been touched yet) instead of a traceback
from inside an import. Once a command's ``main`` runs, its own signal handling takes over. This
module imports nothing of the product until then, and ``bridge/__init__.py`` nothing at all, so
that the window without a handler is the interpreter's own start. ``formation-bridge`` keeps stop
signals ignored while the interpreter exits after its run, so that the exit status is the run's.
"""

from __future__ import annotations

import importlib
from typing import Any, NoReturn

__all__ = ["formation_agent", "khepera_sim", "main", "tracker_calibrate"]


def _launch(module: str, **kwargs: Any) -> NoReturn:
    """Import ``module`` (130 on a Ctrl-C meanwhile), then exit with what its ``main(**kwargs)`` returns."""
    try:
        run = importlib.import_module(module).main
    except KeyboardInterrupt:
        raise SystemExit(130) from None
    raise SystemExit(run(**kwargs))


def main() -> NoReturn:
    """``formation-bridge``."""
    _launch("bridge.cli", exiting=True)


def formation_agent() -> NoReturn:
    """``formation-agent``."""
    _launch("bridge.distributed.cli")


def tracker_calibrate() -> NoReturn:
    """``tracker-calibrate``."""
    _launch("tracker.cli")


def khepera_sim() -> NoReturn:
    """``khepera-sim``."""
    _launch("sim.cli")
