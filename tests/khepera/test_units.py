"""khepera.units: firmware profiles, conversions and turn-keeping saturation."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from khepera.units import (
    DEFAULT_GEOMETRY,
    FIRMWARE_BEFORE_3,
    FIRMWARE_FROM_3,
    Geometry,
    body_velocity,
    profile_for_version,
    raw_to_velocity,
    saturate,
    velocity_to_raw,
    wheel_speeds,
)


def test_profiles_from_the_manual():
    assert profile_for_version(2) is FIRMWARE_BEFORE_3
    assert profile_for_version(3) is FIRMWARE_FROM_3
    assert FIRMWARE_BEFORE_3.speed_to_mps(20000) == pytest.approx(0.1389, abs=1e-4)  # manual's worked example
    assert FIRMWARE_FROM_3.max_wheel_speed == pytest.approx(0.196, abs=1e-3)
    assert FIRMWARE_BEFORE_3.max_wheel_speed == pytest.approx(0.298, abs=1e-3)
    assert FIRMWARE_FROM_3.pulses_to_m(1) == pytest.approx(0.03068e-3)
    assert FIRMWARE_BEFORE_3.pulses_to_m(1) == pytest.approx(0.047e-3)


def test_geometry_defaults_and_validation():
    assert DEFAULT_GEOMETRY.wheel_radius == 0.021 and DEFAULT_GEOMETRY.axle_track == 0.0885
    assert Geometry(axle_track=0.086).axle_track == 0.086
    with pytest.raises(ValueError, match="axle_track must be a positive number of metres"):
        Geometry(axle_track=0)


@given(st.floats(-1, 1), st.floats(-20, 20))
def test_wheel_speeds_invert(v, omega):
    left, right = wheel_speeds(v, omega)
    back = body_velocity(left, right)
    assert back[0] == pytest.approx(v, abs=1e-9) and back[1] == pytest.approx(omega, abs=1e-9)


@given(st.floats(-2, 2), st.floats(-50, 50), st.floats(0.05, 0.4))
def test_saturation_fits_the_wheels_and_keeps_the_turn(v, omega, wheel_max):
    v_s, omega_s = saturate(v, omega, wheel_max)
    left, right = wheel_speeds(v_s, omega_s)
    assert abs(left) <= wheel_max + 1e-9 and abs(right) <= wheel_max + 1e-9
    if omega != 0:
        assert math.copysign(1, omega_s) == math.copysign(1, omega) or omega_s == 0
    assert abs(omega_s) <= abs(omega) + 1e-12
    assert abs(v_s) <= abs(v) + 1e-12
    if v_s != 0 and v != 0:
        assert math.copysign(1, v_s) == math.copysign(1, v)


def test_sharp_turn_lowers_v_not_the_turn():
    v, omega = saturate(0.15, 3.0, 0.196)
    assert omega == 3.0
    assert v == pytest.approx(0.196 - 0.0885 / 2 * 3.0)


@given(st.floats(-1, 1), st.floats(-30, 30))
def test_raw_set_points_never_exceed_the_profile(v, omega):
    raw = velocity_to_raw(v, omega, FIRMWARE_FROM_3)
    assert abs(raw.left) <= 43000 and abs(raw.right) <= 43000


def test_raw_round_trip():
    raw = velocity_to_raw(0.1, 0.5, FIRMWARE_FROM_3)
    v, omega = raw_to_velocity(raw, FIRMWARE_FROM_3)
    assert v == pytest.approx(0.1, abs=1e-4) and omega == pytest.approx(0.5, abs=1e-3)


def test_non_finite_velocity_is_rejected():
    with pytest.raises(ValueError, match="must be finite"):
        saturate(float("nan"), 0.0, 0.2)
