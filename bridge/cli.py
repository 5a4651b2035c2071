"""``formation-bridge``: run the formation controller on real or emulated Khepera III robots.

formation-bridge --mock                                  # the default scenario on emulated robots
formation-bridge --mock --scenario fig7_obstacles --plot # a shipped scenario, with the figure panels
formation-bridge --config lab.yaml --port 1=/dev/ttyUSB0 --port 2=/dev/rfcomm0
formation-bridge --config lab.yaml --rehearse            # the same real run against the lab, emulated
formation-bridge --mock --realtime --live                # watch a simulated run in Foxglove (ws://127.0.0.1:8765)
formation-bridge plot runs/20261214-101500-lab/          # or plot runs/…/run.mcap; --animate run.gif
formation-bridge replay runs/20261214-101500-lab/run.mcap --speed 4
formation-bridge stop /dev/ttyUSB0 /dev/rfcomm0
formation-bridge --mock --realtime --agents zenoh        # one formation-agent process per robot (docs/distributed.md)
formation-bridge stop --zenoh --connect tcp/HOST:7447     # every agent stops at once

Every run writes one run folder (``runs/<date>-<time>-<scenario>/``, or ``--out DIR``), with its
recording ``run.mcap`` (Foxglove's schemas; ``--no-record`` to leave it out). The last
line printed is the summary's verdict: ``OK``, or ``FAILED:`` and what failed. Exit status: 0 when
the run reached its duration and the verdict is OK; 1 when it is not (a collision, a robot stuck,
a robot not on its node at the end, a robot whose link is down) or an error ended the run; 128 +
the signal when a signal ended it (130 SIGINT, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT); 2 for a
configuration or command-line problem (no robot moved).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import functools
import logging
import math
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from khepera import KheperaError, stop_robot
from khepera.clock import RealClock

from .config import Config, ConfigError, check_duration, load_config
from .config.checks import after_the_end, body_conflicts
from .config.distributed import endpoint
from .config.loader import load_yaml, read_text
from .config.parse import DURATION
from .distributed.errors import AgentRefused, DistributedError
from .feedback import FIRST_POSES_TIMEOUT, Progress, describe_robot, wait_for_poses
from .live import DEFAULT_ADDRESS, LiveError, LiveView, check_free, parse_address
from .pairing import check_pairing
from .platform import Platform, RealPlatform, recorded_camera, resolve_ports
from .record import Recorder
from .rehearsal import RehearsalError
from .runfolder import PANELS, OutputError, RunFolder, version
from .runlog import MAY_BE_MOVING, RunLog, write_summary
from .runtime import Runtime, scale_speeds
from .scenarios import names as scenario_names
from .scenarios import scenario_path
from .signals import RunInterrupted, StopSignals, exit_status, received, shielded

log = logging.getLogger("formation-bridge")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-bridge",
        description="Formation navigation of Khepera III robots (Benzerrouk et al., IROS 2010).",
        epilog="Sub-commands: 'formation-bridge plot RUNDIR|LOG.csv|RUN.mcap [--out DIR] [--animate FILE]', "
        "'formation-bridge replay RUN.mcap [--live HOST:PORT] [--speed X]', 'formation-bridge stop PORT...'. "
        "Exit status: 0 duration reached and verdict OK; 1 verdict FAILED (a collision, a robot stuck or not on "
        "its node at the end) or an error; 128+signal when interrupted; 2 bad input.",
    )
    parser.add_argument("--config", metavar="FILE.yaml", help="platform configuration")
    parser.add_argument(
        "--scenario",
        metavar="FILE.yaml|NAME",
        help=f"a configuration plus its simulation section, or a shipped one: {', '.join(scenario_names())}",
    )
    parser.add_argument(
        "--port",
        action="append",
        default=[],
        metavar="[ID=]DEVICE",
        help="robot link (repeatable); a single --port DEVICE runs one robot",
    )
    parser.add_argument("--mock", action="store_true", help="run on emulated robots (kh3sim://) on a virtual clock")
    parser.add_argument(
        "--rehearse",
        action="store_true",
        help="real run against the configuration's lab emulated in real time (robots on ptys, an MJPEG camera)",
    )
    parser.add_argument(
        "--agents",
        choices=("inprocess", "zenoh"),
        default="inprocess",
        help="inprocess (default): every agent in this process; zenoh: one formation-agent process per robot "
        "over Zenoh (docs/distributed.md): started here with --mock --realtime or --rehearse, by hand on robots",
    )
    parser.add_argument("--camera", action="store_true", help="mock: poses only through the synthetic camera")
    parser.add_argument(
        "--camera-source",
        metavar="FILE",
        help="recorded video (or a run's run.mcap: its /camera/image) standing in for the camera; "
        "with --mock: re-track a recording offline, the controller open-loop on the recorded poses",
    )
    parser.add_argument(
        "--open-loop",
        action="store_true",
        help="with a recording standing in for the camera of real robots (--camera-source, or a file as "
        "camera.source): drive them on its poses, not where they are (a test stand, wheels off the floor); "
        "without it that is refused",
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="mock: pace the virtual clock at real time (to watch it --live); with --agents zenoh the emulated "
        "robots run on the real clock",
    )
    parser.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT_ADDRESS,
        metavar="HOST:PORT",
        help=f"serve the run's channels to Foxglove while it runs (default {DEFAULT_ADDRESS})",
    )
    parser.add_argument("--no-record", action="store_true", help="do not write run.mcap into the run folder")
    parser.add_argument(
        "--as-fast-as-possible",
        action="store_true",
        help="with --camera-source: read the video unpaced (offline re-tracking) instead of at its recorded rate",
    )
    parser.add_argument("--duration", type=float, metavar="SECONDS", help="run time (default: from the file)")
    parser.add_argument("--out", metavar="DIR", help="run folder (default runs/<date>-<time>-<scenario>/)")
    parser.add_argument("--log", metavar="FILE.csv", help="run log somewhere else than the run folder")
    parser.add_argument("--summary", metavar="FILE.json", help="run summary somewhere else than the run folder")
    parser.add_argument(
        "--plot",
        nargs="?",
        const=True,
        metavar="DIR",
        help="write the paper's figure panels as PNG into the run folder (or DIR); needs matplotlib",
    )
    parser.add_argument(
        "--speed-scale",
        type=float,
        default=1.0,
        metavar="F",
        help="scale every speed and the trajectory by F <= 1 (slow first runs)",
    )
    parser.add_argument("--print-config", action="store_true", help="print a commented default configuration")
    parser.add_argument(
        "--pairing-check",
        action="store_true",
        help="mock: check robot-port-marker pairing first (always done on real robots with a camera)",
    )
    parser.add_argument(
        "--skip-pairing-check",
        action="store_true",
        help="real robots: skip turning each robot to check its marker (not recommended)",
    )
    parser.add_argument(
        "--identify",
        action="store_true",
        help="turn each robot in turn and print which marker it wears (no run); robots may have no marker yet",
    )
    parser.add_argument(
        "--write",
        metavar="FILE.yaml",
        help="--identify: write the configuration with the markers found to this new file",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event and reconnect attempt to stderr")
    return parser


def default_scenario() -> Path:
    return scenario_path()


def main(argv: list[str] | None = None, *, exiting: bool = False) -> int:
    """Run one command; ``exiting``: the process ends next, so stop signals stay ignored afterwards."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "plot":
        return _plot_main(argv[1:])
    if argv and argv[0] == "stop":
        return _stop_main(argv[1:])
    if argv and argv[0] == "replay":
        return _replay_main(argv[1:])
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        # -v: which module said what; else the command's own voice, as its other messages
        format="%(levelname)s %(name)s: %(message)s" if args.verbose else "formation-bridge: %(message)s",
    )
    if args.print_config:
        print((Path(__file__).parent / "default_config.yaml").read_text(encoding="utf-8"), end="")
        return 0
    problem = _check_arguments(args)
    if problem:
        print(f"formation-bridge: {problem}", file=sys.stderr)
        return 2
    try:
        with StopSignals(ignore_after=exiting):  # from before the first port opens to the last byte written
            return _run(args, argv)
    except RunInterrupted as interruption:  # before the loop (opening links, pairing) or after it (plots)
        print(f"formation-bridge: {interruption}; every robot reached was stopped", file=sys.stderr)
        return exit_status(interruption.signum)
    except (ConfigError, OutputError, LiveError) as error:
        print(f"formation-bridge: {error}", file=sys.stderr)
        return 2
    except AgentRefused as error:  # a start-up check that refused: no robot moved
        print(f"formation-bridge: {error}", file=sys.stderr)
        return 2
    except (KheperaError, RehearsalError, DistributedError) as error:  # before OSError: LinkTimeout is one
        print(f"formation-bridge: {error}", file=sys.stderr)
        return 1
    except OSError as error:
        if error.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):  # the run folder's disk, before or after the run
            print(f"formation-bridge: {error}; every robot reached was stopped", file=sys.stderr)
            return 1
        if error.errno not in (errno.EPIPE, errno.EIO):
            raise
        # our reader went away (| head, a closed terminal) before the run could say how it went (once
        # it runs, _say and the progress line take a reader's going): the robots are stopped all
        # the same, but no run is a success
        with contextlib.suppress(OSError):
            print(f"formation-bridge: {OUTPUT_CLOSED}; stopped", file=sys.stderr)
        sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 (silence the final flushes)
        signum = received()
        return 1 if signum is None else exit_status(signum)


def _check_arguments(args: argparse.Namespace) -> str:
    """What is wrong with the command line before anything is read or opened ('' if nothing)."""
    if args.realtime and not args.mock:
        return "--realtime is for --mock (real robots run at real time already)"
    if args.live is not None:
        try:
            parse_address(args.live)
        except LiveError as error:
            return str(error)
    if args.open_loop and args.mock:
        return "--open-loop is for real robots; --mock re-tracks a recording open loop already"
    if args.camera and not args.mock:
        return "--camera is for --mock; on real robots set pose_source: camera"
    if not 0 < args.speed_scale <= 1:
        return f"--speed-scale must be in (0, 1], got {args.speed_scale}"
    if args.duration is not None and not DURATION.holds(args.duration):
        slip = f"; {DURATION.hint}" if DURATION.slipped(args.duration) else ""
        return f"--duration: expected {DURATION.describe()}, got {args.duration:g}{slip}"
    if args.mock and args.config and args.scenario:
        return "--mock takes one file: --scenario FILE (or --config FILE with a simulation section), not both"
    if args.scenario and not args.mock:
        return "--scenario is for --mock; real robots and --rehearse take --config FILE.yaml"
    if not args.mock and not args.config:
        return "real robots need --config FILE.yaml (or use --mock)"
    if args.mock and args.port:
        return "--port is for real robots; --mock opens emulated links of its own"
    if args.rehearse and args.mock:
        return "--rehearse is the real path against an emulated lab; --mock is the virtual-clock one: choose one"
    if args.rehearse and args.port:
        return "--port is for real robots; --rehearse opens the emulated robots' ptys itself"
    if args.write and not args.identify:
        return "--write is for --identify (it writes the markers found into a new configuration file)"
    if args.write and Path(args.write).exists():  # said before any robot turns, not after
        return f"--write {args.write}: already exists; choose another file (nothing is overwritten)"
    if args.write and not Path(args.write).parent.is_dir():
        return f"--write {args.write}: there is no folder {Path(args.write).parent}; make it first, or give another"
    if args.agents == "zenoh" and args.mock and not args.realtime:
        return "--agents zenoh --mock runs the emulated robots in real time: add --realtime"
    if args.agents == "zenoh" and (args.camera or args.speed_scale != 1):
        return "--agents zenoh takes neither --camera nor --speed-scale (every agent reads the file as it is)"
    if args.agents == "zenoh" and args.identify:
        return "--identify turns the robots from the bridge itself: leave out --agents zenoh"
    return ""


def _scenario(name: str) -> Path:
    """A scenario file, or the shipped scenario of that name."""
    path = Path(name)
    if path.exists() or path.suffix in (".yaml", ".yml") or os.sep in name:
        return path
    try:
        return scenario_path(name)
    except KeyError as error:
        raise ConfigError(name, [str(error.args[0])]) from None


OUTPUT_CLOSED = "the output was closed: its reader went away"
"""Why a run ended when its standard output's reader went away (``| head``) before the run could say how it went."""

EMULATED_PORT = "kh3sim://"
"""How the port of an emulated robot in this process begins (robots on it cannot be driven blind)."""


def _open_loop(args: argparse.Namespace, config: Config, ports: dict[str, str]) -> str:
    """Why the command line may not run (''), for a recording standing in for the camera of real
    robots: it drives them on its poses, not on where they are, so it needs ``--open-loop`` (a
    newcomer's lab run on a recording drove the robots blind and ended 'OK, holds its node')."""
    real = [r.robot_id for r in config.robots if not ports.get(r.robot_id, "").startswith(EMULATED_PORT)]
    recording = recorded_camera(config, args.camera_source)
    if args.open_loop and recording is None:
        return "--open-loop is for a recording standing in for the camera (--camera-source FILE) of real robots"
    if recording is None or not real:
        return ""
    given = f"--camera-source {recording}" if args.camera_source else f"camera.source {recording} (a file)"
    if not args.open_loop:
        return (
            f"{given} would stand in for the camera of real robots ({', '.join(real)}): they would be driven "
            "on its poses, blind to where they are. To re-track a recording use --mock --scenario FILE "
            "--camera-source; to drive robots open loop on purpose (a test stand, wheels off the floor), "
            "add --open-loop"
        )
    log.warning(
        "--open-loop: the robots are driven on the poses of %s, not where they are: keep them clear of "
        "everything (the safety and the verdict see the recording, not the robots)",
        recording,
    )
    return ""


def _run(args: argparse.Namespace, argv: list[str]) -> int:
    if args.mock:
        source = _scenario(args.scenario) if args.scenario else Path(args.config or default_scenario())
        config = load_config(source, require_simulation=True, identify=args.identify)
        ports: dict[str, str] = {}
    else:
        source = Path(args.config)
        config = load_config(source, identify=args.identify)
        ports = {} if args.rehearse else resolve_ports(config, args.port)
        refusal = _open_loop(args, config, ports)
        if refusal:
            print(f"formation-bridge: {refusal}", file=sys.stderr)
            return 2
    if args.identify:
        return _identify(args, source, config, ports)
    if args.live is not None:
        check_free(*parse_address(args.live))  # a port in use is said before the robots start, not after
    duration = args.duration or config.duration
    if duration != config.duration:
        check_duration(config, duration)
    for late in after_the_end(config, duration):
        log.warning("%s", late)
    plot = None if args.plot is None else ("" if args.plot is True else args.plot)
    name = f"{source.stem}-rehearsal" if args.rehearse else source.stem
    out = RunFolder.choose(args.out, name, log=args.log, summary=args.summary, plot=plot)
    if args.agents == "zenoh":
        recorded = recording_path(out) if not args.no_record else None
        try:
            summary = _run_agents(args, config, source, duration, out, argv)
        except StartRefused as refused:
            _not_started(out, str(refused))
            print(f"formation-bridge: {refused}", file=sys.stderr)
            return refused.status
        except (RunInterrupted, DistributedError, KheperaError, RehearsalError) as error:
            if not out.summary.exists():  # it ended before its run did: the run folder says why
                _not_started(out, str(error))
            raise
        return _finish(config, out, summary, recorded=recorded)
    lab = None  # the rehearsal process, with --rehearse
    with contextlib.ExitStack() as rehearsal:  # a rehearsal ends after the platform has stopped its robots
        try:
            if args.rehearse:
                config, ports, lab = _rehearse(rehearsal, source, config)
            platform = rehearsal.enter_context(_open_platform(args, config, ports))
            refusal = _start(args, config, platform)
        except (KheperaError, RehearsalError, RunInterrupted) as error:
            _not_started(out, str(error))
            raise
        except OSError as error:
            if error.errno in (errno.EPIPE, errno.EIO):  # | head: main says so; the run folder too
                _not_started(out, OUTPUT_CLOSED)
            raise
        if refusal:
            refusal, status = _with_unstopped(platform, refusal)
            _not_started(out, refusal)
            print(f"formation-bridge: {refusal}", file=sys.stderr)
            return status
        out.write_config(source, {"duration": duration, "ports": ports}, argv)
        run_log = RunLog(out.log)
        live: LiveView | None = None
        try:
            runtime = Runtime(scale_speeds(config, args.speed_scale), platform, run_log)
            recorder = _recorder(args, dataclasses.replace(runtime.config, duration=duration), out, platform)
            if recorder is not None:
                run_log.listeners.append(recorder)
                runtime.event_listeners.append(recorder.event)
                live = _live(args, recorder)
            if sys.stdout.isatty():
                run_log.listeners.append(Progress(duration, sys.stdout))
            if lab is not None:
                lab.start_run()  # its staged faults count from the run's start, as in --mock
            summary = runtime.run(duration)
            if recorder is not None:
                recorder.finish(summary)
            if runtime.error is not None:
                log.info("the error that ended the run", exc_info=runtime.error)
        finally:
            run_log.close()  # and the recording: the MCAP file is whole on every way out
            if live is not None:
                live.close()
        if recorder is not None and recorder.write_failed:
            summary["recording_failed"] = recorder.write_failed
    return _finish(config, out, summary, recorded=recording_path(out) if not args.no_record else None)


def _live(args: argparse.Namespace, recorder: Recorder) -> LiveView | None:
    """The live view of the recorder's channels with ``--live`` (None without), and the line saying where."""
    if args.live is None:
        return None
    live = LiveView(recorder.context, *parse_address(args.live))
    hint = "; --mock runs as fast as it can: add --realtime to watch it" if args.mock and not args.realtime else ""
    print(f"live view: {live.url} (Foxglove: Open connection → Foxglove WebSocket{hint})", flush=True)
    return live


def recording_path(out: RunFolder) -> Path:
    """Where a run's recording goes: ``run.mcap`` in its run folder."""
    return out.folder / "run.mcap"


def _recorder(
    args: argparse.Namespace,
    config: Config,
    out: RunFolder,
    platform: Platform | None,
    camera: Callable[[], Any] | None = None,
) -> Recorder | None:
    """The run's recording (unless ``--no-record``) and the channels ``--live`` serves; None for neither.
    Without a ``platform`` (agents in their own processes) it has the file's obstacles and the
    ``camera`` given (the newest :class:`bridge.poses.CameraView`, or None: no images)."""
    if args.no_record and args.live is None:
        return None
    metadata = {"configuration": {"source": str(out.folder / "config.yaml")}, "run": {}}
    for name, file in (("configuration", "config.yaml"), ("run", "run.json")):
        with contextlib.suppress(OSError):
            metadata[name]["yaml" if name == "configuration" else "json"] = (out.folder / file).read_text("utf-8")
    metadata["run"]["version"] = version()
    if platform is None:
        path = None if args.no_record else recording_path(out)
        return Recorder(config, path, now=RealClock().now, camera=camera, metadata=metadata)
    return Recorder(
        config,
        None if args.no_record else recording_path(out),
        now=platform.now,
        camera=platform.camera_view if platform.has_camera else None,
        obstacles=platform.obstacles,
        truth=platform.truth() is not None,
        metadata=metadata,
    )


def _identify(args: argparse.Namespace, source: Path, config: Config, ports: dict[str, str]) -> int:
    """``--identify``: turn each robot, print robot → port → marker, optionally write the configuration."""
    from . import identify

    with contextlib.ExitStack() as stack:  # a rehearsal ends after the platform has stopped its robots
        if args.rehearse:
            config, ports, _ = _rehearse(stack, source, config)
        platform = stack.enter_context(_open_platform(args, config, ports, identify=True))
        for robot_id in platform.robot_ids:
            print(describe_robot(platform, robot_id, seen=None), flush=True)
        try:
            table = identify.identify_robots(platform)
        except identify.IdentifyError as error:
            said, _ = _with_unstopped(platform, str(error))  # a link lost mid-turn leaves its robot turning
            print(f"formation-bridge: {said}", file=sys.stderr)
            return 1
        ports = dict(platform.ports)
    print(identify.describe(table, ports, {r.robot_id: r.marker for r in config.robots}))
    if args.rehearse or args.mock:
        ports = {}  # an emulated lab's ptys and links are gone with it: not for the file
    data = identify.with_markers(load_yaml(read_text(source, str(source)), str(source)), str(source), table, ports)
    if args.write:
        try:
            identify.write_config(Path(args.write), data, str(source))
        except identify.IdentifyError as error:
            print(f"formation-bridge: {error}", file=sys.stderr)
            return 2
        print(f"written: {args.write} (run with --{'scenario' if args.mock else 'config'} {args.write})")
    else:
        robots = yaml.safe_dump({"robots": data["robots"]}, sort_keys=False)
        print("for the configuration (or pass --write FILE.yaml):\n" + robots, end="")
    return 0


def _not_started(out: RunFolder, reason: str) -> None:
    """A summary for a run that never started (a link that did not answer, a refused check, a signal)."""
    first, *more = reason.splitlines()  # one line: "2 links did not open: robot 1 …; robot 2 …"
    reason = " ".join([first, "; ".join(line.strip() for line in more)]) if more else first
    summary = {
        "end_time": 0.0,
        "end_reason": f"not started: {reason}",
        "ok": False,
        "verdict": f"FAILED: not started ({reason})",
        "robots": {},
        "events": [],
    }
    try:
        with shielded():
            write_summary(out.summary, summary)
    except OSError as error:
        log.error("could not write %s: %s", out.summary, error)


def _run_agents(
    args: argparse.Namespace, config: Config, source: Path, duration: float, out: RunFolder, argv: list[str]
) -> dict[str, Any]:
    """``--agents zenoh``: one formation-agent process per robot (bridge.distributed); the summary."""
    from .distributed.coordinator import run_in_folder

    where = "mock" if args.mock else "rehearse" if args.rehearse else "robots"
    listeners: list[Any] = [Progress(duration, sys.stdout)] if sys.stdout.isatty() else []
    say = functools.partial(print, flush=True)
    out.write_config(source, {"duration": duration, "agents": "zenoh"}, argv)
    camera = _FeedCamera()  # the bridge's camera, once run_in_folder opens it
    seen = camera if config.pose_source == "camera" and where != "mock" else None
    recorder = _recorder(args, dataclasses.replace(config, duration=duration), out, None, seen)
    live = None
    if recorder is not None:
        listeners.append(recorder)
        live = _live(args, recorder)
    if where == "robots" and config.pose_source == "camera":
        log.warning(
            "--agents zenoh with agents on their hosts: the bridge has no port, so no start-up check runs "
            "(markers seen, pairing, where the robots are seen); check each robot's port and marker before "
            "(formation-bridge --identify --config FILE --port ID=DEVICE … on the robots' host)"
        )
    try:
        summary = run_in_folder(
            config,
            source,
            duration,
            out,
            where=where,
            camera_source=args.camera_source,
            say=say,
            listeners=listeners,
            check=functools.partial(_check_before_agents, args),
            on_feed=camera.attach,
        )
        if recorder is not None and recorder.write_failed:
            summary["recording_failed"] = recorder.write_failed
        return summary
    finally:
        if live is not None:
            live.close()


class _FeedCamera:
    """The newest view of the camera the bridge tracks for its agents (``--agents zenoh``), for the
    recording: None until :meth:`attach` hands it the pose feed, and for a feed without a camera."""

    def __init__(self) -> None:
        self._source: Any = None

    def attach(self, feed: Any) -> None:
        self._source = getattr(feed, "source", None)

    def __call__(self) -> Any:
        return None if self._source is None else self._source.latest


class StartRefused(Exception):
    """The start-up checks refused the run (its reason); the ports were closed again, no agent started.
    ``status``: 2, or 1 when a robot's stop could not be sent afterwards."""

    def __init__(self, reason: str, status: int = 2) -> None:
        super().__init__(reason)
        self.status = status


def _check_before_agents(args: argparse.Namespace, config: Config, ports: dict[str, str]) -> None:
    """The in-process run's start-up checks (markers seen, obstacles, references, where the robots are
    seen, the pairing check) on the ports the agents will be handed, then the ports closed for them.
    Raises :class:`StartRefused` with the reason (no agent starts)."""
    with _open_platform(args, config, ports) as platform:
        refusal = _start(args, config, platform)
        if refusal:
            raise StartRefused(*_with_unstopped(platform, refusal))


def _with_unstopped(platform: Platform, refusal: str) -> tuple[str, int]:
    """A start-up refusal, every robot stopped: its text, with the robots whose stop could not be sent,
    and the exit status (2; 1 with such a robot). The pairing check turns each robot: when a link dies
    meanwhile (a pulled hub, the lab's power), that robot may be turning yet (it exited 2, 'no robot
    moved', and said nothing)."""
    stopped = platform.stop_all()
    lost = [f"robot {rid} (port {platform.ports.get(rid)})" for rid, ok in stopped.items() if not ok]
    if not lost:
        return refusal, 2
    said = f"the stop of {', '.join(lost)} could not be sent: {MAY_BE_MOVING}; stop it by hand (its power switch)"
    return f"{refusal}\n{said}", 1


def _rehearse(stack: contextlib.ExitStack, source: Path, config: Config) -> tuple[Config, dict[str, str], Any]:
    """Start the emulated lab of ``source`` (stopped with ``stack``); the configuration and ports to run
    on it, and the :class:`bridge.rehearsal.RehearsalProcess` (told when the run starts)."""
    from .rehearsal import RehearsalProcess

    rehearsal = stack.enter_context(RehearsalProcess(source))
    print(rehearsal.describe(config), flush=True)
    cam = config.camera
    given = [
        f"{key} {value}"
        for key, value in (("camera.source", cam and cam.source), ("camera.calibration", cam and cam.calibration))
        if value
    ]
    if given and rehearsal.camera_url:  # a newcomer took the rehearsal for a test of their calibration
        print(
            f"the rehearsal's own camera stream and calibration stand in for the file's {' and '.join(given)}: "
            "those are not used here ('tracker-calibrate check' on a frame of your camera checks a calibration)",
            flush=True,
        )
    return rehearsal.configure(config), rehearsal.ports, rehearsal


def _start(args: argparse.Namespace, config: Config, platform: Platform) -> str:
    """Say what is connected, wait for every robot to be seen, check pairing; why not to start ('' to go)."""
    watched = config.pose_source == "camera"  # a camera's first frames take a moment; other sources answer at once
    missing = wait_for_poses(platform, FIRST_POSES_TIMEOUT) if watched else []
    for robot_id in platform.robot_ids:
        seen = None if not watched else robot_id not in missing
        print(describe_robot(platform, robot_id, seen=seen), flush=True)
    if missing:
        names = ", ".join(f"robot {rid} (port {platform.ports[rid]})" for rid in missing)
        why = platform.camera_problem()
        check = why if why else "check that each marker is on its robot and in view, camera.source and the calibration"
        return f"not seen within {FIRST_POSES_TIMEOUT:.0f} s: {names}; {check}; no robot was moved"
    # on a real floor the file's start poses are not where the robots are: check where they are seen
    # (the mock's robots start where the file puts them, which its checks already passed)
    refusal = _check_obstacles(platform) or ("" if args.mock else _check_references(platform))
    refusal = refusal or ("" if args.mock else _check_seen_places(platform))
    if refusal:
        return refusal
    if _wants_pairing_check(args, config):
        problems = check_pairing(platform, config.control_period)
        if problems:
            return "the pairing check failed, no run started:\n  " + "\n  ".join(problems)
        print(f"pairing check: every robot turned its own marker ({len(platform.robot_ids)} robots)", flush=True)
    return ""


OBSTACLE_MOVED = 0.1
"""m: a tracked obstacle this far from where the configuration expects it is worth a word at start-up."""


def _check_obstacles(platform: Platform) -> str:
    """Every marked obstacle seen by the camera (why not to start, or ''); a word on those far from
    where the configuration expects them (the camera's place is the one used)."""
    placed, ages = platform.obstacle_places()
    markers = {
        f"obstacle {i}": m
        for i, m in (platform.config.camera.obstacle_markers if platform.config.camera else {}).items()
    }
    unseen = [f"{key} (marker {markers.get(key)})" for key, age in ages.items() if math.isinf(age)]
    if unseen:
        return (
            f"not seen by the camera: {', '.join(unseen)}; an obstacle the robots cannot see is not avoided: "
            "check its marker is on top and in view, or remove its marker from the configuration; no robot was moved"
        )
    for seen, expected in zip(placed, platform.config.obstacles, strict=True):
        off = math.hypot(seen.x - expected.x, seen.y - expected.y)
        if seen.key in ages and off > OBSTACLE_MOVED:
            print(
                f"{seen.key} is at ({seen.x:.2f}, {seen.y:.2f}) m, {off:.2f} m from where the configuration "
                "expects it: the camera's place is used",
                flush=True,
            )
    return ""


REFERENCE_MOVED = 0.02
"""m: a floor reference marker seen this far from where the calibration surveyed it means the camera
(or the marker) has moved since the calibration; the tracker reads a still one within a millimetre."""


def _check_references(platform: Platform) -> str:
    """The calibration's floor reference markers in view, where it surveyed them (why not to start,
    or ''): a bumped camera puts every pose a few centimetres off, which no other start-up check sees."""
    offsets = platform.reference_offsets()
    if not offsets:
        watched = platform.reference_ids()
        if watched:  # another floor's calibration, or the markers taken up: say that nothing was checked
            log.warning(
                "calibration check: none of the calibration's floor reference markers (%s) is in view: whether "
                "the camera moved since its calibration is not checked (a camera bumped a few centimetres puts "
                "every pose off; 'tracker-calibrate check' on a frame shows it)",
                ", ".join(map(str, watched)),
            )
        return ""
    moved = {mid: off for mid, off in sorted(offsets.items()) if off > REFERENCE_MOVED}
    if moved:
        seen = ", ".join(f"marker {mid} {off * 100:.1f} cm" for mid, off in moved.items())
        return (
            f"floor reference markers are seen away from where the calibration surveyed them ({seen}; more "
            f"than {REFERENCE_MOVED * 100:.0f} cm): the camera has moved since its calibration, or the markers "
            "have; run 'tracker-calibrate floor … --force' again with the camera as it is, or put the markers back; "
            "no robot was moved"
        )
    worst = max(offsets.values())
    print(
        f"calibration check: reference marker(s) {', '.join(map(str, sorted(offsets)))} seen where surveyed "
        f"(within {worst * 1000:.1f} mm)",
        flush=True,
    )
    return ""


def _check_seen_places(platform: Platform) -> str:
    """Where the platform sees the robots now, checked as the configuration's start poses are: each
    body inside the arena, clear of the obstacles and of the other robots (why not to start, or '').
    A wrong calibration or the calibration of another camera puts them off the floor or on each
    other, and the robots would be driven on those poses."""
    config = platform.config
    r, a = config.geometry.body_radius, config.arena
    seen = sorted(platform.poses().items())
    obstacles, _ = platform.obstacle_places()
    problems = []
    for k, kind, other, depth in body_conflicts([(p.x, p.y) for _, p in seen], a, obstacles, r):
        rid, pose = seen[k]
        at = f"robot {rid} is seen at ({pose.x:.3f}, {pose.y:.3f}) m"
        if kind == "arena":
            problems.append(
                f"{at}, its body (radius {r:g} m) not inside the arena "
                f"[{a.x_min:g}, {a.x_max:g}] x [{a.y_min:g}, {a.y_max:g}] m"
            )
        elif kind == "obstacle":
            o = obstacles[other]
            problems.append(f"{at}, on {o.key} (at ({o.x:.3f}, {o.y:.3f}) m) by {depth * 100:.1f} cm")
        else:
            other_id, other_pose = seen[other]
            problems.append(
                f"{at}, on robot {other_id} (at ({other_pose.x:.3f}, {other_pose.y:.3f}) m) by {depth * 100:.1f} cm"
            )
    if not problems:
        return ""
    return (
        "where the robots are seen, they cannot start:\n  "
        + "\n  ".join(problems)
        + "\nplace them on the floor apart and off the obstacles, or check the arena and the camera's "
        "calibration (made for this camera and image size?); no robot was moved"
    )


def _finish(config: Config, out: RunFolder, summary: dict[str, Any], recorded: Path | None = None) -> int:
    """Summary file, plots and the closing lines; the exit status says how the run ended."""
    status, written = 0, True
    before = received()
    try:
        with shielded():  # a signal now must not leave a half-written summary, nor hide how the run went
            try:
                write_summary(out.summary, summary)
            except OSError as error:
                print(f"formation-bridge: could not write the summary {out.summary}: {error}", file=sys.stderr)
                status, written = 1, False
            _say("\n".join(_describe(summary, out, summary_written=written, recorded=recorded).splitlines()[:-1]))
        if out.plots is not None:
            came = received()
            try:
                if came != before:  # a signal came meanwhile: no plots
                    raise RunInterrupted(f"interrupted ({signal.Signals(came or 0).name})", came or 0)
                status = max(status, _plots(out, config))
            except RunInterrupted as interruption:  # said here, so that the verdict stays the last line
                print(
                    f"formation-bridge: {interruption} while plotting: not every panel is drawn "
                    f"('formation-bridge plot {out.folder}' draws them)",
                    file=sys.stderr,
                    flush=True,
                )
    finally:
        _say(summary["verdict"])  # the last line, whatever ended the plots
    signum = received()
    if signum is not None:
        return exit_status(signum)
    return status if summary["end_reason"] == "duration reached" and summary["ok"] else 1


def _say(text: str) -> None:
    """Print ``text``; a terminal closed (SIGHUP) or a reader gone is no error: the summary file has it all."""
    try:
        print(text, flush=True)
    except OSError as error:
        if error.errno not in (errno.EPIPE, errno.EIO):
            raise
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (silence the interpreter's final flush)


def _plots(out: RunFolder, config: Config) -> int:
    try:
        from .plot import plot_run
    except ImportError:
        print("formation-bridge: --plot needs matplotlib: pip install 'khepera-formation[plot]'", file=sys.stderr)
        return 2
    try:
        written = plot_run(out.log, out.plots or out.folder, config)
    except (OSError, ValueError) as error:
        print(f"formation-bridge: no plots: {error}", file=sys.stderr)
        return 1
    print(f"plots: {', '.join(str(p) for p in written)}")
    return 0


def _open_platform(
    args: argparse.Namespace, config: Config, ports: dict[str, str], *, identify: bool = False
) -> Platform:
    """The emulated platform of a scenario (``--mock``) or the real robots on their ports; ``identify``:
    the camera watches every marker of its dictionary, not only the configured ones."""
    if args.mock:
        from .mock import MockPlatform

        return MockPlatform(
            config, camera=args.camera, realtime=args.realtime, camera_source=args.camera_source, identify=identify
        )
    return RealPlatform(
        config, ports, camera_source=args.camera_source, pace=not args.as_fast_as_possible, identify=identify
    )


def _wants_pairing_check(args: argparse.Namespace, config: Config) -> bool:
    """Mock: on request with the camera; real robots with a live camera: unless skipped."""
    if args.mock:
        return bool(args.camera and args.pairing_check)
    if config.pose_source != "camera" or args.skip_pairing_check:
        return False
    recording = recorded_camera(config, args.camera_source)
    if recording is not None:
        log.warning("replaying %s: the pairing check is skipped (a recorded marker cannot turn on command)", recording)
        return False
    return True


def _describe(
    summary: dict[str, Any], out: RunFolder, *, summary_written: bool = True, recorded: Path | None = None
) -> str:
    """The closing lines: how the run ended, each robot, the events, the outputs; last the verdict."""
    lines = [
        f"run ended at t={summary['end_time']:.2f} s: {summary['end_reason']}; "
        f"collisions: {summary['collisions']['total']} ({_measured_on(summary['collisions'])}); "
        f"overruns: {summary['overruns']}"
    ]
    lines.extend(f"  robot {robot_id}: {_describe_robot(stats)}" for robot_id, stats in summary["robots"].items())
    lines.extend(
        f"  t={e['t']:.2f} s{' robot ' + e['robot'] if e['robot'] else ''}: {e['event']}" for e in summary["events"]
    )
    lines.append(f"run folder: {out.folder}")
    lines.append(f"log: {out.log}")
    lines.append(f"summary: {out.summary}" if summary_written else f"summary: not written ({out.summary})")
    if recorded is not None and summary.get("recording_failed"):
        cut = f"cut short: {summary['recording_failed']}"
        lines.append(f"recording: {recorded} ({cut}; 'formation-bridge replay' and 'plot' read what was written)")
    elif recorded is not None:
        lines.append(f"recording: {recorded} (open it in Foxglove, or 'formation-bridge replay {recorded}')")
    late, steps = summary["overruns"].get("compute", 0), summary.get("steps", 0)
    if late > 0.1 * max(1, steps):
        lines.append(
            f"warning: {late} of {steps} control periods ran late: "
            "this machine is too busy for the control period (close other programs, or raise control_period)"
        )
    lines.append(summary["verdict"])
    return "\n".join(lines)


def _measured_on(collisions: dict[str, Any]) -> str:
    """What the collisions were counted on, for the closing lines."""
    source = collisions.get("measured_on", "truth")
    if source == "recording":
        return "on the recording's poses: the robots were driven open loop, where they are is not known"
    if source == "odometry":  # dead reckoning drifts: centimetres a minute, more with wheel slip
        return "on the odometry poses, as are the nodes held: no ground truth on a real floor, and odometry drifts"
    return "on the ground truth" if source == "truth" else f"on the {source} poses: no ground truth on a real floor"


def _metres(value: float | None) -> str:
    """A clearance for the closing lines: millimetres are what matters; '–' when there was none to measure."""
    return "–" if value is None else f"{value:.3f} m"


POSE_ERROR_SHOWN = 0.01
"""m: a measured pose this far off the truth (odometry drift, a camera error) is worth a word."""


def _describe_robot(stats: dict[str, Any]) -> str:
    holds = {True: "holds its node", False: "NOT on its node", None: "no node at the end"}[stats["holds_node"]]
    parked = stats["holds_node"] is None and stats.get("last_mode") == "park"
    if parked:
        holds = "parked (no node for it at the end)"
    settle = stats["settle_time_after_start"]
    error, known = stats["final_error"], stats.get("last_known_error")
    final = "–" if error is None else f"{round(error, 4)} m"
    if known is not None:
        final += f" (last known {round(known['error'], 4)} m at t={known['t']:.2f} s)"
    final = f"{final} from its parking place" if parked else f"final error {final}"
    text = (
        f"{holds}, settled {'never' if settle is None else f'{settle:.1f} s after start'}, "
        f"{final}, "
        f"min clearance obstacle {_metres(stats['min_obstacle_clearance'])} / robot "
        f"{_metres(stats['min_robot_clearance'])}, "
        f"switches {stats['switches']}"
    )
    if stats["stopped_time"]:
        reasons = ", ".join(f"{kind} {seconds:.1f} s" for kind, seconds in stats["stopped_reasons"].items())
        text += f", safety-stopped {stats['stopped_time']:.1f} s ({reasons})"
    if stats["stuck_time"]:
        text += f", stuck {stats['stuck_time']:.1f} s"
    drift = stats.get("pose_error")
    if drift and drift["max"] >= POSE_ERROR_SHOWN:
        text += (
            f", measured pose {drift['final'] * 100:.1f} cm off the truth at the end (max {drift['max'] * 100:.1f} cm)"
        )
    return text


def _plot_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="formation-bridge plot",
        description="Draw the paper's panels (and an animation) from a run folder, a log or a recording.",
    )
    parser.add_argument("run", metavar="RUNDIR|LOG.csv|RUN.mcap", help="a run folder, a run log CSV or a run.mcap")
    parser.add_argument("--out", help="output folder (default: the run's folder)")
    parser.add_argument(
        "--config", help="configuration the run used (default: the run folder's config.yaml, or the recording's)"
    )
    parser.add_argument("--force", action="store_true", help="replace panels already in the output folder")
    parser.add_argument(
        "--animate",
        nargs="?",
        const="",
        metavar="FILE.gif|FILE.mp4",
        help="also one animated view of the run (GIF through Pillow, MP4 through ffmpeg), for talks; "
        "default run.mp4 in the output folder when ffmpeg is installed, else run.gif",
    )
    args = parser.parse_args(argv)
    run = Path(args.run)
    log_path = run / "run.csv" if run.is_dir() else run
    if run.is_dir() and not log_path.exists() and (run / "run.mcap").exists():
        log_path = run / "run.mcap"
    if not log_path.exists():
        print(
            f"formation-bridge plot: {log_path}: no such file; expected a run folder (runs/<stamp>-<name>/), "
            "its run.csv or its run.mcap",
            file=sys.stderr,
        )
        return 2
    from .replay import ReplayError

    try:
        from .plot import animate_run, default_animation, plot_run

        out = Path(args.out or log_path.parent)
        existing = [name for name in PANELS if (out / name).exists()]
        animation = None if args.animate is None else Path(args.animate or out / default_animation())
        if animation is not None and animation.exists():
            existing.append(str(animation))
        if existing and not args.force:
            print(
                f"formation-bridge plot: {out} already has {', '.join(existing)}; nothing is overwritten "
                "(--out DIR for another folder, --force to replace them)",
                file=sys.stderr,
            )
            return 2
        config = _plot_config(args.config, log_path)
        written = plot_run(log_path, out, config)
        if animation is not None:
            written.append(animate_run(log_path, animation, config))
    except ImportError:
        print("formation-bridge plot: needs matplotlib: pip install 'khepera-formation[plot]'", file=sys.stderr)
        return 2
    except UnicodeDecodeError:
        print(f"formation-bridge plot: {log_path}: not a run log (binary, not UTF-8 text)", file=sys.stderr)
        return 2
    except (ConfigError, OSError, ValueError, ReplayError) as error:
        print(f"formation-bridge plot: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "formation-bridge plot: interrupted (SIGINT); the panels written are whole; no animation",
            file=sys.stderr,
        )
        return exit_status(signal.SIGINT)
    print(f"plots: {', '.join(str(p) for p in written)}")
    return 0


def _plot_config(explicit: str | None, log_path: Path) -> Config | None:
    """The configuration to plot with: ``--config``, else the run folder's config.yaml, else the recording's."""
    if explicit:
        return load_config(explicit)
    recorded = log_path.parent / "config.yaml"
    if recorded.exists():
        return load_config(recorded)
    if log_path.suffix == ".mcap":
        from .replay import recorded_config

        config = recorded_config(log_path)
        if config is not None:
            return config
    print(f"formation-bridge plot: no {recorded}: obstacles are not drawn (give --config)", file=sys.stderr)
    return None


def _replay_main(argv: list[str]) -> int:
    """``formation-bridge replay RUN.mcap [--live HOST:PORT] [--speed X] [--now]``; the exit status."""
    parser = argparse.ArgumentParser(
        prog="formation-bridge replay", description="Play a run's recording into the live view (Foxglove)."
    )
    parser.add_argument("recording", metavar="RUN.mcap|RUNDIR", help="a run's run.mcap, or its run folder")
    parser.add_argument(
        "--live",
        nargs="?",
        default=DEFAULT_ADDRESS,
        const=DEFAULT_ADDRESS,
        metavar="HOST:PORT",
        help=f"where to serve it (default {DEFAULT_ADDRESS})",
    )
    parser.add_argument("--speed", type=float, default=1.0, metavar="X", help="X times the recorded speed (default 1)")
    parser.add_argument("--now", action="store_true", help="start at once, not when the first client subscribes")
    args = parser.parse_args(argv)
    path = Path(args.recording)
    if path.is_dir():
        if not (path / "run.mcap").exists() and (path / "run.csv").exists():
            print(
                f"formation-bridge replay: {path} has no run.mcap: the run was made with --no-record "
                f"('formation-bridge plot {path}' draws its log)",
                file=sys.stderr,
            )
            return 2
        path = path / "run.mcap"
    if not args.speed > 0:
        print(f"formation-bridge replay: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    import foxglove

    from .replay import Replay, ReplayError

    context = foxglove.Context()
    try:
        replay = Replay(path, context)
        if replay.cut_short:
            print(f"formation-bridge replay: warning: {replay.cut_short}", file=sys.stderr)
        with LiveView(context, *parse_address(args.live)) as live:
            print(f"replaying {path} ({replay.duration:.1f} s) on {live.url}", flush=True)
            if not args.now:
                print("waiting for a client (Foxglove: Open connection → Foxglove WebSocket)…", flush=True)
                live.wait_for_client()
            try:
                count = replay.play(args.speed)
            finally:
                replay.close()
    except (ReplayError, LiveError) as error:
        print(f"formation-bridge replay: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("formation-bridge replay: interrupted", file=sys.stderr)
        return 130
    try:
        print(f"replayed {count} messages")
    except BrokenPipeError:  # | head: the reader took what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit must not raise again
        return 128 + signal.SIGPIPE
    return 0


def _stop_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="formation-bridge stop", description="Stop robots left moving.")
    parser.add_argument("ports", nargs="*", help="serial devices or URLs")
    parser.add_argument("--zenoh", action="store_true", help="publish a stop every formation-agent obeys at once")
    parser.add_argument(
        "--connect", action="append", default=[], type=endpoint, metavar="ENDPOINT", help="with --zenoh: tcp/HOST:7447"
    )
    parser.add_argument("--config", metavar="FILE.yaml", help="with --zenoh: the formation's name and endpoints")
    args = parser.parse_args(argv)
    if args.zenoh:
        from .distributed.coordinator import publish_stop

        try:
            print(publish_stop(args.config, args.connect))
        except (ConfigError, DistributedError) as error:
            print(f"formation-bridge stop: {error}", file=sys.stderr)
            return 2
        if args.config is None:  # agents of a file naming its own formation listen elsewhere
            print(
                "formation-bridge stop: to the formation named 'khepera' (the default); for one whose "
                "configuration sets distributed.name, give --config FILE.yaml",
                file=sys.stderr,
            )
        return 0
    if not args.ports:
        parser.error("give the robots' ports, or --zenoh")
    status = 0
    for port in args.ports:
        try:
            held = stop_robot(port)
        except KheperaError as error:
            print(f"{port}: could not stop: {error}", file=sys.stderr)
            status = 1
            continue
        if not held:
            print(f"{port}: stopped")
            continue
        # the stop went, but a program still driving the robot would start it again at its next command
        # (a newcomer's robot was 'stopped' and drove on: the run it belonged to was alive)
        holders = ", ".join(f"pid {pid} ({command})" for pid, command in port_holders(port)) or "another program"
        print(
            f"{port}: stop sent, but {holders} holds the port and may drive the robot again: end it (Ctrl-C in "
            "its terminal, or kill PID) to stop the robot for good",
            file=sys.stderr,
        )
        status = 1
    return status


def port_holders(port: str) -> list[tuple[int, str]]:
    """(pid, command line) of the processes holding ``port``'s exclusive lock, as the driver takes it
    (``flock``; Linux's ``/proc/locks``): the program driving that robot. Empty elsewhere, for a URL,
    or where it cannot tell."""
    try:
        st = os.stat(os.path.realpath(port, strict=True))
        locks = Path("/proc/locks").read_text()
    except OSError:
        return []
    inode = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    found = []
    for line in locks.splitlines():
        fields = line.split()  # "1: FLOCK  ADVISORY  WRITE 3189 00:1b:3 0 EOF"
        if len(fields) > 5 and fields[1] == "FLOCK" and fields[5] == inode and fields[4].isdigit():
            pid = int(fields[4])
            try:
                words = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
            except OSError:
                words = []
            found.append((pid, _command(words) or "?"))
    return found


def _command(words: list[str]) -> str:
    """A process's command line as a person typed it: without the interpreter, the program's own name."""
    words = [w for w in words if w]
    if words and Path(words[0]).name.startswith("python"):
        words = words[1:]
    if words:
        words[0] = Path(words[0]).name
    return " ".join(words)[:100]


if __name__ == "__main__":
    raise SystemExit(main())
