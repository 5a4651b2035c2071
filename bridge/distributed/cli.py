"""``formation-agent``: the command line of one robot's agent process (:mod:`.agent`).

formation-agent --robot 2 --config lab.yaml --port /dev/ttyUSB1 --connect tcp/BRIDGE-HOST:7447

Prints ``ready`` (flushed) once its link and its Zenoh session are open; runs until a stop is
published (``formation-bridge stop --zenoh``), SIGINT, SIGTERM or SIGHUP, then stops the robot.
Exit status: 0 stopped, 1 the link or the session did not open or the bridge went silent, 2 bad
input (configuration, robot, endpoint; a configuration other than the bridge's; a second agent for
a robot that has one).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from khepera import KheperaError

from ..config import Config, ConfigError, load_config
from ..config.distributed import endpoint
from .agent import BRIDGE_GONE, STANDS_DOWN, FormationAgent, OneRobot
from .errors import DistributedError
from .transport import Bus

__all__ = ["build_parser", "main"]

log = logging.getLogger("formation-agent")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-agent",
        description="One robot's formation agent over Zenoh (its link, its safety, its controller).",
        epilog="Prints 'ready' once its link and session are open; runs until a stop is published "
        "('formation-bridge stop --zenoh'), SIGINT or SIGTERM. Exit status: 0 stopped, 1 link error, 2 bad input.",
    )
    parser.add_argument("--robot", required=True, metavar="ID", help="the robot this agent drives")
    parser.add_argument("--config", required=True, metavar="FILE.yaml", help="the formation's configuration")
    parser.add_argument("--port", metavar="DEVICE", help="the robot's link (default: robots[].port in the file)")
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint (tcp/HOST:7447), repeatable",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="also listen here (peer mode), repeatable",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event to stderr")
    return parser


def _port(config: Config, robot_id: str, given: str | None) -> str:
    if given:
        return given
    port = next((r.port for r in config.robots if r.robot_id == robot_id), None)
    if not port:
        raise ConfigError(config.source, [f"robot {robot_id} has no port: give --port DEVICE or set robots[].port"])
    return port


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr, format="agent %(message)s"
    )
    try:
        config = load_config(args.config)
        if args.robot not in {r.robot_id for r in config.robots}:
            known = ", ".join(r.robot_id for r in config.robots)
            raise ConfigError(config.source, [f"--robot {args.robot}: no such robot (robots: {known})"])
        port = _port(config, args.robot, args.port)
    except ConfigError as error:
        print(f"formation-agent: {error}", file=sys.stderr)
        return 2
    distributed = config.distributed
    try:
        platform = OneRobot(config, args.robot, port)
    except KheperaError as error:
        print(f"formation-agent: robot {args.robot}: {error}", file=sys.stderr)
        return 1
    with platform:
        mode = "peer" if args.listen else "client"
        try:
            bus = Bus(
                mode,
                listen=tuple(args.listen),
                connect=tuple(args.connect) or distributed.connect,
                delay=distributed.delay,
                loss=distributed.loss,
                seed=distributed.seed + sum(map(ord, args.robot)),
                connect_timeout=distributed.start_timeout,
            )
        except DistributedError as error:
            print(f"formation-agent: {error}", file=sys.stderr)
            return 1
        with bus:
            agent = FormationAgent(config, args.robot, platform, bus)
            # Ctrl-Z too: a suspended agent would leave its robot at its last speeds
            for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGTSTP):
                signal.signal(signum, lambda number, _: agent.request_stop(signal.Signals(number).name))
            agent.listen()
            print("ready", flush=True)
            reason = agent.run()
            log.warning("robot %s: %s", args.robot, reason)  # why it ended, always: a run that did not start too
    if reason.startswith(STANDS_DOWN):
        return 2
    return 1 if reason.startswith(BRIDGE_GONE) or agent.may_be_moving else 0


if __name__ == "__main__":
    raise SystemExit(main())
