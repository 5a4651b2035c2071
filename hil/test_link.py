"""Link conformance: the driver against a robot, over every exposure or a real port.

The tests that take ``link_port`` run against the robot under test; the others
test ``check_link`` itself on the emulator and are deselected with ``--khepera-port``.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil import check_link as check_link_module
from hil.check_link import CHECKS, FAIL, OK, SKIP, Check, CheckResult, LinkReport, check_link, format_report, main
from khepera import CommandRejected, Khepera3, LinkTimeout, protocol
from tests.helpers import start_khepera_sim, stop_process

NUMBER = r"-?\d+(?:\.\d+)?"
DETAILS = {
    "version": r"firmware \d+\.\d+ \(firmware (?:< 3\.0|>= 3\.0)\)",
    "set and read speed": rf"D acknowledged; E answered left={NUMBER} right={NUMBER}",
    "encoders": rf"I/R round trip ok \({NUMBER}, {NUMBER}\), reset to \({NUMBER}, {NUMBER}\)",
    "infrared": r"N front_left=\d+ front_right=\d+; O back=\d+",
    "ultrasound": r"G,3: [0-5] echo\(es\), noise \d+",
    "battery": r"\d+\.\d\d V, [+-]\d+\.\d{3} A, \d+ %",
    "unknown command": r"Q answered '\$'",
    "round trip": rf"D,l0,l0 round trip mean {NUMBER} ms, max {NUMBER} ms \(115200 baud limit {NUMBER} ms\)",
    "drive and stop": rf"drove {NUMBER} cm forward and back; E while moving .+, after stop .+",
}
"""What each check's detail must say when it passes."""
ROOT = Path(__file__).parent.parent


def test_every_check_has_an_expected_detail():
    assert set(DETAILS) == {c.name for c in CHECKS}


@pytest.mark.parametrize("check", CHECKS, ids=[c.name for c in CHECKS])
def test_check(check, link_port, allow_motion):
    if check.moves and not allow_motion:
        pytest.skip("moves the robot: pass --allow-motion")
    with Khepera3(link_port) as robot:
        detail = check.run(robot)
    assert re.fullmatch(DETAILS[check.name], detail), detail


def test_check_link_reports_every_check(link_port, allow_motion, capsys):
    report = check_link(link_port, allow_motion=allow_motion)
    text = capsys.readouterr().out
    assert [r.name for r in report.checks] == [c.name for c in CHECKS]
    assert report.ok and report.first_failure is None, text
    assert [r.status for r in report.checks] == [SKIP if c.moves and not allow_motion else OK for c in CHECKS]
    assert report.opening.status == OK and report.final_stop.status == OK
    for check in report.checks:
        assert f"] {check.name}: {check.detail}\n" in text
    assert " 0 failing," in text and "what to check" not in text


def test_malformed_command_is_rejected(link_port):
    with Khepera3(link_port) as robot:
        assert robot.raw_command("D,lfast,l1").strip() == b"$"
        with pytest.raises(CommandRejected):
            protocol.parse_ack(robot.raw_command("Q"), "Q")


def test_leaving_the_driver_stops_the_motors(link_port, allow_motion):
    if not allow_motion:
        pytest.skip("moves the robot: pass --allow-motion")
    with Khepera3(link_port) as robot:
        robot.set_velocity(0.02, 0.0)
    with Khepera3(link_port) as robot:
        time.sleep(0.2)
        speed = robot.read_speed()
    assert abs(speed.left) < 500 and abs(speed.right) < 500


# --------------------------------------------------------------------------- check_link itself, on the emulator

HINTS = ("power", "the port: is ", "the baud rate", "Bluetooth", "another program holding the port")


def assert_hints(text):
    advice = text.split("what to check:\n", 1)[1]
    for hint in HINTS:
        assert hint in advice, hint


def test_check_link_on_a_robot_that_does_not_answer_prints_the_table_and_what_to_check(capsys):
    process, robots = start_khepera_sim("--pty", "--mute")
    try:
        started = time.monotonic()
        code = main([robots[0][1], "--timeout", "0.2"])
        elapsed = time.monotonic() - started
    finally:
        stop_process(process)
    text = capsys.readouterr().out
    assert code == 1
    assert elapsed < 1.5  # the first timeout skips the rest: one timeout for B, one for the final stop
    assert re.search(r"\[FAIL\] version: LinkTimeout: .*no answer to b'B\\n'", text), text
    for check in CHECKS[1:]:
        assert f"[SKIP] {check.name}: not run: the link failed at 'version'\n" in text
    assert re.search(r"\[FAIL\] final stop: LinkTimeout: .*no answer to b'D,l0,l0\\n'", text), text
    assert "summary: 1 ok, 2 failing, 8 skipped" in text
    assert re.search(r"^first failure: version: LinkTimeout", text, re.M), text
    assert_hints(text)
    assert text.split("what to check:\n  - ", 1)[1].startswith("power")


def test_check_link_on_a_path_that_does_not_exist(capsys, tmp_path):
    missing = str(tmp_path / "ttyUSB9")
    assert main([missing]) == 1
    text = capsys.readouterr().out
    assert f"[FAIL] open port: LinkClosed: {missing}: cannot open port" in text
    assert all(f"[SKIP] {c.name}: not run: the port could not be opened\n" in text for c in CHECKS)
    assert "[SKIP] final stop: not sent: the port could not be opened" in text
    assert "first failure: open port: LinkClosed" in text
    assert_hints(text)
    assert text.split("what to check:\n  - ", 1)[1].startswith(f"the port: is {missing} the robot's device?")


def test_garbled_answers_point_at_the_baud_rate_first():
    checks = [CheckResult(c.name, SKIP, "not run") for c in CHECKS]
    checks[0] = CheckResult("version", FAIL, "ProtocolError: no valid answer to b'B\\r'; received b'\\xf3\\x1c'")
    report = LinkReport(
        "/dev/ttyUSB0", 9600, CheckResult("open port", OK, "open"), checks, CheckResult("final stop", FAIL, "x")
    )
    text = format_report(report)
    assert "first failure: version: ProtocolError" in text
    assert text.split("what to check:\n  - ", 1)[1].startswith("the baud rate: the robot talks at 115200")
    assert "this run used 9600" in text


def test_a_timeout_after_the_robot_answered_does_not_skip_the_other_checks(monkeypatch, capsys):
    # one command that times out on a robot that answers the others (say, a firmware without R)
    def silent(robot):
        raise LinkTimeout("no answer to b'R\\n' within 1 s")

    checks = (CHECKS[0], Check("encoders", False, silent), *CHECKS[3:5])
    monkeypatch.setattr(check_link_module, "CHECKS", checks)
    import sim  # noqa: F401  (registers kh3sim://)

    report = check_link("kh3sim://hil-silent-r")
    assert [r.status for r in report.checks] == [OK, FAIL, OK, OK]
    assert report.first_failure is report.checks[1] and report.final_stop.status == OK
    assert "first failure: encoders: LinkTimeout: no answer to b'R\\n'" in capsys.readouterr().out


def test_a_real_port_run_collects_only_the_port_tests():
    command = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", "hil"]
    result = subprocess.run(
        [*command, "--khepera-port", "/dev/ttyKH3-none"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    ids = [line for line in result.stdout.splitlines() if "::" in line]
    assert ids and all(line.startswith("hil/test_link.py::") and "[real" in line for line in ids), ids
    assert len(ids) == len(CHECKS) + 3
    assert "run only on the emulator" in result.stdout and "deselected" in result.stdout


def test_a_real_port_run_is_one_process_whatever_the_workers_asked():
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "hil/test_link.py", "-n", "2"]
    command += ["--khepera-port", "/dev/ttyKH3-none", "-k", "reports_every_check"]  # no robot there: it fails, alone
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert "/dev/ttyKH3-none" in result.stdout, result.stdout + result.stderr
    assert "workers" not in result.stdout and "[gw" not in result.stdout, result.stdout
