"""bridge.signals: the first signal interrupts once; a stop sequence is never cut short."""

from __future__ import annotations

import os
import signal

import pytest

from bridge.signals import HANDLED, RunInterrupted, StopSignals, exit_status, received, shielded


def _send(signum: int) -> None:
    os.kill(os.getpid(), signum)


@pytest.mark.parametrize("signum", HANDLED)
def test_each_handled_signal_interrupts_with_its_exit_status(signum):
    with StopSignals(), pytest.raises(RunInterrupted) as caught:
        _send(signum)
    assert caught.value.signum == signum
    assert str(caught.value) == f"interrupted ({signal.Signals(signum).name})"
    assert received() == signum
    statuses = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129, signal.SIGQUIT: 131, signal.SIGTSTP: 148}
    assert exit_status(signum) == statuses[signum]  # Ctrl-Z too: a suspended bridge leaves its robots driving


def test_the_first_signal_is_not_swallowed_by_a_library_catching_exception():
    """Main's RunInterrupted was an Exception: matplotlib's optional import of Axes3D (``except
    Exception``) caught a Ctrl-C during plotting, and every later Ctrl-C was only noted."""
    caught_by_library = []
    with StopSignals(), pytest.raises(RunInterrupted):
        try:
            _send(signal.SIGINT)
        except Exception as error:  # what a library's "optional feature" guard does
            caught_by_library.append(error)
    assert caught_by_library == []


def test_later_signals_only_wait_while_the_first_is_being_handled():
    with StopSignals():
        with pytest.raises(RunInterrupted):
            _send(signal.SIGINT)
        stops = []
        for _ in range(3):  # a person hammering Ctrl-C during the stop sequence
            _send(signal.SIGINT)
            stops.append("sent")
        assert stops == ["sent"] * 3
        assert received() == signal.SIGINT


def test_a_signal_during_a_shielded_stop_is_noted_not_raised():
    with StopSignals():
        with shielded():
            _send(signal.SIGTERM)  # must not raise inside the stop loop
            done = True
        assert done and received() == signal.SIGTERM
        _send(signal.SIGINT)  # stopping has begun: never raises again


def test_previous_handlers_come_back():
    before = signal.getsignal(signal.SIGHUP)
    with StopSignals():
        assert signal.getsignal(signal.SIGHUP) is not before
    assert signal.getsignal(signal.SIGHUP) is before


def test_a_process_on_its_way_out_ignores_later_signals():
    before = {signum: signal.getsignal(signum) for signum in HANDLED}
    try:
        with StopSignals(ignore_after=True):
            pass
        assert all(signal.getsignal(signum) is signal.SIG_IGN for signum in HANDLED)
    finally:
        for signum, handler in before.items():
            signal.signal(signum, handler)


def test_every_command_starts_through_the_entry_that_ends_a_ctrl_c_during_its_imports_with_130(monkeypatch):
    import importlib
    import tomllib
    import types
    from pathlib import Path

    from bridge import entry

    scripts = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["project"]["scripts"]
    assert all(target.startswith("bridge.entry:") for target in scripts.values()), scripts
    launched = {name: getattr(entry, target.split(":")[1]) for name, target in scripts.items()}

    def interrupted(module: str) -> None:
        raise KeyboardInterrupt  # what a Ctrl-C while numpy or OpenCV imports looks like

    monkeypatch.setattr(importlib, "import_module", interrupted)
    for name, start in launched.items():
        with pytest.raises(SystemExit) as ended:
            start()
        assert ended.value.code == 130, name
    # and the import is the command's own
    monkeypatch.undo()
    seen = []

    def command(module: str) -> types.SimpleNamespace:
        seen.append(module)
        return types.SimpleNamespace(main=lambda **kwargs: 7)

    monkeypatch.setattr(importlib, "import_module", command)
    for start in launched.values():
        with pytest.raises(SystemExit) as ended:
            start()
        assert ended.value.code == 7  # the command's own exit status
    assert sorted(seen) == ["bridge.cli", "bridge.distributed.cli", "sim.cli", "tracker.cli"]
