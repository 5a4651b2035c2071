"""One folder per run: log, summary, plots, and the configuration it ran, checked before any robot moves.

``runs/<date>-<time>-<scenario>/`` by default (``--out DIR`` to choose):

* ``run.csv``: the log, one row per robot per step, flushed every step;
* ``summary.json``: figures and ``end_reason``;
* ``config.yaml``: the configuration as it ran (``--port`` overrides, ``--duration`` and
  ``--speed-scale`` applied), loadable as it is, so ``formation-bridge plot RUNDIR`` needs nothing else;
* ``run.json``: the project version, the command line, the start time and the host;
* ``run.mcap``: the recording (:mod:`bridge.record`; not with ``--no-record``);
* ``*.png``: the figure panels, with ``--plot``.

Every path is checked writable before the platform opens a port, and nothing is overwritten
silently: an existing run folder or file is refused with what to do instead.
"""

from __future__ import annotations

import datetime
import json
import os
import platform as host
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

RUNS = Path("runs")


class OutputError(Exception):
    """An output path that cannot be used (not writable, or would overwrite a previous run)."""


def version() -> str:
    """The installed project's version (``unknown`` when run from a source tree without installing)."""
    try:
        return metadata.version("khepera-formation")
    except metadata.PackageNotFoundError:
        return "unknown"


PANELS = ("formation.png", "trajectories.png", "distance.png", "lyapunov.png")
"""The figure panels a run's ``--plot`` (and ``formation-bridge plot``) writes (:func:`bridge.plot.plot_run`)."""


@dataclass(frozen=True)
class RunFolder:
    """Where one run writes; every path is known (and checked) before the run starts."""

    folder: Path
    log: Path
    summary: Path
    plots: Path | None

    @classmethod
    def choose(
        cls,
        out: str | None,
        name: str,
        *,
        log: str | None = None,
        summary: str | None = None,
        plot: str | None = None,
        now: datetime.datetime | None = None,
    ) -> RunFolder:
        """The run folder (``out`` or a fresh ``runs/<stamp>-<name>``), and explicit file overrides.

        Raises :class:`OutputError` for a path that exists already or cannot be written.
        """
        if out is not None:
            folder = Path(out)
            if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
                raise OutputError(f"--out {out}: exists and is not an empty folder; choose a new one or remove it")
        else:
            stamp = (now or datetime.datetime.now()).strftime("%Y%m%d-%H%M%S")
            folder = _fresh(RUNS / f"{stamp}-{name}")
        for text, flag in ((log, "--log"), (summary, "--summary")):
            if text and text.endswith(("/", os.sep)):
                raise OutputError(f"{flag} {text}: is a folder; give a file name")
        run = cls._at(folder, log, summary, plot)
        run._check()
        # taken last, once every check passed (a refused start leaves no claim behind)
        while not _claim(run.folder):
            if out is not None:
                raise OutputError(f"--out {out}: another run has just taken it; choose a new one")
            run = cls._at(_fresh(run.folder), log, summary, plot)  # a run of the same second took it
            run._check()
        return run

    @classmethod
    def _at(cls, folder: Path, log: str | None, summary: str | None, plot: str | None) -> RunFolder:
        return cls(
            folder,
            Path(log) if log else folder / "run.csv",
            Path(summary) if summary else folder / "summary.json",
            Path(plot) if plot else (folder if plot is not None else None),
        )

    def _check(self) -> None:
        _writable_folder(self.folder, "--out")
        for path, flag in ((self.log, "--log"), (self.summary, "--summary")):
            if path.is_dir():
                raise OutputError(f"{flag} {path}: is a folder; give a file name")
            if path.exists() and path.parent != self.folder:
                raise OutputError(f"{flag} {path}: exists already; nothing is overwritten, choose another name")
            if path.parent != self.folder and (path.parent / "run.json").exists():  # it would land on that run's
                raise OutputError(f"{flag} {path}: {path.parent} is another run's folder; choose a file elsewhere")
            if path.parent != self.folder and not path.parent.is_dir():  # a typo is not a folder to make
                raise OutputError(f"{flag} {path}: there is no folder {path.parent}; make it first, or give another")
            _writable_folder(path.parent, flag)
        if self.plots is not None:
            existing = [name for name in PANELS if (self.plots / name).exists()]
            if existing and self.plots.resolve() != self.folder.resolve():
                raise OutputError(
                    f"--plot {self.plots}: it has {', '.join(existing)} already (another run's?); nothing is "
                    "overwritten: choose another folder, or leave --plot without one for the run folder"
                )
            _writable_folder(self.plots, "--plot")

    def write_config(self, source: str | Path, changes: dict[str, Any], argv: list[str]) -> None:
        """``config.yaml`` (the file that ran, with ``changes`` applied at top level) and ``run.json``."""
        data = yaml.safe_load(Path(source).read_text(encoding="utf-8"))
        ports = changes.pop("ports", None)
        data.update(changes)
        if ports:
            for robot in data.get("robots", []):
                robot["port"] = ports.get(str(robot.get("id")), robot.get("port"))
        _absolute_files(data, Path(source))
        header = f"# formation-bridge {version()}: the configuration of this run (from {source})\n"
        (self.folder / "config.yaml").write_text(header + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        meta = {
            "version": version(),
            "argv": argv,
            "source": str(source),
            "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "host": host.node(),
            "python": sys.version.split()[0],
        }
        (self.folder / "run.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")


def _absolute_files(data: Any, source: Path) -> None:
    """The files ``data`` (a configuration read from ``source``) names, made absolute, so that the run
    folder's copy loads from where it is (a relative calibration was not found beside it): the
    calibration as the loader resolves it (from the file's folder), a file as camera source as the
    camera opens it (from the working folder)."""
    camera = data.get("camera") if isinstance(data, dict) else None
    if not isinstance(camera, dict):
        return
    calibration = camera.get("calibration")
    if isinstance(calibration, str) and not Path(calibration).is_absolute():
        camera["calibration"] = str((source.parent / calibration).resolve())
    video = camera.get("source")
    if isinstance(video, str) and not Path(video).is_absolute() and Path(video).is_file():
        camera["source"] = str(Path(video).resolve())


def _claim(folder: Path) -> bool:
    """Take ``folder`` for this run by creating its ``run.json`` (whole later, in :meth:`RunFolder.write_config`)
    exclusively: two runs started at once on one ``--out`` cannot both pass the check (the second
    turned every robot in its pairing check, then failed on ``run.csv``). False when it was taken."""
    path = folder / "run.json"
    try:
        with open(path, "x", encoding="utf-8") as claim:
            claim.write(json.dumps({"version": version(), "pid": os.getpid(), "host": host.node()}) + "\n")
    except FileExistsError:
        return False
    except OSError as error:  # a full disk: said as the output check says it, before any port opens
        path.unlink(missing_ok=True)
        raise OutputError(f"--out {folder}: cannot write there ({error.strerror or error})") from error
    return True


def _fresh(folder: Path) -> Path:
    """``folder``, or ``folder-2``, ``folder-3`` … when a run started in the same second."""
    candidate, n = folder, 1
    while candidate.exists():
        n += 1
        candidate = folder.with_name(f"{folder.name}-{n}")
    return candidate


def _writable_folder(folder: Path, flag: str) -> None:
    """Create ``folder`` if needed and prove a file can be written in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise OutputError(f"{flag} {folder}: cannot write there ({error.strerror or error})") from error
