"""The lab rehearsal: a lab configuration's robots and camera, emulated, on the real clock.

``python -m bridge.rehearsal --config lab.yaml`` is a process of its own that stands in for the
lab: one emulated Khepera III per configured robot, each behind its own pseudo-terminal (a
:class:`sim.servers.PtyServer`), the configured obstacles, and, with ``pose_source: camera``, the
synthetic ceiling camera over the arena served as an MJPEG stream (:class:`sim.stream.MjpegStream`)
with a calibration file of that camera in a temporary folder. It prints, flushed, one line per
item and then ``ready``::

    robot 1 /dev/pts/7
    robot 2 /dev/pts/8
    camera http://127.0.0.1:41234/camera.mjpg
    calibration /tmp/khepera-rehearsal-x1y2/calibration.yaml
    ready

and serves until SIGINT, SIGTERM or SIGHUP (exit status 0), or, with ``--stdin``, until its
standard input ends. With ``--stdin`` it also takes commands, one a line: ``unplug ID`` closes
that robot's pty, as a pulled USB-serial adapter would (the robot keeps the wheel speeds it had:
the firmware has no watchdog); it answers ``unplugged ID``. ``plug ID`` gives an unplugged robot a new
pty, as a re-plugged adapter; it answers ``plugged ID DEVICE``. ``run`` says the bridge's run begins:
the staged faults, camera faults and moving obstacles count from then, as they count from the run's
start in ``--mock`` (``formation-bridge --rehearse`` sends it; before it, and without it, they
count from the rehearsal's start, and moving obstacles stand at their start); it answers ``run``.

Robots start at ``simulation.initial_poses`` when the file has a simulation section (which also
gives the firmware version, batteries, ``faults`` and ``camera_faults`` and the markers robots
wear), else at ``robots[].initial_pose``, else in a row inside the arena (said on stderr).

``formation-bridge --rehearse --config lab.yaml`` runs the real path (ports, real time, the
pairing check, the run folder) against such a process, started and stopped by
:class:`RehearsalProcess`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from khepera.clock import RealClock

from .config import Config, ConfigError, load_config
from .signals import RunInterrupted, received, shielded

if TYPE_CHECKING:
    from sim.servers import PtyServer
    from sim.stream import MjpegStream
    from tracker.markers import MarkerSpec

__all__ = [
    "READY_TIMEOUT",
    "RehearsalError",
    "RehearsalProcess",
    "RehearsalWorld",
    "main",
    "placements",
    "watch_stalls",
]

log = logging.getLogger(__name__)

ROW_SPACING = 0.4
"""m between robots placed in a row (no pose in the file)."""
ROW_MARGIN = 0.2
"""m from the arena's left edge to the first robot of a row."""
READY_TIMEOUT = 30.0
"""s: how long :class:`RehearsalProcess` waits for the rehearsal's ``ready`` line."""
STOP_TIMEOUT = 5.0
"""s: how long :meth:`RehearsalProcess.stop` waits for the rehearsal to exit before killing it."""
BAUDRATE = 115200
"""bit/s: the modelled line speed of every emulated robot's link."""

Placement = tuple[float, float, float]


class RehearsalError(Exception):
    """The rehearsal process could not be started or did not say where its robots are."""


def placements(config: Config) -> tuple[dict[str, Placement], tuple[str, ...]]:
    """Robot id → (x m, y m, θ rad) where the rehearsal puts it, and the ids placed in a row.

    ``simulation.initial_poses`` when the file has a simulation section, else each robot's
    ``initial_pose``; robots without one stand in a row along the arena's middle, heading +x,
    :data:`ROW_SPACING` apart (closer when the arena is too narrow).
    """
    if config.simulation is not None:
        return dict(config.simulation.initial_poses), ()
    poses = {r.robot_id: r.initial_pose for r in config.robots if r.initial_pose is not None}
    row = tuple(r.robot_id for r in config.robots if r.initial_pose is None)
    arena = config.arena
    room = max(0.0, arena.x_max - arena.x_min - 2 * ROW_MARGIN)
    spacing = min(ROW_SPACING, room / max(1, len(row) - 1))
    y = (arena.y_min + arena.y_max) / 2
    for index, robot_id in enumerate(row):
        poses[robot_id] = (arena.x_min + ROW_MARGIN + index * spacing, y, 0.0)
    return poses, row


class RehearsalWorld:
    """The emulated lab of a configuration: world, one pty per robot, camera stream and calibration.

    Args:
        config: the lab configuration.
        folder: where the calibration file of the synthetic camera is written.
        host: address the camera stream listens on.
        port: TCP port of the camera stream (0 picks a free one).

    Raises:
        ConfigError: a simulation fault the emulator cannot take.
        sim.SimError, OSError: no pty or no port for the stream.
    """

    def __init__(self, config: Config, folder: Path, *, host: str = "127.0.0.1", port: int = 0) -> None:
        import sim
        from sim.servers import PtyServer

        self.config = config
        self.world = sim.World(RealClock())
        self.origin = self.world.clock.now()
        self.run_began: float | None = None
        """The world's clock (s) when the bridge's run began (:meth:`start_run`; None: not yet)."""
        self.servers: dict[str, PtyServer] = {}
        self.camera_url: str | None = None
        self.calibration: Path | None = None
        self._stream: MjpegStream | None = None
        self._camera: Any = None
        self._lock = threading.Lock()
        poses, self.in_row = placements(config)
        try:
            self._populate(poses)
            for index, robot in enumerate(config.robots):
                emulated = self.world.robot(robot.robot_id)
                server = PtyServer(self.world, emulated, baudrate=BAUDRATE, processing=0.0, seed=index)
                self.servers[robot.robot_id] = server
                server.start()
            if config.pose_source == "camera":
                self._serve_camera(folder, host, port)
        except BaseException:
            self.close()
            raise

    def _populate(self, poses: dict[str, Placement]) -> None:
        from .mock import populate

        populate(self.world, self.config, poses, fault_origin=self.origin)
        for obstacle in self.world.obstacles:  # a moving obstacle stands at its start until the run begins
            obstacle.motion = None

    def start_run(self) -> float | None:
        """The bridge's run begins now: the faults, camera faults and moving obstacles count from here
        (a fault staged for t = 8 s struck during the start-up's pairing check, 4.6 s early). Once: a
        second call changes nothing (moving obstacles would jump back to their start) and gives how
        long ago (s) the run began; None the first time."""
        from .mock import along

        now = self.world.clock.now()
        if self.run_began is not None:
            return now - self.run_began
        self.run_began = now
        shift, self.origin = now - self.origin, now
        for robot in self.world.robots.values():
            if robot.faults is not None:
                robot.faults = robot.faults.counted_from(shift)
        for obstacle in self.world.obstacles:
            path = self.config.obstacle_paths.get(obstacle.name)
            if path is not None:
                obstacle.motion = along(path, now)
        if self._camera is not None:
            self._camera.faults = tuple(
                dataclasses.replace(f, start=f.start + shift, stop=f.stop + shift) for f in self._camera.faults
            )
        return None

    def _serve_camera(self, folder: Path, host: str, port: int) -> None:
        """The synthetic camera over the arena as an MJPEG stream, and its calibration file."""
        from sim.stream import MjpegStream
        from tracker.calibration import Calibration

        from .mock import synthetic_camera

        cam = self.config.camera
        assert cam is not None
        references = floor_references(self.config)
        camera = self._camera = synthetic_camera(self.config, self.world, origin=self.origin, references=references)
        self.calibration = folder / "calibration.yaml"
        surveyed = {mid: spec.position for mid, spec in references.items() if spec.position is not None}
        Calibration(camera.camera, cam.dictionary, cam.marker_size, surveyed, {}).save(self.calibration)
        self._stream = MjpegStream(camera, cam.rate, host=host, port=port).start()
        self.camera_url = self._stream.url

    def lines(self) -> list[str]:
        """What the rehearsal prints: ``robot <id> <device>`` per robot, ``camera <url>``, ``calibration <path>``."""
        lines = [f"robot {robot_id} {server.address}" for robot_id, server in self.servers.items()]
        if self.camera_url is not None:
            lines.append(f"camera {self.camera_url}")
        if self.calibration is not None:
            lines.append(f"calibration {self.calibration}")
        return lines

    def unplug(self, robot_id: str) -> None:
        """Close ``robot_id``'s pty: the host's port fails as if its adapter were pulled out.

        Raises:
            KeyError: no such robot (or already unplugged).
        """
        with self._lock:
            server = self.servers.pop(robot_id)
        server.stop()

    def plug(self, robot_id: str) -> str:
        """Give unplugged ``robot_id`` a new pty, as a re-plugged adapter (the robot as it is now); its device.

        Raises:
            KeyError: no such robot, or it is plugged in.
        """
        from sim.servers import PtyServer

        ids = [robot.robot_id for robot in self.config.robots]
        with self._lock:
            if robot_id in self.servers or robot_id not in ids:
                raise KeyError(robot_id)
            emulated = self.world.robot(robot_id)
            server = PtyServer(self.world, emulated, baudrate=BAUDRATE, processing=0.0, seed=ids.index(robot_id))
            server.start()
            self.servers[robot_id] = server
        return server.address

    def close(self) -> None:
        """Stop the camera stream and every pty server; safe to call twice."""
        with self._lock:
            servers, self.servers = list(self.servers.values()), {}
            stream, self._stream = self._stream, None
        if stream is not None:
            stream.close()
        for server in servers:
            server.stop()
        self.world.close()


# ---------------------------------------------------------------------- the rehearsal process


REFERENCE_INSET = 0.08
"""m from each corner of the arena to the centre of the floor reference marker the rehearsal lays there."""


def floor_references(config: Config) -> dict[int, MarkerSpec]:
    """The four floor reference markers of the rehearsal's floor, one near each corner of the arena,
    as a lab calibrates on (and its calibration file lists): the highest ids of the camera's dictionary
    that no robot or obstacle wears."""
    from tracker.markers import MarkerSpec, get_dictionary

    cam = config.camera
    assert cam is not None
    worn = set(config.simulation.markers.values()) if config.simulation is not None else set()
    used = worn | {r.marker for r in config.robots if r.marker is not None} | set(cam.obstacle_markers.values())
    count = get_dictionary(cam.dictionary).bytesList.shape[0]
    free = [mid for mid in range(count - 1, -1, -1) if mid not in used][:4]
    a, inset = config.arena, REFERENCE_INSET
    corners = [
        (a.x_min + inset, a.y_min + inset),
        (a.x_max - inset, a.y_min + inset),
        (a.x_max - inset, a.y_max - inset),
        (a.x_min + inset, a.y_max - inset),
    ]
    return {
        mid: MarkerSpec(mid, "reference", cam.marker_size, 0.0, name=f"reference {mid}", position=corner)
        for mid, corner in zip(free, corners, strict=False)
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m bridge.rehearsal",
        description="Emulate a lab configuration's robots (ptys) and ceiling camera (MJPEG) on the real clock.",
        epilog="Prints 'robot <id> <device>', 'camera <url>', 'calibration <path>', then 'ready'; serves until "
        "SIGINT/SIGTERM. With --stdin: commands 'unplug ID', 'plug ID', 'run', and the end of standard input ends it.",
    )
    parser.add_argument("--config", required=True, metavar="FILE.yaml", help="the lab configuration")
    parser.add_argument("--host", default="127.0.0.1", help="address of the camera stream (default 127.0.0.1)")
    parser.add_argument("--camera-port", type=int, default=0, metavar="PORT", help="camera stream port (0: any free)")
    parser.add_argument("--stdin", action="store_true", help="take commands on stdin; exit when it ends")
    parser.add_argument("-v", "--verbose", action="store_true", help="log connections to stderr")
    return parser


STALL_TICK = 0.02
"""s between two looks of the stall watch at the clock."""
STALL_REPORT = 0.1
"""s: a look this much later than due is said on stderr (the robots answered late meanwhile)."""


def watch_stalls(done: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
    """Until ``done``: say on stderr when this process was held up (a busy machine, or a thread
    holding the interpreter), since its robots and camera were late too; a link that a bridge then
    calls lagging is the rehearsal's delay, not the bridge's. ``clock``: s, monotonic."""
    due = clock() + STALL_TICK
    while not done.wait(max(0.0, due - clock())):
        late = clock() - due
        if late > STALL_REPORT:
            log.warning("held up %.0f ms (the machine is busy?): its robots and camera were late as much", late * 1000)
        due = clock() + STALL_TICK


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def _commands(world: RehearsalWorld, done: threading.Event) -> None:
    """Read commands from stdin until it ends, then end the rehearsal."""
    for text in sys.stdin:
        words = text.split()
        if len(words) == 2 and words[0] == "unplug":
            try:
                world.unplug(words[1])
            except KeyError:
                known = ", ".join(robot.robot_id for robot in world.config.robots)
                ours = words[1] in known.split(", ")
                state = "is unplugged already" if ours else f"is not a robot here (robots: {known})"
                sys.stderr.write(f"rehearsal: unplug {words[1]}: robot {words[1]} {state}\n")
                continue
            _say(f"unplugged {words[1]}")
        elif len(words) == 2 and words[0] == "plug":
            try:
                device = world.plug(words[1])
            except KeyError:
                known = ", ".join(robot.robot_id for robot in world.config.robots)
                state = "is plugged in" if words[1] in world.servers else f"is not a robot here (robots: {known})"
                sys.stderr.write(f"rehearsal: plug {words[1]}: robot {words[1]} {state}\n")
                continue
            _say(f"plugged {words[1]} {device}")
        elif words == ["run"]:
            since = world.start_run()
            if since is not None:
                sys.stderr.write(f"rehearsal: run: the run began {since:.1f} s ago; not counted again\n")
                continue
            _say("run")
        elif words:
            sys.stderr.write(f"rehearsal: unknown command {text.strip()!r}; expected 'unplug ID', 'plug ID' or 'run'\n")
    done.set()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr, format="rehearsal: %(message)s"
    )
    done = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, lambda *_: done.set())
    from sim.errors import SimError

    try:
        config = load_config(args.config, identify=True)  # robots may wear markers --identify finds
        with tempfile.TemporaryDirectory(prefix="khepera-rehearsal-") as folder:
            world = RehearsalWorld(config, Path(folder), host=args.host, port=args.camera_port)
            try:
                for robot_id in world.in_row:
                    sys.stderr.write(f"rehearsal: robot {robot_id} has no initial_pose: placed in a row\n")
                for line in world.lines():
                    _say(line)
                _say("ready")
                if args.stdin:
                    threading.Thread(target=_commands, args=(world, done), name="commands", daemon=True).start()
                watch_stalls(done)
            finally:
                world.close()
    except (ConfigError, SimError, OSError) as error:
        sys.stderr.write(f"rehearsal: {error}\n")
        return 2
    return 0


# ---------------------------------------------------------------------- the bridge's side


class RehearsalProcess:
    """A rehearsal of a configuration, run as a child process for ``formation-bridge --rehearse``.

    Starts ``python -m bridge.rehearsal --config PATH --stdin`` in a session of its own (a Ctrl-C
    at the terminal reaches the bridge only, which stops the robots before the rehearsal ends) and
    reads its lines. Its stderr is the bridge's. It also ends when the bridge dies (its stdin closes).

    Args:
        path: the configuration file.
        timeout: s to wait for ``ready``.

    Raises:
        RehearsalError: it exited, or said nothing usable, before ``ready``.
        RunInterrupted: a stop signal came while it started (it is stopped again).
    """

    def __init__(self, path: str | Path, *, timeout: float = READY_TIMEOUT) -> None:
        self.ports: dict[str, str] = {}
        """Robot id → its emulated robot's pty."""
        self.camera_url: str | None = None
        self.calibration: str | None = None
        package_root = str(Path(__file__).resolve().parent.parent)  # the child runs this very product
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        command = [sys.executable, "-m", "bridge.rehearsal", "--config", str(Path(path).resolve()), "--stdin"]
        noted = received()
        with shielded():  # a signal must not leave a started child unknown to us
            try:
                self.process = subprocess.Popen(
                    command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, start_new_session=True
                )
            except OSError as error:
                raise RehearsalError(f"cannot start the rehearsal ({' '.join(command)}): {error}") from error
        try:
            if noted is None:
                _raise_if_signalled()
            self._read_ready(timeout)
        except BaseException:
            self.stop()
            raise

    @property
    def pid(self) -> int:
        return self.process.pid

    def _read_ready(self, timeout: float) -> None:
        """Read the rehearsal's lines up to ``ready`` (raw reads: a buffered reader would hide lines from select)."""
        assert self.process.stdout is not None
        fd = self.process.stdout.fileno()
        deadline = time.monotonic() + timeout
        pending = b""
        with selectors.DefaultSelector() as selector:
            selector.register(fd, selectors.EVENT_READ)
            while True:
                if not selector.select(max(0.0, deadline - time.monotonic())):
                    raise RehearsalError(f"the rehearsal said nothing for {timeout:.0f} s (no 'ready' line)")
                chunk = os.read(fd, 4096)
                if not chunk:
                    status = self.process.wait()
                    raise RehearsalError(f"the rehearsal exited with status {status} before it was ready")
                *lines, pending = (pending + chunk).split(b"\n")
                for line in lines:
                    if self._take(line.decode("utf-8", "replace").split()):
                        return

    def _take(self, words: list[str]) -> bool:
        """Note one line of the rehearsal; True on ``ready``."""
        if words == ["ready"]:
            return True
        if len(words) == 3 and words[0] == "robot":
            self.ports[words[1]] = words[2]
        elif len(words) == 2 and words[0] == "camera":
            self.camera_url = words[1]
        elif len(words) == 2 and words[0] == "calibration":
            self.calibration = words[1]
        else:
            raise RehearsalError(f"the rehearsal printed {' '.join(words)!r}; expected robot, camera, calibration")
        return False

    def start_run(self) -> None:
        """Tell the rehearsal the run begins (its staged faults and moving obstacles count from now)."""
        if self.process.stdin is not None and self.process.poll() is None:
            with contextlib.suppress(OSError):
                self.process.stdin.write(b"run\n")
                self.process.stdin.flush()

    def configure(self, config: Config) -> Config:
        """``config`` with the camera's source and calibration set to the rehearsal's (the file is not touched)."""
        if config.camera is None or self.camera_url is None:
            return config
        camera = dataclasses.replace(config.camera, source=self.camera_url, calibration=self.calibration)
        return dataclasses.replace(config, camera=camera)

    def describe(self, config: Config) -> str:
        """The start line: this is a rehearsal, where each emulated robot is and on which pty."""
        poses, _ = placements(config)
        robots = ", ".join(
            f"robot {rid} at ({poses[rid][0]:.2f}, {poses[rid][1]:.2f}) m on {port}" for rid, port in self.ports.items()
        )
        camera = f"; camera {self.camera_url}" if self.camera_url else ""
        return f"rehearsal (pid {self.pid}, no real robot moves): {robots}{camera}"

    def stop(self) -> None:
        """End the rehearsal (its stdin closes, then SIGTERM, then SIGKILL) and wait for it; safe to call twice."""
        with shielded():
            if self.process.poll() is None:
                self.process.terminate()
                try:
                    self.process.wait(timeout=STOP_TIMEOUT)
                except subprocess.TimeoutExpired:
                    log.warning("the rehearsal (pid %d) did not exit within %.0f s: killed", self.pid, STOP_TIMEOUT)
                    self.process.kill()
                    self.process.wait()
            for pipe in (self.process.stdin, self.process.stdout):
                if pipe is not None:
                    try:
                        pipe.close()
                    except OSError:  # a broken pipe to a child that is gone
                        pass

    def __enter__(self) -> RehearsalProcess:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.stop()


def _raise_if_signalled() -> None:
    """Raise the :class:`RunInterrupted` that a stop signal noted while shielded would have raised (the first)."""
    signum = received()
    if signum is not None:
        raise RunInterrupted(f"interrupted ({signal.Signals(signum).name})", signum)


if __name__ == "__main__":
    raise SystemExit(main())
