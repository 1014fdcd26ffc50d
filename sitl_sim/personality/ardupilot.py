"""The ``ardupilot`` personality: the emulator as ArduCopter 4.x looks over MAVLink.

Modes are ArduCopter's numbers (:class:`rotorlink.stacks.ArduCopterMode`,
ArduCopter/mode.h); the vehicle boots disarmed in STABILIZE. It is flown as
ArduCopter is: DO_SET_MODE GUIDED, arm, MAV_CMD_NAV_TAKEOFF (param7 = altitude
above home [m]), then LOITER / POSHOLD hold position and heading; LAND and RTL
take it down and disarm it on the ground.

GUIDED takes SET_POSITION_TARGET_LOCAL_NED as GCS_MAVLINK_Copter::
handle_message_set_position_target_local_ned does (ArduCopter/GCS_Mavlink.cpp):
only in GUIDED; frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED
(anything else stops the vehicle: ``mode_guided.init(true)``); force set with
acceleration used is refused; with velocity and acceleration ignored it is
ModeGuided::set_destination (position target; yaw if given, else the yaw rate if
given, else the default heading: ModeGuided::set_yaw_state). Masks that use
velocity or acceleration would need a velocity controller the emulator's cascade
does not expose: they stop the vehicle (hold), as an unsupported input does.

The yaw rate goes through ArduCopter's own input path
(:mod:`sitl_sim.personality.yaw_shaping`) and times out: ModeGuided::
pos_control_run switches auto_yaw from RATE to HOLD when no setpoint came for
GUID_TIMEOUT (``get_timeout_ms()`` = MAX(GUID_TIMEOUT, 0.1) s), after which the
yaw-rate target decays to zero under the acceleration limit and the heading is
held.

Its telemetry: ESC_TELEMETRY_1_TO_4 (AP_ESC_Telem::send_esc_telemetry_mavlink:
integer rpm, cV, cA, degC, mAh and a count, no timestamp), each ESC refreshed
round-robin at SERVO_BLH_TRATE Hz with the ``blheli32`` telemetry model (rpm in
200 / 14 rpm steps: BLHeli serial telemetry's eRPM / 100); SERVO_OUTPUT_RAW in
PWM between MOT_PWM_MIN and MOT_PWM_MAX. ESC_STATUS, ESC_INFO and
ACTUATOR_OUTPUT_STATUS are refused as GCS_MAVLINK::set_message_interval refuses
any message without an ap_message
(libraries/GCS_MAVLink/GCS_Common.cpp): MAV_RESULT_DENIED and the STATUSTEXT
"No ap_message for mavlink id (N)".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

from rotorlink.stacks import ARDUPILOT, MAV_AUTOPILOT_ARDUPILOTMEGA, ArduCopterMode
from sitl_sim.esc_telemetry import telemetry_preset
from sitl_sim.mavlink import HomePosition
from sitl_sim.mavlink.core import ML
from sitl_sim.mavlink.fastframe import prepack
from sitl_sim.mavlink.telemetry import ESC_RATE_PARAM
from sitl_sim.personality.autopilot import (
    MASK_ACC,
    MASK_FORCE,
    MASK_POS,
    MASK_VEL,
    SEV_INFO,
    AutopilotVehicle,
    Outcome,
    ParamSpec,
)
from sitl_sim.personality.face import (
    BASE_RATES_HZ,
    PersonalityFace,
    pwm_us,
)
from sitl_sim.personality.yaw_shaping import (
    YawShapingParams,
    input_shaping_ang_vel,
    slew_yaw_max_rad_s,
)
from sitl_sim.vehicle import LANDED_IN_AIR, LANDED_ON_GROUND, LANDED_TAKEOFF, SimVehicle

__all__ = ["ARDUCOPTER_PARAMS", "ESC_RATE_ALIAS", "ArduCopterFace", "ArduCopterVehicle"]

#: ArduPilot's name for the per-ESC telemetry rate; kept equal to SIM_ESC_RATE.
ESC_RATE_ALIAS: Final = "SERVO_BLH_TRATE"

_AC = "ArduCopter"
ARDUCOPTER_PARAMS: Final = (
    ParamSpec(ESC_RATE_ALIAS, 10.0, 0.0, 500.0, "Hz", "libraries/AP_BLHeli/AP_BLHeli.cpp"),
    ParamSpec("MOT_PWM_MIN", 1000.0, 0.0, 2000.0, "PWM us", "AP_MotorsMulticopter.cpp"),
    ParamSpec("MOT_PWM_MAX", 2000.0, 0.0, 2200.0, "PWM us", "AP_MotorsMulticopter.cpp"),
    ParamSpec("GUID_TIMEOUT", 3.0, 0.1, 5.0, "s", f"{_AC}/Parameters.cpp (ParametersG2)"),
    ParamSpec("ATC_ACCEL_Y_MAX", 27000.0, 0.0, 72000.0, "cdeg/s/s", "AC_AttitudeControl.cpp"),
    ParamSpec("ATC_RATE_Y_MAX", 0.0, 0.0, 1080.0, "deg/s", "AC_AttitudeControl.cpp"),
    ParamSpec("ATC_SLEW_YAW", 6000.0, 500.0, 18000.0, "cdeg/s", "AC_AttitudeControl.cpp"),
    ParamSpec("PILOT_Y_RATE_TC", 0.0, 0.0, 1.0, "s", f"{_AC}/Parameters.cpp (command_model)"),
    ParamSpec("RTL_ALT", 1500.0, 30.0, 300000.0, "cm", f"{_AC}/Parameters.cpp"),
    ParamSpec("RTL_CLIMB_MIN", 0.0, 0.0, 3000.0, "cm", f"{_AC}/Parameters.cpp"),
    ParamSpec("RTL_CONE_SLOPE", 3.0, 0.0, 10.0, "", f"{_AC}/Parameters.cpp"),
    ParamSpec("RTL_LOIT_TIME", 5000.0, 0.0, 60000.0, "ms", f"{_AC}/Parameters.cpp"),
    ParamSpec("DISARM_DELAY", 10.0, 0.0, 127.0, "s", f"{_AC}/Parameters.cpp"),
    ParamSpec("SCHED_LOOP_RATE", 400.0, 50.0, 400.0, "Hz", f"{_AC}/Parameters.cpp"),
)

#: ModeRTL::compute_return_target: RTL_ABS_MIN_CLIMB, the least climb with the cone [m].
RTL_ABS_MIN_CLIMB_M: Final = 2.5
#: RTL_MIN_CONE_SLOPE: smaller RTL_CONE_SLOPE values disable the cone.
RTL_MIN_CONE_SLOPE: Final = 0.5

M = ArduCopterMode
#: Modes the emulator plays, and whether each may arm (Mode::allows_arming for a GCS).
_ARMABLE: Final = {
    M.STABILIZE: True,
    M.ALT_HOLD: True,
    M.GUIDED: True,
    M.LOITER: True,
    M.POSHOLD: True,
    M.RTL: False,
    M.LAND: False,
}
#: Modes whose run() drives the horizontal position controller (GUIDED flag).
_POSITION_MODES: Final = frozenset({M.GUIDED, M.LOITER, M.POSHOLD, M.RTL, M.LAND})
#: Modes with a user takeoff (Mode::has_user_takeoff; ALT_HOLD only without must_navigate).
_TAKEOFF_MODES: Final = frozenset({M.GUIDED, M.LOITER, M.POSHOLD, M.ALT_HOLD})


class ArduCopterVehicle(AutopilotVehicle):
    """ArduCopter's mode logic around one simulated vehicle.

    Parameters
    ----------
    sim
        The simulated vehicle.
    """

    def __init__(self, sim: SimVehicle) -> None:
        super().__init__(
            sim,
            ARDUCOPTER_PARAMS,
            esc_rate_hz=ARDUCOPTER_PARAMS[0].default,
            initial_mode=int(M.STABILIZE),
        )
        self._yaw_rate_mode = False  # auto_yaw in RATE mode
        self._last_setpoint_s = -math.inf

    # ------------------------------------------------------------ params
    def set_param(self, name: str, value: float) -> float:
        """Set a parameter; SERVO_BLH_TRATE and SIM_ESC_RATE are the same setting."""
        v = super().set_param(name, value)
        if name == ESC_RATE_ALIAS:
            self.sim.set_param(ESC_RATE_PARAM, v)
        elif name == ESC_RATE_PARAM:
            super().set_param(ESC_RATE_ALIAS, v)
        return v

    def _shaping(self) -> YawShapingParams:
        g = self.get_param
        return YawShapingParams(
            accel_y_max_cdeg_s2=g("ATC_ACCEL_Y_MAX"),
            rate_y_max_deg_s=g("ATC_RATE_Y_MAX"),
            slew_yaw_cdeg_s=g("ATC_SLEW_YAW"),
            rate_y_tc_s=g("PILOT_Y_RATE_TC"),
        )

    # ---------------------------------------------------------- commands
    def arm(self, arm: bool, force: bool = False) -> Outcome:
        """Arm (in an armable mode, on the ground) or disarm (on the ground unless forced)."""
        if arm and not self.armed and not _ARMABLE.get(M(self._mode), False) and not force:
            self._say(SEV_INFO, "Arm: Mode not armable")
            return Outcome(False, "Arm: Mode not armable", mav_result=ML.MAV_RESULT_FAILED)
        was_armed = self.armed
        out = self._arm(arm, force)
        if not out.accepted:
            return Outcome(False, out.reason, mav_result=ML.MAV_RESULT_FAILED)
        if arm and not was_armed:
            self._say(SEV_INFO, "Arming motors")  # AP_Arming::arm
        elif was_armed and not arm:
            self._say(SEV_INFO, "Disarming motors")
        return out

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE as the real SITL reported it: ON_GROUND, then IN_AIR (no TAKEOFF)."""
        state = self.sim.landed_state
        return LANDED_IN_AIR if state == LANDED_TAKEOFF else state

    def _on_landed(self) -> None:
        self._say(SEV_INFO, "Disarming motors")

    def takeoff(self, altitude_m: float, must_navigate: bool = True) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: Mode::do_user_takeoff (armed, landed, a takeoff mode).

        ``must_navigate`` is ``is_zero(param3)`` (GCS_MAVLINK_Copter): ALT_HOLD takes
        off only when the caller does not require horizontal navigation.
        """
        refused = Outcome(False, "Takeoff refused", mav_result=ML.MAV_RESULT_FAILED)
        if not (self.armed and self.landed_state == LANDED_ON_GROUND):
            return refused
        mode = M(self._mode)
        if mode not in _TAKEOFF_MODES or (mode is M.ALT_HOLD and must_navigate):
            return refused
        if not (math.isfinite(altitude_m) and altitude_m > 0.0):
            return refused
        self._yaw_rate_mode = False
        return self._takeoff(altitude_m)

    def land(self) -> Outcome:
        """MAV_CMD_NAV_LAND: switch to LAND."""
        return self.set_mode(int(M.LAND))

    def return_to_launch(self) -> Outcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: switch to RTL."""
        return self.set_mode(int(M.RTL))

    def set_mode(self, custom_mode: int) -> Outcome:
        """Copter::set_mode for the modes the emulator plays."""
        try:
            mode = M(int(custom_mode))
        except ValueError:
            mode = None
        if mode is None or mode not in _ARMABLE:
            # Copter::set_mode -> notify_no_such_mode for modes not built in.
            self._say(SEV_INFO, f"No such mode {int(custom_mode)}")
            return Outcome(False, "No such mode", mav_result=ML.MAV_RESULT_FAILED)
        if mode == self._mode:
            return Outcome(True)
        if mode in (M.STABILIZE, M.ALT_HOLD) and self.flying:
            # Manual modes fly on the pilot's sticks; the emulator has no RC.
            text = f"Mode change to {mode.name} failed: no pilot input"
            self._say(SEV_INFO, text)
            return Outcome(False, text, mav_result=ML.MAV_RESULT_FAILED)
        self._yaw_rate_mode = False
        self._mode = int(mode)
        if mode is M.LAND:
            self._start_land()
        elif mode is M.RTL:
            self._start_rtl(self._rtl_return_alt_m(), self.get_param("RTL_LOIT_TIME") * 1e-3)
        else:
            self._hold()  # GUIDED (pva_control_start), LOITER, POSHOLD: hold here
        return Outcome(True)

    def submit_position_target(
        self,
        type_mask: int,
        frame: int,
        xyz: tuple[float, float, float],
        yaw_rad: float,
        yaw_rate_rad_s: float,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (see the module docstring for what is honoured)."""
        if self._mode != M.GUIDED:
            return
        target = self._decode_local_ned(type_mask, frame, xyz, yaw_rad, yaw_rate_rad_s)
        pos_used = not type_mask & MASK_POS
        vel_ignored = (type_mask & MASK_VEL) == MASK_VEL
        acc_ignored = (type_mask & MASK_ACC) == MASK_ACC
        force_bad = bool(type_mask & MASK_FORCE) and not acc_ignored
        if target is None or force_bad or not (pos_used and vel_ignored and acc_ignored):
            self._yaw_rate_mode = False
            self._hold()  # mode_guided.init(true): stop
            return
        if not all(math.isfinite(v) for v in (target.north_m, target.east_m, target.down_m)):
            return
        self._last_setpoint_s = self.time_s
        self._fly_to(target.north_m, target.east_m, target.down_m)
        if math.isfinite(target.yaw_rad):
            self._yaw_rate_mode = False
            self._set_heading(target.yaw_rad)
        elif math.isfinite(target.yaw_rate_rad_s):
            self._yaw_rate_mode = True
            self._yaw_rate_cmd_rad_s = target.yaw_rate_rad_s
        else:
            self._yaw_rate_mode = False

    # -------------------------------------------------------- supervision
    def _supervise(self, dt_s: float) -> None:
        # ModeGuided::pos_control_run: "stop rotating if no updates received within timeout".
        timeout_s = max(self.get_param("GUID_TIMEOUT"), 0.1)
        if self._yaw_rate_mode and self.time_s - self._last_setpoint_s > timeout_s:
            self._yaw_rate_mode = False
            self._yaw_rate_cmd_rad_s = 0.0

    def _yaw_rate_active(self) -> bool:
        return self._yaw_rate_mode and self._mode == M.GUIDED

    def _shape_yaw_rate(self, shaped_rad_s: float, desired_rad_s: float, dt_s: float) -> float:
        p = self._shaping()
        lim = slew_yaw_max_rad_s(p)
        desired = max(-lim, min(lim, desired_rad_s))
        accel = math.radians(p.accel_y_max_cdeg_s2 * 0.01)
        out = input_shaping_ang_vel(shaped_rad_s, desired, accel, dt_s, p.rate_y_tc_s)
        return max(-lim, min(lim, out))  # ang_vel_limit

    def _preflight_disarm_s(self) -> float:
        return self.get_param("DISARM_DELAY")

    def _rtl_return_alt_m(self) -> float:
        """ModeRTL::compute_return_target's altitude above home [m]."""
        north, east, down = self.position_ned_m
        current = -down
        dist = math.hypot(north, east)
        climb_min_m = self.get_param("RTL_CLIMB_MIN") * 0.01
        target = max(self.get_param("RTL_ALT") * 0.01, current + climb_min_m)
        slope = self.get_param("RTL_CONE_SLOPE")
        if slope >= RTL_MIN_CONE_SLOPE:
            target = min(target, max(dist * slope, current + RTL_ABS_MIN_CLIMB_M))
        return max(target, current)

    @property
    def guided_yaw_rate_mode(self) -> bool:
        """auto_yaw is in RATE mode (a yaw-rate setpoint in force, not timed out)."""
        return self._yaw_rate_mode


class ArduCopterFace(PersonalityFace):
    """The MAVLink face of the ``ardupilot`` personality."""

    stack = ARDUPILOT

    def __init__(
        self,
        vehicle: ArduCopterVehicle,
        *,
        n_links: int,
        system_id: int = 1,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        home: HomePosition,
    ) -> None:
        rates = {
            **BASE_RATES_HZ,
            ML.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4: 10.0,
            ML.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
        }
        super().__init__(
            vehicle,
            n_links=n_links,
            system_id=system_id,
            signing_key=signing_key,
            signing_timestamp=signing_timestamp,
            home=home,
            rates_hz=rates,
            refused=(
                ML.MAVLINK_MSG_ID_ESC_STATUS,
                ML.MAVLINK_MSG_ID_ESC_INFO,
                ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
            ),
        )
        self.copter = vehicle
        self._builders[ML.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4] = self._esc_telemetry_1_to_4
        self._builders[ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE] = self._extended_sys_state_mc
        self._commands[ML.MAV_CMD_GET_MESSAGE_INTERVAL] = self._cmd_get_message_interval
        self._commands[ML.MAV_CMD_NAV_TAKEOFF] = self._cmd_takeoff
        # BLHeli_32 serial telemetry, as SERVO_BLH_TRATE implies: the speed comes
        # as eRPM / 100 and AP_BLHeli turns it into rpm in 200 / SERVO_BLH_POLES
        # steps (14.3 rpm with the default 14 poles; AP_BLHeli.cpp,
        # read_telemetry_packet); current and voltage in cA and cV.
        self.set_esc_telemetry_model(telemetry_preset("blheli32"))

    def _on_param_changed(self, name: str) -> None:
        if name == ESC_RATE_ALIAS:
            name = ESC_RATE_PARAM
        super()._on_param_changed(name)

    def _set_interval(self, link: int, p1: float, p2: float) -> tuple[int, str]:
        # ArduPilot schedules streams in whole milliseconds and no faster than its
        # main loop: the real SITL at SCHED_LOOP_RATE 400 accepted 333 Hz (3 ms) and
        # refused 400 Hz (2.5 ms -> 2 ms) with MAV_RESULT_DENIED.
        if math.isfinite(p2) and p2 > 0.0:
            interval_ms = int(p2 // 1000.0)
            if interval_ms * self.copter.get_param("SCHED_LOOP_RATE") < 1000.0:
                return ML.MAV_RESULT_DENIED, ""
            p2 = interval_ms * 1000.0
        return super()._set_interval(link, p1, p2)

    def _cmd_takeoff(self, link: int, params: Sequence[float]) -> tuple[int, str]:
        # param7: altitude above home [m]; param3 == 0: the mode must navigate.
        must_navigate = not (math.isfinite(params[2]) and params[2] != 0.0)
        return self._outcome(self.copter.takeoff(params[6], must_navigate))

    def _extended_sys_state_mc(self) -> Any:
        # ArduCopter reports vtol_state MAV_VTOL_STATE_MC (3) (the real SITL did).
        return prepack(ML.MAVLink_extended_sys_state_message, 3, int(self.copter.landed_state))

    def _cmd_get_message_interval(self, link: int, params: Sequence[float]) -> tuple[int, str]:
        # GCS_MAVLINK::handle_command_get_message_interval: MESSAGE_INTERVAL first, then
        # the ACK; a message without an ap_message gets interval 0 and MAV_RESULT_FAILED
        # (the real SITL: ESC_STATUS -> FAILED + MESSAGE_INTERVAL(interval_us 0)).
        msg_id = int(params[0]) if math.isfinite(params[0]) else -1
        if not 0 <= msg_id <= 0xFFFF:
            return ML.MAV_RESULT_DENIED, ""
        if msg_id not in self._builders:
            self._send(link, ML.MAVLink_message_interval_message(msg_id, 0))
            return ML.MAV_RESULT_FAILED, ""
        interval = self._schedule.interval_s(link, msg_id)
        interval_us = -1 if interval is None else round(interval * 1e6)
        self._send(link, ML.MAVLink_message_interval_message(msg_id, interval_us))
        return ML.MAV_RESULT_ACCEPTED, ""

    def _refuse_stream(self, msg_id: int) -> tuple[int, str]:
        self.send_statustext(ML.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({msg_id})")
        return ML.MAV_RESULT_DENIED, ""

    def _heartbeat_fields(self) -> tuple[int, int, int]:
        # GCS_MAVLINK_Copter::base_mode (ArduCopter/GCS_Mavlink.cpp): STABILIZE and
        # MANUAL_INPUT always, GUIDED in the position-controlled modes (the real SITL
        # set it in GUIDED even disarmed: 89), SAFETY_ARMED when armed, CUSTOM_MODE always.
        v = self.copter
        base = (
            ML.MAV_MODE_FLAG_STABILIZE_ENABLED
            | ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        )
        if v.mode in _POSITION_MODES:
            base |= ML.MAV_MODE_FLAG_GUIDED_ENABLED
        if v.armed:
            base |= ML.MAV_MODE_FLAG_SAFETY_ARMED
        # The real SITL: STANDBY disarmed and armed on the ground, ACTIVE in the air.
        status = (
            ML.MAV_STATE_ACTIVE
            if v.armed and v.landed_state != LANDED_ON_GROUND
            else (ML.MAV_STATE_STANDBY)
        )
        return MAV_AUTOPILOT_ARDUPILOTMEGA, base, status

    def motor_pwm_us(self) -> list[int]:
        """Motor PWM [us]: MOT_PWM_MIN + u (MOT_PWM_MAX - MOT_PWM_MIN); MOT_PWM_MIN disarmed."""
        lo = self.copter.get_param("MOT_PWM_MIN")
        hi = self.copter.get_param("MOT_PWM_MAX")
        return [pwm_us(u, lo, hi) for u in self.copter.actuator_outputs()]

    def _esc_telemetry_1_to_4(self) -> Any:
        rr = self._esc_rr
        if rr is None:  # SERVO_BLH_TRATE 0: every message a fresh sample
            sample = self.copter.esc_sample()
            temps = [sample.temperature_c[i] for i in range(4)]
            volts = [sample.voltage_v[i] for i in range(4)]
            amps = [sample.current_a[i] for i in range(4)]
            rpms = [sample.rpm[i] for i in range(4)]
            mah = [0.0] * 4
            counts = [0] * 4
        else:
            held = rr.readings
            temps = [r.temperature_c for r in held]
            volts = [r.voltage_v for r in held]
            amps = [r.current_a for r in held]
            rpms = [r.rpm for r in held]
            mah = [r.consumed_mah for r in held]
            counts = [r.count for r in held]
        return prepack(
            ML.MAVLink_esc_telemetry_1_to_4_message,
            [_u(t, 255) for t in temps],
            [_u(v * 100.0, 65535) for v in volts],
            [_u(a * 100.0, 65535) for a in amps],
            [_u(m, 65535) for m in mah],
            [_u(r, 65535) for r in rpms],
            [int(c) & 0xFFFF for c in counts],
        )


def _u(value: float, hi: int) -> int:
    if not math.isfinite(value):
        return 0
    return max(0, min(hi, round(value)))
