"""The ``px4`` personality, driven through its sans-I/O MAVLink face."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rotorlink.dialect import mavlink
from rotorlink.stacks import Px4MainMode, Px4SubModeAuto, px4_split
from sitl_sim.personality.px4 import (
    AUTO_LAND,
    AUTO_LOITER,
    AUTO_RTL,
    AUTO_TAKEOFF,
    FAILSAFE_ACTION_DELAY_S,
    OFFBOARD,
    POSCTL,
)
from tests.sitl_sim.personality.helpers import NULL, Rig, lockin, pattern_of

#: Each test flies the personality's vehicle in-process for many simulated seconds:
#: slow (``make test`` runs them, ``make check`` skips them).
pytestmark = pytest.mark.slow

HOME_AMSL_M = 488.0


def set_mode(rig: Rig, custom_mode: int) -> int:
    main, sub = px4_split(custom_mode)
    return rig.command(
        mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
    )


def hover(alt_m: float | None = None, **kw: object) -> Rig:
    rig = Rig("px4", **kw)  # type: ignore[arg-type]
    if alt_m is not None:
        rig.set_param("MIS_TAKEOFF_ALT", alt_m)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.run_until(lambda: rig.face.autopilot_vehicle.mode == AUTO_LOITER, 30)  # type: ignore[attr-defined]
    rig.run(2.0)
    return rig


def stream_hold(rig: Rig, duration_s: float, rate_hz: float = 50.0) -> None:
    hold = rig.sim.position_ned_m
    end = rig.t + duration_s
    while rig.t < end - 1e-9:
        rig.setpoint(hold)
        rig.run(1.0 / rate_hz)


def test_heartbeat_boots_disarmed_in_auto_loiter() -> None:
    hb = Rig("px4").heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        AUTO_LOITER,
        mavlink.MAV_STATE_STANDBY,
    )
    assert hb.custom_mode == Px4SubModeAuto.LOITER << 24 | Px4MainMode.AUTO << 16
    assert hb.base_mode == (
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    )


def test_takeoff_nan_climbs_to_mis_takeoff_alt_then_loiter() -> None:
    rig = Rig("px4")
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert rig.heartbeat().custom_mode == AUTO_TAKEOFF
    rig.run_until(lambda: rig.face.autopilot_vehicle.mode == AUTO_LOITER, 30)  # type: ignore[attr-defined]
    rig.run(3.0)
    assert rig.sim.position_ned_m[2] == pytest.approx(-2.5, abs=0.1)  # PX4's default 2.5 m
    hb = rig.heartbeat()
    assert (hb.custom_mode, hb.base_mode, hb.system_status) == (AUTO_LOITER, 157, 4)
    texts = [m.text for m in rig.gcs.of_type("STATUSTEXT")]
    assert "Using minimum takeoff altitude: 2.50 m" in texts


def test_takeoff_param7_is_amsl_with_mis_takeoff_alt_as_the_floor() -> None:
    rig = Rig("px4")
    rig.set_param("MIS_TAKEOFF_ALT", 3.0)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, HOME_AMSL_M + 6.0)
        == 0
    )
    rig.run_until(lambda: rig.face.autopilot_vehicle.mode == AUTO_LOITER, 30)  # type: ignore[attr-defined]
    rig.run(3.0)
    assert rig.sim.position_ned_m[2] == pytest.approx(-6.0, abs=0.1)
    rig = Rig("px4")
    rig.set_param("MIS_TAKEOFF_ALT", 3.0)
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    # below home: the floor
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, 1.0)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.run_until(lambda: rig.face.autopilot_vehicle.mode == AUTO_LOITER, 30)  # type: ignore[attr-defined]
    rig.run(3.0)
    assert rig.sim.position_ned_m[2] == pytest.approx(-3.0, abs=0.1)


def test_takeoff_while_disarmed_waits_for_arming() -> None:
    rig = Rig("px4")
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.run(2.0)
    assert rig.heartbeat().custom_mode == AUTO_TAKEOFF and rig.sim.landed_state == 1
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    rig.run_until(lambda: rig.face.autopilot_vehicle.mode == AUTO_LOITER, 30)  # type: ignore[attr-defined]


def test_loiter_holds_position() -> None:
    rig = hover()
    start = rig.sim.position_ned_m
    rig.run(5.0)
    assert max(abs(a - b) for a, b in zip(start, rig.sim.position_ned_m, strict=True)) < 0.1


def test_offboard_refused_in_flight_without_setpoints_and_posctl_without_rc() -> None:
    rig = hover()
    assert set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "No offboard signal" in rig.gcs.of_type("STATUSTEXT")[-1].text
    assert set_mode(rig, POSCTL) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    stream_hold(rig, 0.2)
    rig.run(1.1)  # the stream stopped COM_OF_LOSS_T ago
    assert set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert rig.heartbeat().custom_mode == AUTO_LOITER


def test_offboard_accepted_while_setpoints_stream_and_takes_position() -> None:
    rig = hover()
    stream_hold(rig, 1.5)  # the real SITL accepted after 1.5 s of 50 Hz setpoints
    assert set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    end = rig.t + 6.0
    while rig.t < end:
        rig.setpoint((1.5, -1.0, -3.5))
        rig.run(0.02)
    assert rig.sim.position_ned_m == pytest.approx((1.5, -1.0, -3.5), abs=0.15)
    hb = rig.gcs.of_type("HEARTBEAT")[-1]
    assert (hb.custom_mode, hb.base_mode) == (OFFBOARD, 157)


@pytest.mark.parametrize("amp_deg_s", [8.0, 30.0])
def test_yaw_rate_excitation_is_the_null_space_pattern_with_position_held(
    amp_deg_s: float,
) -> None:
    rig = hover()
    rig.set_rate(mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 250.0)
    stream_hold(rig, 1.0)
    assert set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    hold = rig.sim.position_ned_m
    mark, t0, _ = rig.excite(amp_deg_s, 4.0)
    msgs = [m for m in rig.since(mark, "ACTUATOR_OUTPUT_STATUS") if m.time_usec * 1e-6 > t0 + 1]
    t = np.array([m.time_usec * 1e-6 for m in msgs])
    pwm = np.array([m.actuator[:4] for m in msgs])
    assert pwm.min() > 1000 and pwm.max() < 2000  # microseconds, not 0..1
    amp, phase = lockin(t, pwm / 1000.0)
    print(f"px4 {amp_deg_s} deg/s: per-motor amplitude {amp}")
    np.testing.assert_allclose(pattern_of(amp, phase), NULL, atol=0.1)
    locals_ = rig.since(mark, "LOCAL_POSITION_NED")
    assert max(math.hypot(m.x - hold[0], m.y - hold[1]) for m in locals_) < 0.5
    assert max(abs(m.z - hold[2]) for m in locals_) < 0.3
    assert amp[0] > 0.002


@pytest.mark.parametrize(
    ("action", "expected"),
    [(0.0, AUTO_RTL), (3.0, AUTO_RTL), (4.0, AUTO_LAND), (5.0, AUTO_LOITER)],
)
def test_offboard_loss_failsafe_after_com_of_loss_t(action: float, expected: int) -> None:
    rig = hover()
    rig.set_param("COM_OBL_RC_ACT", action)
    stream_hold(rig, 1.0)
    assert set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    stream_hold(rig, 1.0)
    last = rig.t - 0.02  # the last setpoint went in one step before the stream ended
    texts_before = len(rig.gcs.of_type("STATUSTEXT"))
    vehicle = rig.face.autopilot_vehicle  # type: ignore[attr-defined]
    t_switch = rig.run_until(lambda: vehicle.mode != OFFBOARD, 5.0, step_s=0.01)
    assert vehicle.mode == expected
    delay = t_switch - last
    print(f"px4 COM_OBL_RC_ACT {action}: failsafe {delay:.3f} s after the last setpoint")
    assert delay == pytest.approx(1.0 + FAILSAFE_ACTION_DELAY_S, abs=0.04)  # real: 1.5-1.6 s
    assert len(rig.gcs.of_type("STATUSTEXT")) == texts_before  # the real one said nothing
    assert rig.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL  # failsafe active


def test_rtl_after_offboard_loss_returns_lands_and_disarms() -> None:
    rig = hover()
    stream_hold(rig, 1.0)
    assert set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    end = rig.t + 5.0
    while rig.t < end:
        rig.setpoint((4.0, 2.0, -2.5))
        rig.run(0.02)
    rig.run_until(lambda: rig.face.autopilot_vehicle.mode == AUTO_RTL, 3.0)  # type: ignore[attr-defined]
    rig.run_until(lambda: not rig.sim.armed, 40)
    n, e, d = rig.sim.position_ned_m
    assert math.hypot(n, e) < 0.3 and d > -0.01


def test_land_disarms_on_the_ground() -> None:
    rig = hover()
    assert rig.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.heartbeat().custom_mode == AUTO_LAND
    rig.run_until(lambda: not rig.sim.armed, 20)


def test_esc_status_refreshes_each_esc_round_robin_at_sim_esc_rate() -> None:
    rig = hover(noise="realistic")
    rig.set_rate(mavlink.MAVLINK_MSG_ID_ESC_STATUS, 250.0)
    rig.set_rate(mavlink.MAVLINK_MSG_ID_ESC_INFO, 250.0)
    for rate in (20.0, 50.0):
        assert rig.set_param("SIM_ESC_RATE", rate) == rate
        mark = len(rig.gcs.received)
        rig.run(2.0)
        msgs = rig.since(mark, "ESC_STATUS")
        assert len(msgs) == pytest.approx(500, abs=2)
        phases = []
        for i in range(4):
            times = [
                msgs[k].time_usec * 1e-6
                for k in range(1, len(msgs))
                if msgs[k].current[i] != msgs[k - 1].current[i]
            ]
            gaps = np.diff(times)
            assert np.allclose(gaps, 1.0 / rate, atol=1.5e-3), (i, gaps)
            phases.append((times[0] * rate * 4) % 4)
        # ESC i at anchor + (k * 4 + i) / (4 rate): successive ESCs 1 / (4 rate) apart.
        for i in range(1, 4):
            assert (phases[i] - phases[0]) % 4 == pytest.approx(i, abs=0.1)
        info = rig.since(mark, "ESC_INFO")[-1]
        assert info.count == 4


def test_actuator_outputs_in_pwm_microseconds_as_pwm_out_sim() -> None:
    rig = Rig("px4")
    rig.run(0.5)
    aos = rig.gcs.of_type("ACTUATOR_OUTPUT_STATUS")[-1]
    srv = rig.gcs.of_type("SERVO_OUTPUT_RAW")[-1]
    assert aos.active == 16 and list(aos.actuator[:16]) == [900.0] * 16  # disarmed, unused
    assert (srv.servo1_raw, srv.servo4_raw, srv.servo16_raw) == (900, 900, 900)
    rig = hover()
    rig.run(0.3)
    aos = rig.gcs.of_type("ACTUATOR_OUTPUT_STATUS")[-1]
    u = rig.sim.actuator_outputs()
    for i in range(4):
        assert aos.actuator[i] == pytest.approx(1000 + 1000 * u[i], abs=8)
    assert list(aos.actuator[4:16]) == [900.0] * 12
    assert "PWM_MAIN_FUNC1" in rig.face._param_names  # no PWM_MAIN_MINn in the SITL
    assert "PWM_MAIN_MIN1" not in rig.face._param_names


def test_output_streams_capped_at_the_publication_rate_and_intervals_as_px4() -> None:
    rig = Rig("px4")
    aos = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
    esc_telemetry = mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4
    assert rig.set_interval(aos, 1e6 / 250) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.get_interval(aos) == 0
    assert rig.gcs.of_type("MESSAGE_INTERVAL")[-1].interval_us == 4000  # as asked
    mark = len(rig.gcs.received)
    rig.run(2.0)
    assert len(rig.since(mark, "ACTUATOR_OUTPUT_STATUS")) == pytest.approx(250, abs=2)  # 125 Hz
    assert rig.set_interval(esc_telemetry, 5000) == mavlink.MAV_RESULT_FAILED
    assert rig.get_interval(esc_telemetry) == 0
    assert rig.gcs.of_type("MESSAGE_INTERVAL")[-1].interval_us == -1


def test_mode_changes_while_disarmed_are_accepted_as_px4_does() -> None:
    rig = Rig("px4")
    assert (
        set_mode(rig, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
    )  # no setpoint ever sent (real SITL: accepted)
    assert rig.heartbeat().custom_mode == OFFBOARD
    assert (
        rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    )  # but arming needs the signal
    assert not rig.sim.armed
    assert set_mode(rig, POSCTL) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        rig.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99, 0)
        == mavlink.MAV_RESULT_ACCEPTED
    )  # unknown: ACCEPTED, ignored
    assert rig.heartbeat().custom_mode == POSCTL
    assert set_mode(rig, AUTO_LOITER) == mavlink.MAV_RESULT_ACCEPTED
