"""Link failure, backoff and rejoin: a robot whose link fails leaves the formation alone.

A failed link (timeouts, garbage, disconnect, or commands lagging more than
``safety.max_link_lag``) is that robot's failure only: it is sent a last stop,
its port is released, its node is freed for the others, and its link is reopened
with exponential backoff. A reopened link must answer ``B`` (the firmware
profile the agent needs) and a stop promptly before the robot rejoins, with the
lowest priority, like the paper's fourth robot. Where a camera sees the robots, it must first show
that it reaches the same robot (:class:`RejoinCheck`): a reopened port name may be another robot's.

The last stop, the release and every reconnect attempt are jobs on the robot's own link
(:meth:`bridge.platform.Platform.submit`): on real hardware they run on its worker, so a dead robot's
timeouts never hold up the control loop; an attempt's outcome is taken at the first step after it
ended. On a synchronous platform they end before the call returns, as they always did.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from khepera import Khepera3, KheperaError, LinkTimeout
from khepera.units import wrap_angle

from .pairing import MIN_TURN, SETTLE_TIME, TURN_RATE, TURN_TIME
from .platform import Platform, Pose
from .runlog import MAY_BE_MOVING, REJOIN_UNFINISHED, STOP_UNDER_WAY, WAITING
from .workers import Pending

log = logging.getLogger(__name__)

RECONNECT_BACKOFF = (0.5, 1.0, 2.0, 4.0, 5.0)
"""Seconds between attempts to reopen a failed link (the last one repeats)."""
TURNING = "turning on the spot, to see that its reopened link reaches the same robot"
"""What :class:`RejoinCheck` does, said when a link comes back."""
REJOIN_CHECK = f"{WAITING} to rejoin: {TURNING}"
"""The ``safety`` reason of a robot's rows while :class:`RejoinCheck` turns it."""
UNCONFIRMED = f"until then the robot lost {MAY_BE_MOVING}: its last stop never went out"
"""Added to :data:`REJOIN_CHECK` while a robot whose last stop could not be sent is checked."""
TURN_DRIFT = 0.03
"""m the marker may move while :class:`RejoinCheck` turns its robot on the spot; a robot driving on at
its last speed (its link's last stop lost) moves farther, and it may be turning at the same time."""
RETURN_TOLERANCE = 0.15
"""rad: how far from its first heading the marker may end, turned there and back (the motors' ramps
are alike both ways; a robot spinning on at its last speed ends farther, or turned too little)."""
CHECK_PATIENCE = 5.0
"""s a :class:`RejoinCheck` may take, trying again after each period the safety held its turn."""
INCONCLUSIVE = "the check that it reaches the same robot could not be made"
"""How :meth:`RejoinCheck.verdict` begins when the camera could not watch the turn."""


class OtherRobot(KheperaError):
    """A reopened link answers, but its encoders say it reaches another robot (wheel odometry:
    :meth:`bridge.platform.Platform.same_robot`); that robot was sent a stop and let go."""


@dataclass
class RejoinCheck:
    """Whether a reopened link reaches the robot it reached before, by the camera's word.

    A port name freed by a pulled adapter is taken by the next device to come (a USB-serial adapter
    of another robot plugged in, a Bluetooth binding, a pty): the reopened link then answers ``B``
    and a stop like any robot, and the run would drive that robot as this one (a re-check of the lab
    path drove another process's emulated robot so). So before the robot rejoins it is turned on the
    spot there and back: :data:`~bridge.pairing.TURN_RATE` for :data:`~bridge.pairing.TURN_TIME`, as
    long the other way, then :data:`~bridge.pairing.SETTLE_TIME` still. Its marker must turn the
    first way by more than :data:`~bridge.pairing.MIN_TURN`, end within :data:`RETURN_TOLERANCE` of
    where it began, and move less than :data:`TURN_DRIFT`: a lost robot spinning on at its last
    speed (its stop never sent) turns one way only, and passed a one-way turn (a review).

    A period in which the turn was not commanded as asked (the safety held it: the marker unseen or
    its pose too old) starts the check again; after :data:`CHECK_PATIENCE` s of that it is
    inconclusive (:meth:`verdict`), and the link is failed and tried again.

    Attributes:
        robot_id: the robot whose link came back.
        port: its port, as configured.
        since: s, the run's time at which the current try of the check began.
        attempts: the reconnect attempts it took.
    """

    robot_id: str
    port: str | None
    since: float
    attempts: int
    began: float = math.nan
    """s, the run's time at which the first try began."""
    first: Pose | None = None
    """The marker's first pose seen in this try."""
    heading: float = 0.0
    """rad, its heading now from the first one's, unwrapped (counter-clockwise positive)."""
    peak: float = 0.0
    """rad, the most :attr:`heading` reached."""
    drift: float = 0.0
    """m, the farthest the marker got from the first one's place."""
    _last: float = 0.0

    def __post_init__(self) -> None:
        if math.isnan(self.began):
            self.began = self.since

    def omega(self, t: float) -> float:
        """rad/s to command at ``t`` (s, the run's time): there, back, then nothing."""
        elapsed = t - self.since + 1e-9  # on the periods' grid
        if elapsed < TURN_TIME:
            return TURN_RATE
        return -TURN_RATE if elapsed < 2 * TURN_TIME else 0.0

    def see(self, t: float, pose: Pose | None, as_asked: bool) -> None:
        """Take in the robot's pose at ``t`` (s; None: its marker is not seen) and whether this period's
        command went out as asked (False: the safety held it); a period that was not starts a new try."""
        if pose is None or not as_asked:
            self.since = t
            self._start(None)
            return
        if self.first is None:
            self._start(pose)
            return
        self.heading += wrap_angle(pose.theta - self._last)
        self._last = pose.theta
        self.peak = max(self.peak, self.heading)
        self.drift = max(self.drift, math.hypot(pose.x - self.first.x, pose.y - self.first.y))

    def _start(self, first: Pose | None) -> None:
        """A try from the marker's pose ``first`` (None: not seen yet)."""
        self.first, self.heading, self.peak, self.drift = first, 0.0, 0.0, 0.0
        if first is not None:
            self._last = first.theta

    def verdict(self, t: float) -> str | None:
        """At ``t`` (s): None while the check goes on, '' for the same robot, :data:`INCONCLUSIVE`
        (with why) when the camera could not watch it, else what is wrong."""
        if self.first is None or t - self.since < 2 * TURN_TIME + SETTLE_TIME - 1e-9:
            return None if t - self.began < CHECK_PATIENCE else f"{INCONCLUSIVE}: {self._unwatched()}"
        told = f"when port {self.port} was told to turn it on the spot and back"
        if self.peak <= MIN_TURN:
            return (
                f"its marker did not turn ({self.peak:.2f} rad) {told}: the reopened port reaches another robot "
                "(an adapter plugged in in its place, a Bluetooth binding taken by another robot) or its motors are off"
            )
        if abs(self.heading) > RETURN_TOLERANCE or self.drift > TURN_DRIFT:
            return (
                f"its marker turned {self.peak:.2f} rad, but ended {self.heading:+.2f} rad and "
                f"{self.drift * 100:.0f} cm from where it began {told}: it is driving or spinning on at its last "
                "speed, and the reopened port reaches another robot"
            )
        return ""

    def _unwatched(self) -> str:
        return (
            f"its marker was not seen steadily for {CHECK_PATIENCE:.0f} s while port {self.port} was to turn it "
            "on the spot (hidden, or its pose too old)"
        )


@dataclass
class _Retry:
    """When to try a failed link again, how often it was tried, and the attempt under way."""

    due: float
    attempts: int = 0
    attempt: Pending[None] | None = None
    last_error: str = ""
    """Why the last attempt failed ('' before the first)."""


class LinkSupervisor:
    """Which robots' links are down, and when to try each again.

    Args:
        platform: owns the links.
        max_lag: s, a reopened link answering slower than this is still failed.
        event: called with (t, robot id, what happened) for the run's event list.
    """

    def __init__(self, platform: Platform, max_lag: float, event: Callable[[float, str, str], None]) -> None:
        self.platform = platform
        self.max_lag = max_lag
        self.event = event
        self.same_robot: Callable[[str, Khepera3, float], str] = platform.same_robot
        """What can tell whether a reopened link reaches the robot (robot id, its driver, until when (s,
        its clock) it may have driven: its last stop acknowledged, or now → '' or why not): the
        platform's pose source, or an agent's own odometry."""
        self.failed: dict[str, str] = {}
        """Robot id → why its link failed, while it is down (ending ``not stopped, may still be moving``
        once its last stop is known not to have been sent)."""
        self._retry: dict[str, _Retry] = {}
        self.unstopped: set[str] = set()
        """Robots whose last stop could not be sent since their link last failed (they may be moving),
        until a rejoin shows that a stop reached them."""
        self._stops: dict[str, tuple[str, str | None]] = {}
        self._stopped_at: dict[str, float | None] = {}
        """Robot id → its driver's clock (s) when its last stop was acknowledged (None: it could not be
        sent), written and read on its link's worker (:meth:`_release`, then :meth:`_reopen`)."""
        """Robot id → (why its link failed, why its last stop could not be sent or None: sent), from its
        link's worker, until taken in by :meth:`_take_stops`."""

    def fail(self, robot_id: str, t: float, error: Exception) -> None:
        """The robot's link failed at ``t`` (s): a last stop, release the port, retry from ``t`` + backoff."""
        if robot_id in self.failed:
            return
        self.failed[robot_id] = f"{error}: {STOP_UNDER_WAY}"
        self.event(t, robot_id, f"link failed, leaving the formation: {error}")
        self.platform.submit(robot_id, functools.partial(self._release, robot_id, str(error)))
        self._retry[robot_id] = _Retry(t + RECONNECT_BACKOFF[0])
        self._take_stops(t)  # a synchronous platform has sent it already

    def _release(self, robot_id: str, failure: str) -> None:
        """A last stop (best effort) and the port released, on the robot's link; its outcome kept."""
        try:
            driver = self.platform.driver(robot_id)
            driver.stop()
        except KheperaError as stop_error:
            log.error("robot %s: could not send stop: %s", robot_id, stop_error)
            self._stops[robot_id] = (failure, str(stop_error))
            self._stopped_at[robot_id] = None
        else:
            self._stops[robot_id] = (failure, None)
            self._stopped_at[robot_id] = driver.clock.now()
        self.platform.drop(robot_id)

    def _take_stops(self, t: float) -> None:
        """The outcome of the last stops sent since, at ``t`` (s): a robot stopped is safety-stopped in its
        rows; one whose stop could not be sent may still be moving, and an event says so: the firmware
        has no watchdog, so a pulled cable leaves it at its last speed (a newcomer's robot drove out
        of the arena while the log said it was safety-stopped)."""
        for robot_id in list(self._stops):
            failure, stop_error = self._stops.pop(robot_id)
            if robot_id not in self.failed:
                continue
            if stop_error is None:
                self.failed[robot_id] = failure
                continue
            self.failed[robot_id] = f"{failure}: not stopped, {MAY_BE_MOVING}"
            self.unstopped.add(robot_id)
            self.event(
                t,
                robot_id,
                f"its last stop could not be sent ({stop_error}): it {MAY_BE_MOVING} at its last speed; stop it "
                "by hand (its power switch)",
            )

    def waiting(self, robot_id: str) -> str:
        """The ``safety`` reason of the rows of ``robot_id`` while :class:`RejoinCheck` turns it."""
        return f"{REJOIN_CHECK}; {UNCONFIRMED}" if robot_id in self.unstopped else REJOIN_CHECK

    def unfinished(self, robot_id: str) -> str:
        """Why ``robot_id`` is out of the formation when the run ends during its :class:`RejoinCheck`:
        the stop at the end went to whatever its link reaches (its own may never have gone out)."""
        return f"{REJOIN_UNFINISHED}: not stopped, {MAY_BE_MOVING}" if robot_id in self.unstopped else REJOIN_UNFINISHED

    def conclude(self, check: RejoinCheck, t: float) -> bool | None:
        """A check's outcome at ``t`` (s), acted on: None while it goes on; True for the same robot (a
        stop of its reconnect reached it); False when the link failed again meanwhile (retried as any),
        the camera could not watch the turn (failed now, tried again), or it reaches another robot
        (:meth:`refuse`)."""
        robot_id = check.robot_id
        if robot_id in self.failed:
            return False
        verdict = check.verdict(t)
        if verdict is None:
            return None
        if verdict.startswith(INCONCLUSIVE):  # not seen: not known to be another robot
            self.fail(robot_id, t, KheperaError(verdict))
        elif verdict:
            self.refuse(robot_id, t, verdict)
        else:
            self.unstopped.discard(robot_id)
            return True
        return False

    def refuse(self, robot_id: str, t: float, why: str, *, released: bool = False) -> None:
        """The reopened link of ``robot_id`` reaches another robot (:class:`RejoinCheck`), at ``t`` (s):
        a stop, the port released, and no more attempts (they would reach that robot again). The stop
        went to that robot: one of ``robot_id`` that could not be sent before is not sent yet."""
        what = f"not rejoining: {why}; that robot stopped and let go, not tried again: check the port, then restart"
        if robot_id in self.unstopped:
            why = f"{why}: not stopped, {MAY_BE_MOVING}"
            what += f"; robot {robot_id} itself {MAY_BE_MOVING} at its last speed: stop it by hand (its power switch)"
        self.event(t, robot_id, what)
        self._retry.pop(robot_id, None)
        if released:  # stopped and let go on its link already (:class:`OtherRobot`)
            self.failed[robot_id] = why
            return
        self.failed[robot_id] = f"{why}: {STOP_UNDER_WAY}"
        self.platform.submit(robot_id, functools.partial(self._release, robot_id, why))
        self._take_stops(t)

    def retry_due(self, t: float) -> list[tuple[str, int]]:
        """Start every reconnect attempt due at ``t``, take those that ended; the (robot id, attempts) back.
        The failed links' last stops are taken in first (:meth:`_take_stops`)."""
        self._take_stops(t)
        back = []
        for robot_id, retry in list(self._retry.items()):
            if retry.attempt is None:
                if t < retry.due:
                    continue
                retry.attempt = self.platform.submit(robot_id, functools.partial(self._reopen, robot_id))
            if not retry.attempt.done():
                continue
            attempt, retry.attempt = retry.attempt, None
            retry.attempts += 1
            try:
                attempt.result()
            except OtherRobot as error:
                self.refuse(robot_id, t, str(error), released=True)
                continue
            except KheperaError as error:
                backoff = RECONNECT_BACKOFF[min(retry.attempts, len(RECONNECT_BACKOFF) - 1)]
                retry.due = t + backoff
                # said when the reason changes (a port held by another program, gone, not answering), else -v
                changed, retry.last_error = str(error) != retry.last_error, str(error)
                log.log(
                    logging.WARNING if changed else logging.INFO,
                    "robot %s: reconnect attempt %d failed (%s); next in %.1f s",
                    robot_id,
                    retry.attempts,
                    error,
                    backoff,
                )
                continue
            del self._retry[robot_id], self.failed[robot_id]
            back.append((robot_id, retry.attempts))
        return back

    def _reopen(self, robot_id: str) -> None:
        """One reconnect attempt, on the robot's link: open, ``B``, a stop, all within ``max_lag``; then
        what the pose source can tell of the robot it reaches (:attr:`same_robot`)."""
        driver = self.platform.reopen(robot_id)
        try:  # prompt answers to B (the firmware profile the agent needs) and a stop: the link is back
            started = driver.clock.now()
            driver.profile  # noqa: B018
            driver.stop()
            lag = driver.clock.now() - started
            if lag > self.max_lag:
                raise LinkTimeout(f"robot {robot_id}: link answers but lags {lag * 1000:.0f} ms")
            stopped = self._stopped_at.get(robot_id, started)  # refused ones are released again: no entry
            problem = self.same_robot(robot_id, driver, started if stopped is None else stopped)
            if problem:
                raise OtherRobot(problem)
        except KheperaError:
            self.platform.drop(robot_id)
            raise
