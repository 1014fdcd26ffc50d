"""The companion on ArduPilot and PX4 vehicles: the emulator's personalities, end to end.

Real parts throughout: ``quad-sitl run --autopilot ardupilot|px4`` as a
subprocess, a pymavlink ground station flying it the way each stack is flown,
the ``rotor-health`` CLI as a subprocess on a real UDP link through a relay that
records every datagram the companion sends to the vehicle (so a test can assert
the companion requested no mode).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.flight import RelayFlight
from rotorlink.dialect import mavlink, new_codec
from rotorlink.stacks import (
    ARDUPILOT,
    PX4,
    ArduCopterMode,
    Px4MainMode,
    Px4SubModeAuto,
    Stack,
    px4_custom_mode,
)
from sitl_sim.params import friction_for_fraction

pytestmark = [pytest.mark.integration, pytest.mark.slow]

LOITER = int(ArduCopterMode.LOITER)
GUIDED = int(ArduCopterMode.GUIDED)
PX4_LOITER = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER)
PX4_OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)
PX4_RTL = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.RTL)
HOLD = {"ardupilot": LOITER, "px4": PX4_LOITER}
EXCITE = {"ardupilot": GUIDED, "px4": PX4_OFFBOARD}


class CommandTap:
    """Records what the companion sends to the vehicle (a relay ``down`` transform)."""

    def __init__(self) -> None:
        self._codec = new_codec(250, 250)
        self._lock = threading.Lock()
        self.messages: list[Any] = []

    def __call__(self, data: bytes) -> bytes:
        with self._lock:
            for msg in self._codec.parse_buffer(data) or []:
                if msg.get_msgId() >= 0:
                    self.messages.append(msg)
        return data

    def mark(self) -> int:
        with self._lock:
            return len(self.messages)

    def mode_requests(self, since: int = 0) -> list[tuple[float, float]]:
        """(param2, param3) of every MAV_CMD_DO_SET_MODE since ``since``."""
        with self._lock:
            return [
                (m.param2, m.param3)
                for m in self.messages[since:]
                if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE
            ]


def _last_vehicle_mode(f: RelayFlight) -> int | None:
    """custom_mode of the latest vehicle HEARTBEAT the ground station has."""
    for m in reversed(f.gcs.log[-300:]):
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
            return int(m.custom_mode)
    return None


def _vehicle_mode(f: RelayFlight) -> int:
    return f.vehicle_mode(within_s=5.0)


def _assert_mode(f: RelayFlight, expected: int) -> None:
    """The vehicle is in ``expected``; if not, say what the vehicle said and the link did."""
    mode = _vehicle_mode(f)
    said = [
        str(m.text)
        for m in f.gcs.log[-3000:]
        if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    ]
    assert mode == expected, f"mode {mode}, vehicle said {said[-6:]}; {f.link_report()}"


def _wait_mode(f: RelayFlight, mode: int, timeout_s: float = 60.0) -> None:
    mark = len(f.gcs.log)
    f.gcs.wait_for(
        "HEARTBEAT",
        timeout_s,
        lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1 and m.custom_mode == mode,
        since=mark,
    )


def _set_mode(f: RelayFlight, stack: Stack, mode: int) -> None:
    assert (
        f.gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *stack.set_mode_params(mode))
        == mavlink.MAV_RESULT_ACCEPTED
    )


def _arm(f: RelayFlight) -> None:
    for _ in range(10):
        if f.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED:
            return
        f.gcs.pump(1.0)
    raise AssertionError("arming refused")


def fly_to_hold(f: RelayFlight, stack: Stack, altitude_m: float = 5.0) -> None:
    """Take off as the stack is flown, then hold position in its hold mode."""
    if stack is ARDUPILOT:
        # ArduCopter: GUIDED, arm, NAV_TAKEOFF (param7 = altitude above home), LOITER.
        _set_mode(f, stack, GUIDED)
        _arm(f)
        assert (
            f.gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)
            == mavlink.MAV_RESULT_ACCEPTED
        )
    else:
        # PX4: MIS_TAKEOFF_ALT, arm, NAV_TAKEOFF with NaN, AUTO.LOITER by itself.
        f.set_param("MIS_TAKEOFF_ALT", altitude_m)
        _arm(f)
        nan = math.nan
        assert (
            f.gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
            == mavlink.MAV_RESULT_ACCEPTED
        )
    mark = len(f.gcs.log)
    f.gcs.wait_for(
        "LOCAL_POSITION_NED", 90.0, lambda m: m.z < -(altitude_m - 0.3) and abs(m.vz) < 0.2,
        since=mark,
    )  # fmt: skip
    if stack is ARDUPILOT:
        _set_mode(f, stack, LOITER)
    _wait_mode(f, HOLD[stack.name])


@pytest.fixture
def flights(tmp_path: Path) -> Iterator[list[RelayFlight]]:
    made: list[RelayFlight] = []
    yield made
    for f in made:
        f.close()


def _flight(
    made: list[RelayFlight], tmp: Path, stack: Stack, *extra: str, seed: int = 3
) -> tuple[RelayFlight, CommandTap]:
    f = RelayFlight(tmp, seed=seed, extra_args=("--autopilot", stack.name, *extra))
    made.append(f)
    tap = CommandTap()
    f.relay.down_transform = tap
    f.start_emulator()
    fly_to_hold(f, stack)
    return f, tap


def _check_excitation(report: dict[str, Any], stack: Stack) -> None:
    exc = report["excitation"]
    assert exc["autopilot"] == stack.name
    assert exc["max_excursion_m"] < 0.5
    assert exc["max_altitude_excursion_m"] < 0.3
    assert exc["amplitude"] > 0.0


@pytest.mark.parametrize("stack", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_calibrate_then_healthy_kt_and_friction_verdicts(
    flights: list[RelayFlight], tmp_path: Path, stack: Stack
) -> None:
    f, tap = _flight(flights, tmp_path, stack, "--esc-rate", "50")
    cal = f.calibrate(sessions=5)
    assert cal.rc == 0, cal.stderr[-2000:]
    _assert_mode(f, HOLD[stack.name])

    healthy = f.diagnose()
    assert healthy.rc == 0, healthy.stderr[-2000:]
    # No rotor may be named. The lock-in common mode is judged against the five
    # calibration sessions, and the battery sags through the flight: a session
    # below the calibration's bus-voltage range can read as a global change
    # (measured on px4: CM -5.6 % against a 5.6 % band at 14.73 V, after
    # calibrating at 15.00-15.14 V). Taking the environment out of the common
    # mode is the history work, not this session's.
    assert healthy.report["verdict"] in ("healthy", "global"), healthy.report["text"]
    _check_excitation(healthy.report, stack)
    _assert_mode(f, HOLD[stack.name])
    # Every mode the companion asked for was the excite mode or the hold mode it left.
    asked = {stack.mode_from_set_mode(p2, p3) for p2, p3 in tap.mode_requests()}
    assert asked == {EXCITE[stack.name], HOLD[stack.name]}

    f.set_param("SIM_M3_KT", 0.9)
    weak = f.diagnose()
    assert weak.rc == 0, weak.stderr[-2000:]
    assert (weak.report["verdict"], weak.report["rotors"]) == ("localized", [3]), weak.report[
        "text"
    ]
    _check_excitation(weak.report, stack)
    _assert_mode(f, HOLD[stack.name])

    f.set_param("SIM_M3_KT", 1.0)
    f.set_param("SIM_M1_FRIC", friction_for_fraction(0.05))
    drag = f.diagnose()
    assert drag.rc == 0, drag.stderr[-2000:]
    assert (drag.report["verdict"], drag.report["rotors"]) == ("localized", [1]), drag.report[
        "text"
    ]
    _assert_mode(f, HOLD[stack.name])
    for name, run in (("healthy", healthy), ("kT x0.9 rotor 3", weak), ("friction rotor 1", drag)):
        print(f"{stack.name} {name}: {run.report['text']} | {run.report['excitation']}")


def _why(run: Any, f: RelayFlight) -> str:
    """A failed session's text and rejected windows, and whether the emulator kept up."""
    details = run.report.get("details", {})
    slips = f.emulator_log().count("behind by")
    return f"{run.report['text']} | {details.get('notes')} | emulator fell behind {slips} time(s)"


def test_ardupilot_at_25_hz_esc_telemetry_excites_lower_and_localises_a_weak_rotor(
    flights: list[RelayFlight], tmp_path: Path
) -> None:
    # SERVO_BLH_TRATE 25: ESC_TELEMETRY_1_TO_4 refreshes each ESC 25 times a
    # second, round robin, without timestamps: each sample takes the time of the
    # SERVO_OUTPUT_RAW before it in the stream. The gate plans 3.3 Hz (7.6 fresh
    # samples per period), the baseline is made there, and a weak rotor is named.
    # Of the 15-16 windows of a session the 3-4 at its ends reach past the data;
    # on a loaded machine the others lose windows where the yaw-rate setpoints
    # reached the vehicle with holes (the speed response's SNR then drops).
    f, _tap = _flight(flights, tmp_path, ARDUPILOT, "--esc-rate", "25")
    cal = f.calibrate(sessions=5)
    assert cal.rc == 0, cal.stderr[-2000:]
    f.set_param("SIM_M3_KT", 0.9)
    weak = f.diagnose()
    assert weak.rc == 0, (_why(weak, f), weak.stderr[-2000:])
    assert (weak.report["verdict"], weak.report["rotors"]) == ("localized", [3]), _why(weak, f)
    exc = weak.report["excitation"]
    rates = exc["esc_rate_hz"]
    assert all(22.0 < r < 27.0 for r in rates), rates
    # 10 periods per window from the slowest ESC's 7.6 samples per period
    # (docs/DIAGNOSIS.md, "Excitation planned from the telemetry's rate").
    assert exc["frequency_hz"] == pytest.approx(min(rates) * 10 / 76.2, rel=0.08), exc
    _check_excitation(weak.report, ARDUPILOT)
    _assert_mode(f, LOITER)
    print(f"ardupilot 25 Hz kT x0.9 rotor 3: {_why(weak, f)} | {exc}")


def test_ardupilot_default_blheli_rate_is_refused_naming_servo_blh_trate(
    flights: list[RelayFlight], tmp_path: Path
) -> None:
    f, tap = _flight(flights, tmp_path, ARDUPILOT)  # SERVO_BLH_TRATE default: 10 Hz
    run = f.diagnose(timeout_s=60.0)
    assert run.rc == 3, run.stderr[-2000:]
    assert run.report["verdict"] == "inconclusive"
    assert "SERVO_BLH_TRATE" in run.report["reason"]
    assert tap.mode_requests() == []
    _assert_mode(f, LOITER)


def test_pilot_switch_to_loiter_mid_session_aborts_without_a_mode_request(
    flights: list[RelayFlight], tmp_path: Path
) -> None:
    f, tap = _flight(flights, tmp_path, ARDUPILOT, "--esc-rate", "50")
    switched: dict[str, int] = {}

    def pilot(_proc: Any) -> bool:
        if _last_vehicle_mode(f) != GUIDED:
            return False
        f.gcs.pump(3.0)  # a few seconds into the excitation, the pilot takes over
        switched["at"] = tap.mark()
        _set_mode(f, ARDUPILOT, LOITER)
        return True

    run = f.diagnose_with(pilot)
    assert "at" in switched, "the session never reached GUIDED"
    assert run.rc == 3, run.stderr[-2000:]
    assert run.report["verdict"] == "aborted"
    assert "mode changed" in run.report["reason"]
    assert tap.mode_requests(since=switched["at"]) == []
    _assert_mode(f, LOITER)


def test_companion_killed_mid_session_px4_failsafe_leaves_offboard(
    flights: list[RelayFlight], tmp_path: Path
) -> None:
    f, _tap = _flight(flights, tmp_path, PX4, "--esc-rate", "50")
    f.set_param("COM_OF_LOSS_T", 1.0)
    killed: dict[str, bool] = {}

    def kill_in_offboard(proc: Any) -> bool:
        if _last_vehicle_mode(f) != PX4_OFFBOARD:
            return False
        f.gcs.pump(2.0)
        proc.kill()  # no goodbye: no ramp-out, no mode request
        killed["yes"] = True
        return True

    f.diagnose_with(kill_in_offboard)
    assert killed, "the session never reached OFFBOARD"
    # Setpoint loss: PX4 leaves OFFBOARD COM_OF_LOSS_T after the last setpoint; with
    # no RC link it takes AUTO.RTL (as the real PX4 SITL did).
    mark = len(f.gcs.log)
    beat = f.gcs.wait_for(
        "HEARTBEAT",
        10.0,
        lambda m: (
            m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1 and m.custom_mode != PX4_OFFBOARD
        ),
        since=mark,
    )
    assert beat.custom_mode in (PX4_RTL, PX4_LOITER)


def _pattern_amplitude(msgs: list[Any], f_hz: float = 5.0) -> float:
    """Per-motor amplitude along [1, 1, -1, -1] at ``f_hz`` in SERVO_OUTPUT_RAW messages."""
    t = np.array([m.time_usec * 1e-6 for m in msgs])
    u = np.array([[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw] for m in msgs], float)
    c = (u @ np.array([1.0, 1.0, -1.0, -1.0])) / 4.0 / 1000.0
    x = np.column_stack(
        (np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t), np.ones_like(t), t - t.mean())
    )
    coef, *_ = np.linalg.lstsq(x, c, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


def test_companion_killed_mid_session_ardupilot_holds_and_the_excitation_stops(
    flights: list[RelayFlight], tmp_path: Path
) -> None:
    f, _tap = _flight(flights, tmp_path, ARDUPILOT, "--esc-rate", "50")
    f.gcs.set_rate(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50.0)
    killed: dict[str, int] = {}

    def kill_while_exciting(proc: Any) -> bool:
        if _last_vehicle_mode(f) != GUIDED:
            return False
        f.gcs.pump(4.0)  # into the excitation
        killed["at"] = len(f.gcs.log)
        proc.kill()
        return True

    f.diagnose_with(kill_while_exciting)
    assert "at" in killed, "the session never reached GUIDED"
    at = killed["at"]
    before = [m for m in f.gcs.log[at - 400 : at] if m.get_type() == "SERVO_OUTPUT_RAW"]
    pos0 = f.gcs.wait_for("LOCAL_POSITION_NED", 5.0, since=at)
    # ArduCopter keeps the last yaw rate for GUID_TIMEOUT (3 s vehicle time, 1.5 s wall at
    # speed-up 2), then zero, and holds its position target in GUIDED.
    f.gcs.pump(4.0)
    mark = len(f.gcs.log)
    f.gcs.pump(3.0)
    after = [m for m in f.gcs.log[mark:] if m.get_type() == "SERVO_OUTPUT_RAW"]
    assert _pattern_amplitude(before) > 0.003
    assert _pattern_amplitude(after) < 0.2 * _pattern_amplitude(before)
    assert _last_vehicle_mode(f) == GUIDED
    pos1 = f.gcs.wait_for("LOCAL_POSITION_NED", 5.0, since=mark)
    assert math.hypot(pos1.x - pos0.x, pos1.y - pos0.y) < 0.5
    assert abs(pos1.z - pos0.z) < 0.3
