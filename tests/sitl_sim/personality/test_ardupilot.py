"""The ``ardupilot`` personality, driven through its sans-I/O MAVLink face."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rotorlink.dialect import mavlink
from rotorlink.stacks import ArduCopterMode as M
from tests.sitl_sim.personality.helpers import NULL, Rig, lockin, pattern_of

#: Each test flies the personality's vehicle in-process for many simulated seconds:
#: slow (``make test`` runs them, ``make check`` skips them).
pytestmark = pytest.mark.slow

#: Position used; velocity, acceleration, yaw and yaw rate ignored (0b0000_1101_1111_1000).
MASK_POS_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
#: ArduCopter's HEARTBEAT.base_mode, disarmed in STABILIZE (real SITL: 81).
BASE_MODE_STABILIZE = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
)


def guided_hover(alt_m: float = 5.0, **kw: object) -> Rig:
    rig = Rig("ardupilot", **kw)  # type: ignore[arg-type]
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.GUIDED
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.run_until(lambda: rig.sim.landed_state == 2, 30)
    rig.run(2.0)
    return rig


def test_heartbeat_boots_disarmed_in_stabilize() -> None:
    hb = Rig("ardupilot").heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        M.STABILIZE,
        mavlink.MAV_STATE_STANDBY,
    )
    assert hb.base_mode == BASE_MODE_STABILIZE  # (real SITL: 81)


def test_mode_table_and_refusals() -> None:
    rig = Rig("ardupilot")
    for mode in (M.LOITER, M.POSHOLD, M.ALT_HOLD, M.GUIDED, M.STABILIZE):
        assert (
            rig.command(
                mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
            )
            == mavlink.MAV_RESULT_ACCEPTED
        )
        assert rig.heartbeat().custom_mode == mode
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.GUIDED
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    # + GUIDED_ENABLED, disarmed (real SITL: 89)
    assert rig.heartbeat().base_mode == BASE_MODE_STABILIZE | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    hb = rig.heartbeat()
    assert (hb.base_mode, hb.system_status) == (217, 3)  # armed on the ground: STANDBY
    assert any(m.text == "Arming motors" for m in rig.gcs.of_type("STATUSTEXT"))
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.STABILIZE
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert (
        rig.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99)
        == mavlink.MAV_RESULT_FAILED
    )
    assert any(m.text == "No such mode 99" for m in rig.gcs.of_type("STATUSTEXT"))
    assert (
        rig.command(mavlink.MAV_CMD_DO_SET_MODE, 0, M.LOITER) == mavlink.MAV_RESULT_DENIED
    )  # not a custom mode: DENIED
    assert (
        rig.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.LAND)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert (
        rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED
    )  # LAND does not arm
    assert any(m.text == "Arm: Mode not armable" for m in rig.gcs.of_type("STATUSTEXT"))


def test_takeoff_only_armed_and_in_a_takeoff_mode() -> None:
    rig = Rig("ardupilot")
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.GUIDED
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == mavlink.MAV_RESULT_FAILED
    )  # disarmed
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.STABILIZE
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    # STABILIZE has no user takeoff
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == mavlink.MAV_RESULT_FAILED
    )
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.ALT_HOLD
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    # ALT_HOLD cannot navigate (param3 0)
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == mavlink.MAV_RESULT_FAILED
    )
    assert rig.sim.landed_state == 1
    # param3 1: no navigation needed
    assert (
        rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 1, 0, 0, 0, 3.0)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.run_until(lambda: rig.sim.position_ned_m[2] < -2.8, 20)
    assert rig.heartbeat().custom_mode == M.ALT_HOLD


def test_setpoint_frames_offset_and_body() -> None:
    rig = guided_hover(5.0)
    yaw = rig.sim.attitude_rad[2]
    start = rig.sim.position_ned_m
    rig.setpoint((1.0, 0.0, 0.0), mask=MASK_POS_ONLY, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED)
    rig.run(6.0)
    assert rig.sim.position_ned_m == pytest.approx((start[0] + 1, start[1], start[2]), abs=0.15)
    start = rig.sim.position_ned_m
    rig.setpoint(
        (0.0, 1.0, 0.0), mask=MASK_POS_ONLY, frame=mavlink.MAV_FRAME_BODY_OFFSET_NED
    )  # 1 m right
    rig.run(6.0)
    right = (-math.sin(yaw), math.cos(yaw))
    end = rig.sim.position_ned_m
    assert (end[0] - start[0], end[1] - start[1]) == pytest.approx(right, abs=0.15)
    rig.setpoint(
        (0.0, 0.0, 0.0), mask=MASK_POS_ONLY, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    )  # stop
    rig.run(2.0)
    assert rig.sim.position_ned_m == pytest.approx(end, abs=0.15)


def test_guided_takeoff_climbs_holding_position_then_loiter_holds() -> None:
    rig = guided_hover(5.0)
    n, e, d = rig.sim.position_ned_m
    assert math.hypot(n, e) < 0.1 and d == pytest.approx(-5.0, abs=0.15)
    hb = rig.heartbeat()
    assert hb.custom_mode == M.GUIDED
    assert hb.base_mode == (  # + position control, armed
        BASE_MODE_STABILIZE
        | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.LOITER
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    start = rig.sim.position_ned_m
    rig.run(5.0)
    end = rig.sim.position_ned_m
    assert max(abs(a - b) for a, b in zip(start, end, strict=True)) < 0.1
    assert rig.heartbeat().custom_mode == M.LOITER


def test_guided_takes_position_setpoints_only_in_guided() -> None:
    rig = guided_hover(5.0)
    rig.setpoint((2.0, 1.0, -6.0), mask=MASK_POS_ONLY)
    rig.run(8.0)
    assert rig.sim.position_ned_m == pytest.approx((2.0, 1.0, -6.0), abs=0.15)
    assert (
        rig.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.LOITER
        )
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.setpoint((0.0, 0.0, -5.0), mask=MASK_POS_ONLY)
    rig.run(3.0)
    assert rig.sim.position_ned_m == pytest.approx((2.0, 1.0, -6.0), abs=0.15)  # ignored


def test_velocity_setpoints_are_not_honoured_and_stop_the_vehicle() -> None:
    rig = guided_hover(5.0)
    rig.setpoint((3.0, 0.0, -5.0), mask=MASK_POS_ONLY)
    rig.run(0.5)
    rig.setpoint((0, 0, 0), mask=0b0000_1101_1100_0111)  # velocity only
    rig.run(5.0)
    assert rig.sim.position_ned_m[0] < 2.5  # stopped short of the earlier target


@pytest.mark.parametrize(
    ("amp_deg_s", "accel_max"), [(8.0, 27000.0), (30.0, 27000.0), (8.0, 0.0), (30.0, 0.0)]
)
def test_yaw_rate_excitation_is_the_null_space_pattern_with_position_held(
    amp_deg_s: float, accel_max: float
) -> None:
    rig = guided_hover(5.0)
    rig.set_param("ATC_ACCEL_Y_MAX", accel_max)
    rig.set_rate(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 250.0)
    hold = rig.sim.position_ned_m
    mark, t0, _ = rig.excite(amp_deg_s, 4.0)
    msgs = [m for m in rig.since(mark, "SERVO_OUTPUT_RAW") if m.time_usec * 1e-6 > t0 + 1.0]
    t = np.array([m.time_usec * 1e-6 for m in msgs])
    pwm = np.array([[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw] for m in msgs])
    amp, phase = lockin(t, pwm / 1000.0)  # PWM 1000..2000 -> 0..1 units
    print(f"ardupilot {amp_deg_s} deg/s ATC_ACCEL_Y_MAX {accel_max}: per-motor amplitude {amp}")
    np.testing.assert_allclose(pattern_of(amp, phase), NULL, atol=0.1)
    locals_ = [m for m in rig.since(mark, "LOCAL_POSITION_NED")]
    horiz = max(math.hypot(m.x - hold[0], m.y - hold[1]) for m in locals_)
    vert = max(abs(m.z - hold[2]) for m in locals_)
    assert horiz < 0.5 and vert < 0.3
    assert amp[0] > 0.002


def test_acceleration_limit_shapes_a_fast_yaw_rate() -> None:
    amps = {}
    for accel in (27000.0, 0.0):
        rig = guided_hover(5.0)
        rig.set_param("ATC_ACCEL_Y_MAX", accel)
        rig.set_rate(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 250.0)
        mark, t0, _ = rig.excite(30.0, 3.0)
        msgs = [m for m in rig.since(mark, "SERVO_OUTPUT_RAW") if m.time_usec * 1e-6 > t0 + 1.0]
        t = np.array([m.time_usec * 1e-6 for m in msgs])
        amps[accel] = lockin(t, np.array([float(m.servo1_raw) for m in msgs]))[0]
    # 30 deg/s at 5 Hz asks for 942 deg/s^2: the 270 deg/s^2 limit cuts it to a triangle.
    assert amps[27000.0] < 0.5 * amps[0.0]


def test_guid_timeout_ends_the_yaw_rate() -> None:
    rig = guided_hover(5.0)
    assert rig.set_param("GUID_TIMEOUT", 1.0) == 1.0
    rig.set_rate(30, 100.0)
    hold = rig.sim.position_ned_m
    t0 = rig.t
    rig.setpoint(hold, yaw_rate=math.radians(20.0))
    copter = rig.face.autopilot_vehicle  # type: ignore[attr-defined]
    t_end = rig.run_until(lambda: not copter.guided_yaw_rate_mode, 3.0, step_s=0.002)
    assert t_end - t0 == pytest.approx(1.0, abs=0.01)
    rig.run(2.0)
    att = [(m.time_boot_ms * 1e-3, m.yawspeed) for m in rig.gcs.of_type("ATTITUDE")]
    during = [r for t, r in att if t0 + 0.5 < t < t0 + 0.95]
    assert np.mean(during) == pytest.approx(math.radians(20.0), rel=0.1)
    late = [r for t, r in att if t > t_end + 1.5]
    assert max(abs(r) for r in late) < math.radians(1.0)


def test_esc_telemetry_refreshes_each_esc_round_robin_at_servo_blh_trate() -> None:
    rig = guided_hover(3.0, noise="realistic")
    rig.set_rate(mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, 200.0)
    for rate in (10.0, 25.0):
        assert rig.set_param("SERVO_BLH_TRATE", rate) == rate
        assert rig.face.autopilot_vehicle.get_param("SIM_ESC_RATE") == rate  # type: ignore[attr-defined]
        mark = len(rig.gcs.received)
        rig.run(2.0)
        msgs = rig.since(mark, "ESC_TELEMETRY_1_TO_4")
        assert len(msgs) == pytest.approx(400, abs=2)  # the stream rate is its own
        changes: list[list[int]] = [[], [], [], []]
        for k in range(1, len(msgs)):
            for i in range(4):
                a, b = msgs[k - 1], msgs[k]
                if (a.rpm[i], a.current[i], a.count[i]) != (b.rpm[i], b.current[i], b.count[i]):
                    changes[i].append(k)
        for i in range(4):
            gaps = np.diff(changes[i]) / 200.0  # message index -> seconds at 200 Hz
            assert np.allclose(gaps, 1.0 / rate, atol=0.006), (i, gaps)
        # Round robin: ESC i is refreshed 1 / (4 rate) after ESC i - 1.
        for i in range(1, 4):
            lag = ((changes[i][0] - changes[0][0]) / 200.0) % (1.0 / rate)
            assert lag == pytest.approx(i / (4 * rate), abs=0.006)


def test_esc_telemetry_in_integer_units() -> None:
    rig = guided_hover(3.0)
    rig.set_rate(mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, 50.0)
    mark = len(rig.gcs.received)
    rig.run(1.0)
    msg = rig.since(mark, "ESC_TELEMETRY_1_TO_4")[-1]
    sample = rig.sim.esc_sample()
    for i in range(4):
        assert isinstance(msg.rpm[i], int) and isinstance(msg.voltage[i], int)
        assert msg.rpm[i] == pytest.approx(sample.rpm[i], abs=30)
        assert msg.voltage[i] == pytest.approx(sample.voltage_v[i] * 100, abs=3)  # cV
        assert msg.current[i] == pytest.approx(sample.current_a[i] * 100, abs=15)  # cA
        assert msg.temperature[i] == round(sample.temperature_c[i])
        assert msg.count[i] > 0
        # BLHeli serial telemetry: eRPM / 100 in the frame, rpm = erpm100 * 200 / 14
        # in integers (AP_BLHeli.cpp): every value sits on that grid.
        k = round(msg.rpm[i] * 14 / 200)
        assert msg.rpm[i] in {(j * 200) // 14 for j in (k - 1, k, k + 1)}, msg.rpm[i]
    assert not hasattr(msg, "time_usec")


def test_refused_streams_and_loop_rate_limit() -> None:
    rig = Rig("ardupilot")
    for msg_id in (
        mavlink.MAVLINK_MSG_ID_ESC_STATUS,
        mavlink.MAVLINK_MSG_ID_ESC_INFO,
        mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    ):
        assert rig.set_interval(msg_id, 5000) == mavlink.MAV_RESULT_DENIED
        assert rig.gcs.of_type("STATUSTEXT")[-1].text == f"No ap_message for mavlink id ({msg_id})"
    servo = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
    assert (
        rig.set_interval(servo, 1e6 / 400) == mavlink.MAV_RESULT_DENIED
    )  # faster than SCHED_LOOP_RATE
    assert rig.set_interval(servo, 1e6 / 333) == mavlink.MAV_RESULT_ACCEPTED
    mark = len(rig.gcs.received)
    rig.run(1.0)
    assert len(rig.since(mark, "SERVO_OUTPUT_RAW")) == pytest.approx(333, abs=2)
    assert not rig.since(mark, "ESC_STATUS") and not rig.since(mark, "ACTUATOR_OUTPUT_STATUS")


def test_servo_output_raw_is_motor_pwm() -> None:
    rig = Rig("ardupilot")
    rig.set_rate(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50.0)
    rig.run(0.5)
    msg = rig.gcs.of_type("SERVO_OUTPUT_RAW")[-1]
    assert (msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw) == (1000,) * 4
    assert (msg.port, msg.servo5_raw) == (0, 0)
    rig = guided_hover(3.0)
    rig.set_param("MOT_PWM_MIN", 1100)
    rig.set_rate(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50.0)
    rig.run(0.5)
    msg = rig.gcs.of_type("SERVO_OUTPUT_RAW")[-1]
    u = rig.sim.actuator_outputs()  # the state at the last sample is the state now (hover)
    assert msg.servo1_raw == pytest.approx(1100 + u[0] * 900, abs=8)
    assert 0 <= msg.time_usec < 2**32


def test_land_and_rtl_bring_it_down_and_disarm() -> None:
    rig = guided_hover(5.0)
    assert (
        rig.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.LAND)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    rig.run_until(lambda: not rig.sim.armed, 20)
    assert rig.heartbeat().custom_mode == M.LAND
    rig = guided_hover(5.0)
    rig.set_param("RTL_ALT", 700)
    rig.set_param("RTL_LOIT_TIME", 1000)
    rig.setpoint((6.0, 0.0, -5.0), mask=MASK_POS_ONLY)
    rig.run(8.0)
    assert rig.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.heartbeat().custom_mode == M.RTL
    top = rig.run_until(lambda: rig.sim.position_ned_m[2] < -6.8, 10)
    assert math.hypot(*rig.sim.position_ned_m[:2]) > 4.0  # climbs before it returns
    rig.run_until(lambda: not rig.sim.armed, 40)
    assert math.hypot(*rig.sim.position_ned_m[:2]) < 0.3
    assert rig.t > top


def test_get_message_interval_and_extended_sys_state_as_arducopter() -> None:
    rig = Rig("ardupilot")
    servo, esc = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mavlink.MAVLINK_MSG_ID_ESC_STATUS
    rig.set_rate(servo, 200.0)
    assert rig.get_interval(servo) == 0
    assert rig.gcs.of_type("MESSAGE_INTERVAL")[-1].interval_us == 5000
    assert rig.get_interval(esc) == 4  # no ap_message: FAILED, interval 0 (real SITL)
    last = rig.gcs.of_type("MESSAGE_INTERVAL")[-1]
    assert (last.message_id, last.interval_us) == (esc, 0)
    rig.run(1.0)
    ess = rig.gcs.of_type("EXTENDED_SYS_STATE")[-1]
    assert (ess.vtol_state, ess.landed_state) == (3, 1)  # MAV_VTOL_STATE_MC, on ground
