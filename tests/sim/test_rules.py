"""sim.rules and the firmware under each rule set: strict refuses what servers read differently,
kh3server reads bytes the way K-Team's kh3server does (docs/protocol.md §5.1)."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

import sim
from khepera import VirtualClock
from khepera import protocol as p
from sim.rules import MAX_LINE, Kh3serverParser, StrictFramer, TtyFramer, parse_strict


def firmware(rules: str) -> sim.Khepera3Firmware:
    return sim.World(VirtualClock()).add_robot("1", rules=rules).firmware


def setpoints(fw: sim.Khepera3Firmware) -> list[float]:
    return [w.setpoint for w in fw.wheels]


# --------------------------------------------------------------------------- strict


@pytest.mark.parametrize(
    "line",
    [
        b"D,-5000,-5000",  # no width prefix: kh3server drops the first character (+5000)
        b"D,5000,5000",
        b"F,1000,1000",
        b"C,0,31",
        b"D,l14761.025,l14761.025",  # decimals: kh3server truncates
        b"D, 100, 100",  # spaces
        b"D,l100,l100,",  # trailing comma
        b"D,l1e-05,l1e-05",  # exponent
        b"D,l+100,l+100",
        b"D,,l100,l100",
        b"D,d100,d100",  # the manual's prefix of D is l
        b"D l100,l100",
        b"D,l123456789,l1",  # over 9 characters: past kh3server's 10-byte argument buffer
        b"A,l0",
        b"K,-1,0",
        b"B,1",
        b"E,5",
        b"X",  # kh3server's alone
        b"D,l100,l100\rE",
        b"D,l100,l100" + b" " * 80,
    ],
)
def test_strict_refuses_forms_whose_meaning_differs_between_servers(line):
    assert parse_strict(line) is None
    assert firmware("strict").handle(line) == b"$\r\n"


def test_strict_accepts_every_form_the_driver_sends():
    forms = [
        p.encode_braitenberg(0),
        p.encode_braitenberg(2),
        p.encode_version(),
        p.encode_configure(0, 31),
        p.encode_configure(4, 0xFFFF),
        p.encode_set_speed(-43000, 43000),
        p.encode_read_speed(),
        p.encode_move_profile(-9_999_999, 99_999_999),
        p.encode_ultrasound(3),
        p.encode_pid(1, -32768, 32767, 0),
        p.encode_set_position(0, 0),
        p.encode_speed_profile(48000, 10),
        p.encode_led(255, 1),
        p.encode_open_loop(-48000, 48000),
        p.encode_reset_motors(),
        p.encode_proximity(),
        p.encode_ambient(),
        p.encode_move_direct(1, -1),
        p.encode_read_position(),
        *(p.encode_battery(selector) for selector in range(6)),
        p.encode_reset_timestamp(),
    ]
    for form in forms:
        assert parse_strict(form.rstrip(b"\r\n")) is not None, form


# --------------------------------------------------------------------------- kh3server


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        (b"D,l-5000,l-5000", [-5000, -5000]),
        (b"D,-5000,-5000", [5000, 5000]),  # the sign is the dropped character
        (b"D,5000,5000", [0, 0]),
        (b"D,l14761.025,l14761.025", [14761, 14761]),  # atol truncates
        (b"D, 100, 100", [100, 100]),
        (b"D,l100,l100,", [100, 100]),
        (b"D,,l100,,l200", [100, 200]),  # strtok skips empty fields
        (b"D,l1e-05,l1e-05", [1, 1]),
        (b"D,l+7,l-7", [7, -7]),
        (b"Dxl100,l200", [100, 200]),  # the character after the letter is skipped, whatever it is
        (b"D,l000000001234,l5", [1, 5]),  # a long argument runs into the next 10-byte buffer and is cut there
        (b"D,l99999999999,l-99999999999", [48000, -48000]),  # atol saturates; the motor model at 48000
    ],
)
def test_kh3server_reads_arguments_like_its_c_source(line, expected):
    fw = firmware("kh3server")
    assert fw.handle(line) == b"d\r\n"
    assert setpoints(fw) == expected


def test_kh3server_reads_c_as_index_then_prefixed_value():
    fw = firmware("kh3server")
    assert fw.handle(b"C,0,31") == b"c\r\n"
    assert fw.config[0] == 1  # "31" lost its first character
    fw.handle(b"F,1000,1000")
    assert [w.target for w in fw.wheels] == [0, 0]


def test_kh3server_argument_buffers_outlive_the_line():
    """A line with too few arguments reads what the previous one left (C's uninitialised stack, derived)."""
    parser = Kh3serverParser()
    assert parser.parse(b"D,l100,l200").args[:2] == (100, 200)
    command = parser.parse(b"D,l300")
    assert command.argc == 1 and command.args[:2] == (300, 200)
    assert parser.parse(b"V").argc == 1  # a line of <= 2 characters leaves narg as it was


@pytest.mark.parametrize(
    ("line", "answer"),
    [
        (b"B,1", b"b,3,0\r\n"),  # arguments kh3server does not read are ignored
        (b"E,5", b"e,0,0\r\n"),
        (b"Q", b"$\r\n"),
        (b"d", b"$\r\n"),
        (b"V,9", b"$\r\n"),
        (b"V,1,2", b"$\r\n"),
        (b"A,3", b"$\r\n"),
        (b"\0B", b"$\r\n"),
    ],
)
def test_kh3server_answers(line, answer):
    assert firmware("kh3server").handle(line) == answer


def test_kh3server_x_is_its_67_byte_binary_frame():
    fw = firmware("kh3server")
    fw.handle(b"I,l1000,l-1000")
    frame = fw.handle(b"X")
    assert len(frame) == 67 and frame[:1] == b"x" and frame[-2:] == b"\n\r"
    fields = struct.unpack("<c11H11H4iI2s", frame)
    assert fields[25:27] == (1000, -1000)  # the positions, after x, 22 IR values and 2 speeds
    assert firmware("strict").handle(b"X") == b"$\r\n"


@pytest.mark.parametrize("rules", ["strict", "kh3server"])
def test_remaining_capacity_is_zero_padded_like_kh3servers_format(rules):
    fw = firmware(rules)
    fw.used_mah = 1400 - 7.5
    assert fw.handle(b"V,3") == b"v,007\r\n"
    assert p.parse_battery(b"v,007", 3).value == 7.0


# --------------------------------------------------------------------------- Braitenberg


@pytest.mark.parametrize("rules", ["strict", "kh3server"])
def test_only_a2_leaves_the_braitenberg_mode(rules):
    fw = firmware(rules)
    fw.handle(b"A,0")
    fw.handle(b"D,l0,l0")
    fw.world.clock.advance(0.1)
    fw.world.sync()
    assert fw.braitenberg and setpoints(fw) != [0, 0]  # still driving itself
    assert fw.handle(b"A,2") == b"a\r\n"
    assert not fw.braitenberg and setpoints(fw) == [0, 0]


def test_strict_refuses_motion_and_a_second_a0_inside_the_mode():
    fw = firmware("strict")
    fw.handle(b"A,0")
    for line in (b"D,l0,l0", b"L,l0,l0", b"F,l0,l0", b"P,l0,l0", b"M", b"A,0"):
        assert fw.handle(line) == b"$\r\n", line
    assert fw.handle(b"E").startswith(b"e,")  # reads still work


def test_kh3server_overwrites_a_d_inside_the_mode_at_its_next_update_and_nests_a0():
    fw = firmware("kh3server")
    fw.handle(b"A,0")
    fw.world.clock.advance(0.05)
    fw.world.sync()
    assert fw.handle(b"D,l-30000,l-30000") == b"d\r\n"
    fw.world.clock.advance(0.025)
    fw.world.sync()
    assert setpoints(fw)[0] > 0  # the mode's next 20 ms update replaced the -30000
    fw.handle(b"A,0")
    fw.handle(b"A,2")
    assert fw.braitenberg  # one A,2 per A,0
    fw.handle(b"A,2")
    assert not fw.braitenberg


@pytest.mark.parametrize("rules", ["strict", "kh3server"])
def test_a2_outside_the_mode_does_not_stop_the_motors(rules):
    fw = firmware(rules)
    fw.handle(b"D,l1000,l1000")
    assert fw.handle(b"A,2") == b"a\r\n"
    assert setpoints(fw) == [1000, 1000]


# --------------------------------------------------------------------------- framing


def lines(framer, data: bytes) -> list[bytes]:
    found, i = [], 0
    while i < len(data):
        i, line = framer.push(data, i)
        if line is not None:
            found.append(line)
    return found


@pytest.mark.parametrize("framer", [StrictFramer, TtyFramer])
def test_line_ends_with_and_without_cr_translation(framer):
    assert lines(framer(icrnl=True), b"B\rE\nR\r\n") == [b"B", b"E", b"R"]
    assert lines(framer(icrnl=False), b"B\n") == [b"B"]
    assert lines(framer(icrnl=False), b"B\r\n") == [b"B"]
    assert lines(framer(icrnl=False), b"B\rE\r") == []  # a bare \r never ends a line on a raw port


def test_kh3server_without_icrnl_executes_up_to_the_first_cr_of_a_tty_line():
    assert lines(TtyFramer(icrnl=False), b"B\rE\n") == [b"B"]  # the rest is flushed by B's answer
    assert lines(TtyFramer(icrnl=False), b"\r\rB\n") == [b"B"]  # empty readLine results are skipped
    assert lines(StrictFramer(icrnl=False), b"B\rE\n") == [b"B\rE"]  # which strict then refuses


def test_over_long_lines_are_cut_at_the_firmwares_buffer():
    long = b"D,l100,l100" + b" " * 200
    strict = StrictFramer()
    assert [len(line) for line in lines(strict, long + b"\n")] == [MAX_LINE + 1]  # refused by parse_strict
    tty = TtyFramer()
    (line,) = lines(tty, long + b"\n")
    assert line == long[:MAX_LINE]  # kh3server executes the first 82 characters
    assert firmware("kh3server").handle(line) == b"d\r\n"


@given(st.binary(max_size=400), st.booleans())
def test_framers_hold_at_most_a_line_buffer_whatever_the_bytes(data, icrnl):
    for framer in (StrictFramer(icrnl=icrnl), TtyFramer(icrnl=icrnl)):
        for line in lines(framer, data):
            assert 0 < len(line) <= MAX_LINE + 1
        assert framer.buffered <= MAX_LINE + 1


@given(st.binary(min_size=1, max_size=MAX_LINE))
def test_kh3server_answers_every_line_without_an_exception(line):
    answer = firmware("kh3server").handle(line.replace(b"\r", b"").replace(b"\n", b"") or b"Q")
    assert answer.endswith((b"\r\n", b"\n\r"))
