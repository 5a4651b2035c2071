"""``formation-bridge``: run the formation controller on real or emulated Khepera III robots.

formation-bridge --mock                                  # the default scenario on emulated robots
formation-bridge --mock --scenario bridge/scenarios/fig7_obstacles.yaml --plot out/
formation-bridge --config lab.yaml --port 1=/dev/ttyUSB0 --port 2=/dev/rfcomm0
formation-bridge plot out/run.csv --out out/
formation-bridge stop /dev/ttyUSB0 /dev/rfcomm0
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any

from khepera import Khepera3, KheperaError

from .config import Config, ConfigError, load_config
from .pairing import check_pairing
from .platform import Platform, RealPlatform, resolve_ports
from .runlog import RunLog, write_summary
from .runtime import RunInterrupted, Runtime, scale_speeds
from .scenarios import scenario_path

DEFAULT_OUTPUT = Path("out")

log = logging.getLogger("formation-bridge")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-bridge",
        description="Formation navigation of Khepera III robots (Benzerrouk et al., IROS 2010).",
        epilog="Sub-commands: 'formation-bridge plot LOG.csv --out DIR', 'formation-bridge stop PORT...'.",
    )
    parser.add_argument("--config", metavar="FILE.yaml", help="platform configuration")
    parser.add_argument("--scenario", metavar="FILE.yaml", help="a configuration plus its simulation section")
    parser.add_argument(
        "--port",
        action="append",
        default=[],
        metavar="[ID=]DEVICE",
        help="robot link (repeatable); a single --port DEVICE runs one robot",
    )
    parser.add_argument("--mock", action="store_true", help="run on emulated robots (kh3sim://) on a virtual clock")
    parser.add_argument("--camera", action="store_true", help="mock: poses only through the synthetic camera")
    parser.add_argument("--camera-source", metavar="FILE", help="recorded video standing in for the camera")
    parser.add_argument("--duration", type=float, metavar="SECONDS", help="run time (default: from the file)")
    parser.add_argument("--log", metavar="FILE.csv", help="run log (mock default: out/run.csv)")
    parser.add_argument("--summary", metavar="FILE.json", help="run summary (mock default: out/summary.json)")
    parser.add_argument("--plot", metavar="DIR", help="write the paper's figure panels as PNG (needs matplotlib)")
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
    parser.add_argument("-v", "--verbose", action="store_true", help="log more to stderr")
    return parser


def default_scenario() -> Path:
    return scenario_path()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "plot":
        return _plot_main(argv[1:])
    if argv and argv[0] == "stop":
        return _stop_main(argv[1:])
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.print_config:
        print((Path(__file__).parent / "default_config.yaml").read_text(encoding="utf-8"), end="")
        return 0
    try:
        return _run(args)
    except BrokenPipeError:  # the reader of our output went away (| head): not an error of the run
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (silence the interpreter's final flush)
        return 0
    except ConfigError as error:
        print(f"formation-bridge: {error}", file=sys.stderr)
        return 2
    except KheperaError as error:
        print(f"formation-bridge: {error}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    if args.camera and not args.mock:
        print("formation-bridge: --camera is for --mock; on real robots set pose_source: camera", file=sys.stderr)
        return 2
    if not 0 < args.speed_scale <= 1:
        print(f"formation-bridge: --speed-scale must be in (0, 1], got {args.speed_scale}", file=sys.stderr)
        return 2
    if not args.mock and not args.config:
        print("formation-bridge: real robots need --config FILE.yaml (or use --mock)", file=sys.stderr)
        return 2
    if args.mock:
        config = load_config(Path(args.scenario or args.config or default_scenario()), require_simulation=True)
        log_path, summary_path = args.log or DEFAULT_OUTPUT / "run.csv", args.summary or DEFAULT_OUTPUT / "summary.json"
    else:
        config = load_config(args.config)
        log_path, summary_path = args.log, args.summary
    with _open_platform(args, config) as platform:
        if _wants_pairing_check(args, config):
            problems = check_pairing(platform, config.control_period)
            if problems:
                print("formation-bridge: the pairing check failed, no run started:", file=sys.stderr)
                for problem in problems:
                    print(f"  {problem}", file=sys.stderr)
                return 2
            print(f"pairing check: every robot turned its own marker ({len(platform.robot_ids)} robots)")
        run_log = RunLog(log_path)
        runtime = Runtime(scale_speeds(config, args.speed_scale), platform, run_log)
        previous_handlers = _install_signal_handlers()
        try:
            runtime.run(args.duration or config.duration)
        finally:
            for signum, handler in previous_handlers.items():
                signal.signal(signum, handler)
            run_log.close()
            if runtime.summary_result is not None and summary_path:
                write_summary(summary_path, runtime.summary_result)
    summary = runtime.summary_result
    assert summary is not None
    if args.plot:
        from .plot import plot_run

        try:
            written = plot_run(log_path, args.plot, config)
        except ImportError:
            print("formation-bridge: --plot needs matplotlib: pip install 'khepera-formation[plot]'", file=sys.stderr)
            return 2
        print(f"plots: {', '.join(str(p) for p in written)}")
    print(_describe(summary, log_path, summary_path))
    return 0


def _open_platform(args: argparse.Namespace, config: Config) -> Platform:
    """The emulated platform of a scenario (``--mock``) or the real robots on their ports."""
    if args.mock:
        from .mock import MockPlatform

        return MockPlatform(config, camera=args.camera)
    return RealPlatform(config, resolve_ports(config, args.port), camera_source=args.camera_source)


def _wants_pairing_check(args: argparse.Namespace, config: Config) -> bool:
    """Mock: on request with the camera; real robots with a live camera: unless skipped."""
    if args.mock:
        return bool(args.camera and args.pairing_check)
    if config.pose_source != "camera" or args.skip_pairing_check:
        return False
    if args.camera_source:
        log.warning(
            "replaying %s: the pairing check is skipped (a recorded marker cannot turn on command)", args.camera_source
        )
        return False
    return True


def _describe(summary: dict[str, Any], log_path: Any, summary_path: Any) -> str:
    lines = [
        f"run ended at t={summary['end_time']:.2f} s: {summary['end_reason']}; "
        f"collisions: {summary['collisions']['total']}; overruns: {summary['overruns']}"
    ]
    for robot_id, stats in summary["robots"].items():
        settle = stats["settle_time_after_start"]
        error = stats["final_error"]
        lines.append(
            f"  robot {robot_id}: settled {'never' if settle is None else f'{settle:.1f} s after start'}, "
            f"final error {error if error is None else round(error, 4)} m, "
            f"min clearance obstacle {stats['min_obstacle_clearance']} m / robot {stats['min_robot_clearance']} m, "
            f"switches {stats['switches']}"
        )
    if log_path:
        lines.append(f"log: {log_path}")
    if summary_path:
        lines.append(f"summary: {summary_path}")
    return "\n".join(lines)


def _install_signal_handlers() -> dict[int, Any]:
    """SIGINT and SIGTERM end the run the same way (robots stopped, log and summary complete)."""

    def handler(signum: int, frame: object) -> None:
        raise RunInterrupted(f"interrupted ({signal.Signals(signum).name})")

    return {signum: signal.signal(signum, handler) for signum in (signal.SIGINT, signal.SIGTERM)}


def _plot_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="formation-bridge plot", description="Draw the paper's panels from a log.")
    parser.add_argument("log", help="run log CSV")
    parser.add_argument("--out", default="out", help="output folder (default out/)")
    parser.add_argument("--config", help="configuration or scenario, to draw the obstacles")
    args = parser.parse_args(argv)
    try:
        from .plot import plot_run

        config = load_config(args.config) if args.config else None
        written = plot_run(args.log, args.out, config)
    except ImportError:
        print("formation-bridge plot: needs matplotlib: pip install 'khepera-formation[plot]'", file=sys.stderr)
        return 2
    except (ConfigError, OSError, ValueError) as error:
        print(f"formation-bridge plot: {error}", file=sys.stderr)
        return 2
    print(f"plots: {', '.join(str(p) for p in written)}")
    return 0


def _stop_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="formation-bridge stop", description="Stop robots left moving.")
    parser.add_argument("ports", nargs="+", help="serial devices or URLs")
    args = parser.parse_args(argv)
    status = 0
    for port in args.ports:
        try:
            with Khepera3(port, deadman=None, profile=None) as robot:
                robot.stop()
            print(f"{port}: stopped")
        except KheperaError as error:
            print(f"{port}: could not stop: {error}", file=sys.stderr)
            status = 1
    return status


if __name__ == "__main__":
    raise SystemExit(main())
