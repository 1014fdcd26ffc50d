"""ArduCopter's yaw-rate input shaping (AC_AttitudeControl::input_shaping_ang_vel)."""

from __future__ import annotations

import math

import pytest

from sitl_sim.personality.yaw_shaping import (
    YawShapingParams,
    input_shaping_ang_vel,
    slew_yaw_max_rad_s,
)


def test_acceleration_limit_bounds_the_change_per_step() -> None:
    accel = math.radians(270.0)  # ATC_ACCEL_Y_MAX 27000 cdeg/s^2
    out = input_shaping_ang_vel(0.0, 1.0, accel, 0.0025, 0.0)
    assert out == pytest.approx(accel * 0.0025)
    assert input_shaping_ang_vel(0.0, 1.0, 0.0, 0.0025, 0.0) == 1.0  # 0 disables it
    assert input_shaping_ang_vel(0.5, 0.5001, accel, 0.0025, 0.0) == 0.5001


def test_time_constant_is_a_first_order_approach_without_overshoot() -> None:
    rate = 0.0
    for _ in range(int(0.1 / 0.0025)):  # one time constant
        rate = input_shaping_ang_vel(rate, 1.0, 0.0, 0.0025, 0.1)
    assert rate == pytest.approx(1 - math.exp(-1), abs=0.02)
    assert input_shaping_ang_vel(0.0, 1.0, 0.0, 0.02, 0.005) == pytest.approx(1.0)  # guard


def test_slew_limit_is_the_smaller_of_rate_max_and_slew_yaw() -> None:
    assert slew_yaw_max_rad_s(YawShapingParams()) == pytest.approx(math.radians(60.0))
    assert slew_yaw_max_rad_s(YawShapingParams(rate_y_max_deg_s=30.0)) == pytest.approx(
        math.radians(30.0)
    )
