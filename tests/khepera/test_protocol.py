"""khepera.protocol: encoding, parsing, ranges, and fuzzing of the parsers."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from khepera import protocol as p
from khepera.errors import CommandRejected, ProtocolError

REGULATED = st.integers(-p.SPEED_LIMIT_REGULATED, p.SPEED_LIMIT_REGULATED)


def test_commands_as_the_manual_writes_them():
    assert p.encode_set_speed(20000, -20000) == b"D,l20000,l-20000\n"
    assert p.encode_configure(0, 3) == b"C,0,d3\n"
    assert p.encode_pid(1, 200, 5, 10) == b"H,d1,d200,d5,d10\n"
    assert p.encode_braitenberg(0) == b"A,0\n"
    assert p.encode_ultrasound(3) == b"G,3\n"
    assert p.encode_move_profile(1000, 1000) == b"F,l1000,l1000\n"
    assert p.encode_set_position(1000, 1000) == b"I,l1000,l1000\n"
    assert p.encode_move_direct(1000, -5) == b"P,l1000,l-5\n"
    assert p.encode_open_loop(48000, 0) == b"L,l48000,l0\n"
    assert p.encode_led(1, 0) == b"K,1,0\n"
    assert p.encode_speed_profile(15000, 10) == b"J,l15000,l10\n"
    for encode, letter in [
        (p.encode_version, "B"),
        (p.encode_read_speed, "E"),
        (p.encode_reset_motors, "M"),
        (p.encode_proximity, "N"),
        (p.encode_ambient, "O"),
        (p.encode_read_position, "R"),
        (p.encode_reset_timestamp, "Z"),
    ]:
        assert encode() == letter.encode() + b"\n"
    assert p.encode_battery(5) == b"V,5\n"


@pytest.mark.parametrize(
    ("encode", "args", "fragment"),
    [
        (p.encode_set_speed, (43001, 0), "left speed=43001 is outside the firmware's range [-43000, 43000]"),
        (p.encode_set_speed, (0, -50000), "right speed=-50000"),
        (p.encode_open_loop, (48001, 0), "[-48000, 48000]"),
        (p.encode_ultrasound, (6,), "ultrasound sensor=6"),
        (p.encode_battery, (9,), "battery selector=9"),
        (p.encode_configure, (7, 0), "index=7"),
        (p.encode_braitenberg, (3,), "mode=3"),
    ],
)
def test_out_of_range_arguments_name_value_and_range(encode, args, fragment):
    with pytest.raises(ValueError, match="outside") as info:
        encode(*args)
    assert fragment in str(info.value)


def test_non_integer_speed_is_a_type_error():
    with pytest.raises(TypeError, match="must be an int"):
        p.encode_set_speed(1.5, 0)  # type: ignore[arg-type]


@pytest.mark.parametrize("end", [b"\r\n", b"\r", b"\n", b""])
def test_answers_accept_every_line_end(end):
    assert p.parse_wheel_pair(b"e,20000,-3" + end, "E") == p.WheelPair(20000, -3)


def test_wrong_letter_count_or_field_raise_protocol_error_with_bytes():
    with pytest.raises(ProtocolError, match="expected an answer starting with 'e'") as info:
        p.parse_wheel_pair(b"d\r\n", "E")
    assert info.value.received == b"d\r\n"
    with pytest.raises(ProtocolError, match="should have 2 values, has 3"):
        p.parse_wheel_pair(b"e,1,2,3", "E")
    with pytest.raises(ProtocolError, match="non-numeric field 'x2'"):
        p.parse_wheel_pair(b"e,1,x2", "E")
    with pytest.raises(ProtocolError, match="not ASCII"):
        p.parse_ack(b"d\xff", "D")


def test_dollar_is_command_rejected():
    with pytest.raises(CommandRejected, match="rejected command 'D'"):
        p.parse_ack(b"$\r\n", "D")


def test_ultrasound_answer_from_the_manual():
    answer = b"g,1,27,2900,100000,0,0,0,0,0,0,0,0,0,0,0,0,1800\r\n"
    reading = p.parse_ultrasound(answer, 3)
    assert reading.echoes == (p.Echo(27, 2900, 100000),)
    assert reading.noise == 1800


def test_infrared_by_name_in_manual_order():
    values = [*list(range(11)), 12345]
    reading = p.parse_infrared(("n," + ",".join(map(str, values))).encode(), "N")
    assert reading.back_left == 0 and reading.ground_left == 10 and reading.timestamp == 12345
    assert p.InfraRed._fields[:11] == p.IR_SENSOR_NAMES


def test_battery_fixed_point_and_sign_magnitude():
    assert p.parse_battery(b"v,7,8123", 0).value == pytest.approx(7.8123)
    assert p.parse_battery(b"v,-0,1500", 1).value == pytest.approx(-0.15)
    assert p.parse_battery(b"v,87", 5).value == 87.0
    with pytest.raises(ProtocolError, match=r"field 2 .* is 10000, outside the firmware's range \[0, 9999\]"):
        p.parse_battery(b"v,7,10000", 0)
    assert p.parse_battery(b"v,050", 3).value == 50.0  # kh3server prints V,3 zero-padded (%3.3u)


@pytest.mark.parametrize(
    ("parse", "line", "fragment"),
    [
        (lambda b: p.parse_wheel_pair(b, "E"), b"e,99999999999999999999,0", "answer to 'E' has 20 digits"),
        (lambda b: p.parse_wheel_pair(b, "R"), b"r,0,2147483648", "is 2147483648, outside the firmware's range"),
        (p.parse_version, b"b,65536,0", "field 1 of the answer to 'B' is 65536"),
        (lambda b: p.parse_infrared(b, "N"), b"n," + b"0," * 10 + b"65536,0", "field 11 of the answer to 'N' is 65536"),
        (lambda b: p.parse_infrared(b, "O"), b"o," + b"0," * 11 + b"4294967296", "field 12 of the answer to 'O'"),
        (lambda b: p.parse_ultrasound(b, 1), b"g,6" + b",0" * 16, "field 1 of the answer to 'G' is 6"),
        (lambda b: p.parse_ultrasound(b, 1), b"g,1,70000" + b",0" * 15, "field 2 of the answer to 'G' is 70000"),
        (lambda b: p.parse_battery(b, 0), b"v,-32768,0", "field 1 of the answer to 'V' is -32768"),
        (lambda b: p.parse_battery(b, 3), b"v,65536", "field 1 of the answer to 'V' is 65536"),
    ],
)
def test_values_outside_the_firmware_range_are_protocol_errors(parse, line, fragment):
    with pytest.raises(ProtocolError, match=r"outside the firmware's range|digits") as info:
        parse(line)
    assert fragment in str(info.value) and info.value.received == line


def test_values_at_the_ends_of_the_firmware_range_are_accepted():
    assert p.parse_wheel_pair(b"e,-2147483648,2147483647", "E") == (-(2**31), 2**31 - 1)
    assert p.parse_version(b"b,65535,0") == (65535, 0)
    assert p.parse_infrared(b"n," + b"65535," * 11 + b"4294967295", "N").timestamp == 2**32 - 1
    assert p.parse_battery(b"v,-32767,9999", 1).value == pytest.approx(-32767.9999)


@given(REGULATED, REGULATED)
def test_set_speed_round_trips_through_the_emulated_grammar(left, right):
    command = p.encode_set_speed(left, right).removesuffix(p.LINE_END).decode()
    letter, *fields = command.split(",")
    assert letter == "D"
    assert [int(f[1:]) for f in fields] == [left, right]


@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1))
def test_wheel_pair_answers_round_trip(left, right):
    assert p.parse_wheel_pair(f"r,{left},{right}\r\n".encode(), "R") == (left, right)


@given(st.lists(st.integers(0, 4095), min_size=11, max_size=11), st.integers(0, 2**32 - 1))
def test_infrared_answers_round_trip(values, timestamp):
    line = ("o," + ",".join(map(str, [*values, timestamp]))).encode()
    assert tuple(p.parse_infrared(line, "O")) == (*values, timestamp)


PARSERS = [
    lambda b: p.parse_ack(b, "D"),
    p.parse_version,
    lambda b: p.parse_wheel_pair(b, "E"),
    lambda b: p.parse_infrared(b, "N"),
    lambda b: p.parse_ultrasound(b, 1),
    lambda b: p.parse_battery(b, 0),
]


@given(st.binary(max_size=120), st.sampled_from(range(len(PARSERS))))
def test_arbitrary_bytes_only_raise_protocol_errors(data, which):
    try:
        PARSERS[which](data)
    except (ProtocolError, CommandRejected):
        pass


@given(st.text(alphabet="vbeng,-0123456789$ \r\n", max_size=80), st.sampled_from(range(len(PARSERS))))
def test_near_miss_answers_only_raise_protocol_errors(text, which):
    try:
        PARSERS[which](text.encode())
    except (ProtocolError, CommandRejected):
        pass
