"""The ``formation-bridge`` process.

The bridge's modules (numpy, scipy, OpenCV) take a moment to import; a Ctrl-C in that moment ends
the process quietly with status 130 (no robot has been touched yet). Once :func:`bridge.cli.main`
runs, its own signal handling takes over; after it returns, stop signals stay ignored while the
interpreter exits, so the exit status is the run's.
"""

from __future__ import annotations


def main() -> None:
    try:
        from .cli import main as run
    except KeyboardInterrupt:
        raise SystemExit(130) from None
    raise SystemExit(run(exiting=True))
