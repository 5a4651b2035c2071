"""``khepera-sim``: serve emulated Khepera III robots over pseudo-terminals or TCP.

The first lines on stdout are one per robot, ``<robot-id> <address>``, flushed at
once; logs go to stderr. Serves until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from khepera.clock import RealClock

from .errors import SimError
from .faults import FaultPlan
from .rules import RULE_SETS
from .servers import PtyServer, RobotServer, TcpServer
from .world import World

ROBOT_SPACING = 0.4
"""Metres between robots placed in a row at start-up."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="khepera-sim",
        description="Serve emulated Khepera III robots that speak the real ASCII protocol.",
        epilog="Example: khepera-sim --pty --robots 3   |   khepera-sim --tcp 127.0.0.1:0 --mute --start 5   |   "
        "khepera-sim --pty --parser kh3server --icrnl off",
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="one pseudo-terminal per robot (open it as a serial port)")
    where.add_argument("--tcp", metavar="HOST:PORT", help="one TCP port per robot from PORT up (0 picks free ports)")
    parser.add_argument("--robots", type=int, default=1, metavar="N", help="number of robots (default 1)")
    parser.add_argument("--firmware", default="3.0", metavar="V.R", help="firmware version answered to B (default 3.0)")
    parser.add_argument(
        "--parser",
        default="strict",
        choices=RULE_SETS,
        help="how command bytes are read: strict (default) answers $ to every form whose meaning differs between "
        "servers; kh3server reads them as K-Team's kh3server does",
    )
    parser.add_argument(
        "--icrnl",
        default="on",
        choices=("on", "off"),
        help="whether the robot's port translates CR to LF, so \\r ends a command (default on, a freshly opened "
        "tty; off: a port left raw, only \\n ends one)",
    )
    parser.add_argument("--baudrate", type=int, default=115200, help="modelled line speed (default 115200)")
    parser.add_argument("--processing", type=float, default=0.0, metavar="S", help="firmware time per command, seconds")
    parser.add_argument(
        "--spin", action="store_true", help="poll instead of sleeping: exact byte times, one busy core per robot"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of noise and fault injection")
    parser.add_argument("--obstacle", action="append", default=[], metavar="X,Y,R", help="circular obstacle (metres)")
    faults = parser.add_argument_group("fault injection (every robot)")
    faults.add_argument("--drop", type=float, default=0.0, metavar="P", help="probability of losing each answer byte")
    faults.add_argument(
        "--corrupt", type=float, default=0.0, metavar="P", help="probability of corrupting each answer byte"
    )
    faults.add_argument("--delay", type=float, default=0.0, metavar="S", help="extra seconds before each answer")
    faults.add_argument("--mute", action="store_true", help="robots answer nothing")
    faults.add_argument("--disconnect", action="store_true", help="links are down")
    faults.add_argument("--blocked", default="", choices=("", "left", "right", "both"), help="blocked wheel(s)")
    faults.add_argument(
        "--start", type=float, default=0.0, metavar="S", help="faults start S seconds after khepera-sim started"
    )
    faults.add_argument(
        "--stop", type=float, default=float("inf"), metavar="S", help="faults end S seconds after khepera-sim started"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every connection to stderr")
    return parser


def _parse_host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise SimError(f"--tcp expects HOST:PORT with PORT in 0-65535, got {text!r}")
    return host, int(port)


def _parse_obstacle(text: str) -> tuple[float, float, float]:
    try:
        x, y, r = (float(part) for part in text.split(","))
    except ValueError:
        raise SimError(f"--obstacle expects X,Y,R in metres, got {text!r}") from None
    return x, y, r


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr)
    try:
        if args.robots < 1:
            raise SimError(f"--robots must be at least 1, got {args.robots}")
        version, _, revision = args.firmware.partition(".")
        if not version.isdigit() or not (revision or "0").isdigit():
            raise SimError(f"--firmware expects VERSION.REVISION such as 3.0, got {args.firmware!r}")
        plan = FaultPlan(
            drop=args.drop,
            corrupt=args.corrupt,
            delay=args.delay,
            mute=args.mute,
            disconnect=args.disconnect,
            blocked=args.blocked,
            start=args.start,
            stop=args.stop,
        )
        world = World(RealClock())
        plan = plan.counted_from(world.clock.now())  # --start/--stop count from khepera-sim's start
        for text in args.obstacle:
            world.add_obstacle(*_parse_obstacle(text))
        servers: list[RobotServer] = []
        host_port = _parse_host_port(args.tcp) if args.tcp else None
        for index in range(args.robots):
            robot_id = str(index + 1)
            robot = world.add_robot(
                robot_id,
                index * ROBOT_SPACING,
                0.0,
                0.0,
                firmware_version=(int(version), int(revision or 0)),
                seed=args.seed + index,
                rules=args.parser,
            )
            robot.faults = plan
            options = {
                "baudrate": args.baudrate,
                "processing": args.processing,
                "seed": args.seed + index,
                "spin": args.spin,
                "icrnl": args.icrnl == "on",
            }
            if host_port is None:
                servers.append(PtyServer(world, robot, **options))
            else:
                port = host_port[1] + index if host_port[1] else 0
                servers.append(TcpServer(world, robot, host_port[0], port, **options))
    except (SimError, OSError) as error:
        print(f"khepera-sim: {error}", file=sys.stderr)
        return 2
    for server in servers:
        print(f"{server.robot.robot_id} {server.address}", flush=True)
    done = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: done.set())
    for server in servers:
        server.start()
    done.wait()
    for server in servers:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
