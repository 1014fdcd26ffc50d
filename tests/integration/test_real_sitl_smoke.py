"""Smoke tests against the real autopilots: take off, hold, and the companion link carries
telemetry. Skipped when the SITL builds are not installed (see harness/real_sitl.py).

Each test flies one SITL; assertions are on the vehicle's behaviour (mode, armed,
altitude, landed state, motor outputs), never on wall-clock timing.
"""

from __future__ import annotations

import math

import pytest

from harness.real_sitl import ArduCopterSitl, Px4Sitl, mavlink
from rotorlink.dialect import MAVLINK_MSG_ID_ESC_STATUS
from rotorlink.stacks import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    ArduCopterMode,
    Px4MainMode,
    Px4SubModeAuto,
    px4_custom_mode,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(900)]

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR


def _autopilot_heartbeat(conn, autopilot: int):  # type: ignore[no-untyped-def]
    return conn.wait_for(
        "HEARTBEAT",
        30,
        lambda m: (
            m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1 and m.autopilot == autopilot
        ),
    )


def test_arducopter_takeoff_hold_and_companion_telemetry(arducopter: ArduCopterSitl) -> None:
    ac = arducopter
    comp = ac.connect_companion()
    hb = _autopilot_heartbeat(comp, MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert not hb.base_mode & ARMED

    alt = ac.take_off(10.0)
    assert 9.0 < alt < 11.0
    ac.hold()

    # The companion asks for its streams on its own link (ArduPilot streams nothing there
    # until asked) and they arrive.
    for msg_id in (
        mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ):
        assert comp.set_message_interval(msg_id, 20) == mavlink.MAV_RESULT_ACCEPTED, msg_id
    # ...and a stream ArduPilot does not have is refused, not silently accepted.
    assert comp.set_message_interval(MAVLINK_MSG_ID_ESC_STATUS, 20) != mavlink.MAV_RESULT_ACCEPTED

    mark = len(comp.log)
    comp.pump(10.0)  # 40 s of vehicle time at speedup 4: the hold must last
    beats = [
        m
        for m in comp.of("HEARTBEAT", mark)
        if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    ]
    assert beats, "no autopilot heartbeat on the companion link"
    assert all(b.base_mode & ARMED for b in beats)
    assert all(b.custom_mode == ArduCopterMode.LOITER for b in beats)
    assert comp.of("EXTENDED_SYS_STATE", mark)[-1].landed_state == IN_AIR
    servo = comp.of("SERVO_OUTPUT_RAW", mark)
    assert len(servo) > 20
    assert all(1100 < getattr(servo[-1], f"servo{i}_raw") < 1900 for i in range(1, 5))
    assert len(comp.of("ESC_TELEMETRY_1_TO_4", mark)) > 20
    z = [p.z for p in comp.of("LOCAL_POSITION_NED", mark)]
    assert all(-11.5 < v < -8.5 for v in z), (min(z), max(z))
    assert ac.alive()


def test_px4_takeoff_hold_and_companion_telemetry(px4: Px4Sitl) -> None:
    px = px4
    comp = px.connect_companion()
    hb = _autopilot_heartbeat(comp, MAV_AUTOPILOT_PX4)
    assert not hb.base_mode & ARMED

    px.wait_ready()
    alt = px.take_off(10.0)
    assert 9.0 < alt < 11.0

    assert (
        comp.set_message_interval(mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 50)
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert (
        comp.set_message_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5)
        == mavlink.MAV_RESULT_ACCEPTED
    )

    loiter = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER)
    mark = len(comp.log)
    comp.pump(8.0)
    beats = [
        m
        for m in comp.of("HEARTBEAT", mark)
        if m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    ]
    assert beats, "no autopilot heartbeat on the companion link"
    assert all(b.base_mode & ARMED and b.custom_mode == loiter for b in beats)
    assert comp.of("EXTENDED_SYS_STATE", mark)[-1].landed_state == IN_AIR
    out = comp.of("ACTUATOR_OUTPUT_STATUS", mark)
    assert len(out) > 20
    # SIH reports motor PWM in microseconds: spinning motors are well above idle.
    assert all(1100 < v < 2000 for v in out[-1].actuator[:4]), out[-1].actuator[:4]
    z = [p.z for p in comp.of("LOCAL_POSITION_NED", mark)]
    assert z and all(-11.5 < v < -8.5 for v in z), (min(z), max(z))
    assert not any(math.isnan(v) for v in z)

    # Without RC, position mode is refused in the air (PX4's second, real ACK), and the
    # vehicle keeps loitering.
    assert px.set_mode(Px4MainMode.POSCTL) != mavlink.MAV_RESULT_ACCEPTED
    assert px.mode() == loiter
    assert px.alive()
