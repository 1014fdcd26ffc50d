"""The ``px4`` personality: the emulator as PX4 (main) looks over MAVLink.

HEARTBEAT.autopilot 12; custom_mode = ``main << 16 | sub << 24``
(:func:`rotorlink.stacks.px4_custom_mode`, src/modules/commander/px4_custom_mode.h);
base_mode as get_mavlink_navigation_mode (src/modules/mavlink/mavlink_main.cpp)
sets it: CUSTOM_MODE_ENABLED always, SAFETY_ARMED when armed, AUTO | GUIDED |
STABILIZE for the AUTO modes and OFFBOARD, MANUAL_INPUT | STABILIZE for POSCTL.
The vehicle boots disarmed in AUTO.LOITER.

Flown as PX4 is: MIS_TAKEOFF_ALT, arm, MAV_CMD_NAV_TAKEOFF. param7 is an AMSL
altitude; NaN, or anything below home + MIS_TAKEOFF_ALT, climbs to home +
MIS_TAKEOFF_ALT (Takeoff::set_takeoff_position, src/modules/navigator/takeoff.cpp:
"Using minimum takeoff altitude"). The takeoff command switches to AUTO.TAKEOFF
even while disarmed (Commander: VEHICLE_CMD_NAV_TAKEOFF changes the user's mode
intention); the climb starts once armed, and ends in AUTO.LOITER by itself.

OFFBOARD is a mode that can only run while the offboard signal is there:
OffboardChecks::checkAndReport (src/modules/commander/HealthAndArmingChecks/
checks/offboardCheck.cpp) reports it lost unless a setpoint came within
COM_OF_LOSS_T, and modeCheck.cpp clears OFFBOARD's can-run bit then ("No
offboard signal"); a refused mode change is answered TEMPORARILY_REJECTED.
Setpoints are SET_POSITION_TARGET_LOCAL_NED; as in mavlink_receiver.cpp each
field the type mask ignores is NaN. Position is the target; yaw, when given, the
heading; otherwise the yaw rate is a feed-forward with the heading setpoint
turning with it, limited to MPC_YAWRAUTO_MAX (the multicopter position
controller's auto yaw-rate limit, mc_pos_control_params.c) and MC_YAWRATE_MAX
(the attitude controller's rate limit, mc_att_control_params.c).

Offboard loss: COM_OF_LOSS_T after the last setpoint the signal is lost, and the
failsafe takes COM_OBL_RC_ACT (Failsafe::fromOffboardLossActParam,
src/modules/commander/failsafe/failsafe.cpp): 0..2 fall back to a manual-input
mode, which cannot run without RC (the emulator has none), so the RC-loss action
NAV_RCL_ACT = Return follows; 3 Return, 4 Land, 5 Hold. The real SITL was in
AUTO.RTL 1.5-1.6 s after the last setpoint (COM_OF_LOSS_T 1 s) and said nothing
(no STATUSTEXT): :data:`FAILSAFE_ACTION_DELAY_S` is that measured extra half second.

Telemetry: ESC_STATUS and ESC_INFO, each ESC refreshed round-robin at
SIM_ESC_RATE Hz; ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW in PWM
microseconds, 16 outputs, as pwm_out_sim (src/modules/simulation/pwm_out_sim)
gives them in the SITL: a fixed 1000..2000 us range, 900 us disarmed and unused,
no PWM_MAIN_MINn / MAXn / DISn parameters (those exist on hardware outputs),
only PWM_MAIN_FUNCn (101..104 = Motor 1..4). They are published at 125 Hz of
vehicle time (measured on the real SIH): a faster request is accepted and
reported by GET_MESSAGE_INTERVAL as asked, and arrives at 125 Hz.

Behaviour measured on the real PX4 SITL that this follows: disarmed, every known
mode is accepted (OFFBOARD too, with no setpoint; arming then needs the signal),
an unknown mode is ACCEPTED and ignored; SET_MESSAGE_INTERVAL of a message PX4
does not stream is MAV_RESULT_FAILED; after the offboard-loss failsafe
HEARTBEAT.system_status is CRITICAL.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

from rotorlink.stacks import (
    MAV_AUTOPILOT_PX4,
    PX4,
    Px4MainMode,
    Px4SubModeAuto,
    px4_custom_mode,
)
from sitl_sim.mavlink import HomePosition
from sitl_sim.mavlink.core import ML
from sitl_sim.mavlink.fastframe import prepack
from sitl_sim.personality.autopilot import (
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    AutopilotVehicle,
    Outcome,
    ParamSpec,
)
from sitl_sim.personality.face import (
    BASE_RATES_HZ,
    PersonalityFace,
    pwm_us,
)
from sitl_sim.vehicle import LANDED_IN_AIR, LANDED_ON_GROUND, SimVehicle

__all__ = [
    "AUTO_LAND",
    "AUTO_LOITER",
    "AUTO_RTL",
    "AUTO_TAKEOFF",
    "FAILSAFE_ACTION_DELAY_S",
    "OFFBOARD",
    "POSCTL",
    "PX4_PARAMS",
    "Px4Face",
    "Px4Vehicle",
]

AUTO_TAKEOFF: Final = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.TAKEOFF)
AUTO_LOITER: Final = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER)
AUTO_RTL: Final = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.RTL)
AUTO_LAND: Final = px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LAND)
OFFBOARD: Final = px4_custom_mode(Px4MainMode.OFFBOARD)
POSCTL: Final = px4_custom_mode(Px4MainMode.POSCTL)
_AUTO_MODES: Final = frozenset({AUTO_TAKEOFF, AUTO_LOITER, AUTO_RTL, AUTO_LAND})

#: Measured on the real PX4 SITL: AUTO.RTL came 1.5-1.6 s after the last
#: setpoint with COM_OF_LOSS_T = 1 s (the failsafe state machine's own latency) [s].
FAILSAFE_ACTION_DELAY_S: Final = 0.5

_CMD = "src/modules/commander/commander_params.c"
_NAV = "src/modules/navigator"
_PWM = "src/modules/simulation/pwm_out_sim/module.yaml"
PX4_PARAMS: Final = (
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0, "m", f"{_NAV}/mission_params.c"),
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", _CMD),
    ParamSpec("COM_OBL_RC_ACT", 0.0, 0.0, 5.0, "enum", _CMD),
    ParamSpec("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", _CMD),
    ParamSpec("MPC_YAWRAUTO_MAX", 60.0, 0.0, 360.0, "deg/s", "mc_pos_control_params.c"),
    ParamSpec("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "mc_att_control_params.c"),
    ParamSpec("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", f"{_NAV}/rtl_params.c"),
    ParamSpec("RTL_CONE_ANG", 45.0, 0.0, 90.0, "deg", f"{_NAV}/rtl_params.c"),
    ParamSpec("RTL_MIN_DIST", 10.0, 0.5, 100.0, "m", f"{_NAV}/rtl_params.c"),
    ParamSpec("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", f"{_NAV}/rtl_params.c"),
    ParamSpec("NAV_ACC_RAD", 10.0, 0.05, 200.0, "m", f"{_NAV}/navigator_params.c"),
    # pwm_out_sim has output functions only (Motor 1..4 = 101..104); its range is fixed.
    *(ParamSpec(f"PWM_MAIN_FUNC{i}", 100.0 + i, 0.0, 2000.0, "enum", _PWM) for i in range(1, 5)),
)
#: pwm_out_sim's fixed output range and disarmed value [us] (the real SIH: 1000..2000, 900).
PWM_MIN_US: Final = 1000.0
PWM_MAX_US: Final = 2000.0
PWM_DISARMED_US: Final = 900
#: Outputs pwm_out_sim reports (ACTUATOR_OUTPUT_STATUS.active = 16, unused ones disarmed).
N_OUTPUTS: Final = 16
#: The real SIH published actuator outputs at 125 Hz of vehicle time: faster
#: ACTUATOR_OUTPUT_STATUS / SERVO_OUTPUT_RAW requests are accepted but arrive at this rate.
OUTPUT_PUBLISH_HZ: Final = 125.0
#: SIM_ESC_RATE default of this personality [Hz].
PX4_ESC_RATE_HZ: Final = 20.0


_NAMES: Final = {
    AUTO_TAKEOFF: "Takeoff",
    AUTO_LOITER: "Hold",
    AUTO_RTL: "Return",
    AUTO_LAND: "Land",
    OFFBOARD: "Offboard",
    POSCTL: "Position",
}


class Px4Vehicle(AutopilotVehicle):
    """PX4's mode logic around one simulated vehicle.

    Parameters
    ----------
    sim
        The simulated vehicle.
    """

    def __init__(self, sim: SimVehicle) -> None:
        super().__init__(sim, PX4_PARAMS, esc_rate_hz=PX4_ESC_RATE_HZ, initial_mode=AUTO_LOITER)
        self._last_setpoint_s = -math.inf
        self._offboard_target: tuple[float, float, float] | None = None
        self._offboard_yaw = math.nan
        self._offboard_yaw_rate = math.nan
        self._signal_lost_s: float | None = None
        self._takeoff_pending = False
        self._takeoff_alt_m = 0.0
        self._failsafe = False

    # --------------------------------------------------------- signal
    def offboard_signal(self) -> bool:
        """A setpoint came within COM_OF_LOSS_T (offboardCheck.cpp ``data_is_recent``)."""
        return self.time_s < self._last_setpoint_s + self.get_param("COM_OF_LOSS_T")

    # ------------------------------------------------------- commands
    def arm(self, arm: bool, force: bool = False) -> Outcome:
        """Arm on the ground (in a mode that can run) / disarm (on the ground unless forced)."""
        if arm and not self.armed and not force:
            reason = ""
            if self._mode == POSCTL:
                reason = "No manual control input"
            elif self._mode == OFFBOARD and not self.offboard_signal():
                reason = "No offboard signal"
            if reason:
                self._say(SEV_WARNING, f"Arming denied: {reason}")
                return Outcome(False, reason, mav_result=ML.MAV_RESULT_TEMPORARILY_REJECTED)
        out = self._arm(arm, force)
        if out.accepted and not arm:
            self._failsafe = False
        if out.accepted and arm and self._takeoff_pending:
            self._begin_takeoff()
        if not out.accepted:
            return Outcome(False, out.reason, mav_result=ML.MAV_RESULT_TEMPORARILY_REJECTED)
        return out

    def takeoff(self, altitude_m: float) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: AUTO.TAKEOFF to param7 AMSL (at least home + MIS_TAKEOFF_ALT)."""
        if self.flying and self.landed_state == LANDED_IN_AIR:
            return Outcome(False, "Already flying", mav_result=ML.MAV_RESULT_TEMPORARILY_REJECTED)
        minimum_m = self.get_param("MIS_TAKEOFF_ALT")
        if math.isfinite(altitude_m):
            rel = altitude_m - self.home_amsl_m
            if rel < minimum_m - 0.1:
                self._say(SEV_CRITICAL, f"Using minimum takeoff altitude: {minimum_m:.2f} m")
            rel = max(rel, minimum_m)
        else:
            rel = minimum_m
            self._say(SEV_INFO, f"Using minimum takeoff altitude: {minimum_m:.2f} m")
        self._takeoff_alt_m = rel
        self._enter(AUTO_TAKEOFF)
        self._takeoff_pending = True
        if self.armed:
            self._begin_takeoff()
        return Outcome(True)

    def _begin_takeoff(self) -> None:
        self._takeoff_pending = False
        self._takeoff(self._takeoff_alt_m)

    def land(self) -> Outcome:
        """MAV_CMD_NAV_LAND: AUTO.LAND."""
        return self.set_mode(AUTO_LAND)

    def return_to_launch(self) -> Outcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: AUTO.RTL."""
        return self.set_mode(AUTO_RTL)

    def set_mode(self, custom_mode: int) -> Outcome:
        """A mode change as Commander allows it (TEMPORARILY_REJECTED when it cannot run)."""
        mode = int(custom_mode)
        if mode == self._mode:
            return Outcome(True)
        name = _NAMES.get(mode)
        if name is None:
            # The real SITL answered ACCEPTED to an unknown mode and stayed where it was.
            return Outcome(True)
        if not self.armed:
            # Disarmed, Commander takes any mode as the user's intention (the real SITL
            # accepted POSCTL, and OFFBOARD with no setpoint ever sent); arming checks
            # whether it can run.
            self._enter(mode)
            return Outcome(True)
        if mode == POSCTL:
            # POSCTL needs manual control input (no RC here).
            text = "Switching to Position is currently not possible"
            self._say(SEV_WARNING, text)
            return Outcome(False, text, mav_result=ML.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode == OFFBOARD and not self.offboard_signal():
            self._say(SEV_WARNING, "Switching to Offboard is currently not possible")
            self._say(SEV_WARNING, "No offboard signal")  # modeCheck.cpp's reason
            return Outcome(
                False, "No offboard signal", mav_result=ML.MAV_RESULT_TEMPORARILY_REJECTED
            )
        if mode == AUTO_TAKEOFF:
            return self.takeoff(math.nan)
        self._enter(mode)
        return Outcome(True)

    def _enter(self, mode: int) -> None:
        self._mode = mode
        self._failsafe = False
        self._takeoff_pending = False
        self._signal_lost_s = None
        if mode == AUTO_LAND:
            self._start_land()
        elif mode == AUTO_RTL:
            self._start_rtl(self._rtl_return_alt_m(), max(0.0, self.get_param("RTL_LAND_DELAY")))
        elif mode == OFFBOARD:
            self._hold()
            self._apply_offboard()
        elif mode != AUTO_TAKEOFF:
            self._hold()

    def submit_position_target(
        self,
        type_mask: int,
        frame: int,
        xyz: tuple[float, float, float],
        yaw_rad: float,
        yaw_rate_rad_s: float,
    ) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED: refreshes the offboard signal, steers in OFFBOARD."""
        target = self._decode_local_ned(type_mask, frame, xyz, yaw_rad, yaw_rate_rad_s)
        if target is None:
            return
        self._last_setpoint_s = self.time_s
        pos = (target.north_m, target.east_m, target.down_m)
        self._offboard_target = pos if all(math.isfinite(v) for v in pos) else None
        self._offboard_yaw = target.yaw_rad
        self._offboard_yaw_rate = target.yaw_rate_rad_s
        if self._mode == OFFBOARD:
            self._apply_offboard()

    def _apply_offboard(self) -> None:
        target = self._offboard_target
        if target is not None:
            if self.armed and self.landed_state == LANDED_ON_GROUND and target[2] < -0.5:
                self._takeoff(-target[2])
            self._fly_to(*target)
        if math.isfinite(self._offboard_yaw):
            self._yaw_rate_cmd_rad_s = 0.0
            self._set_heading(self._offboard_yaw)
        elif math.isfinite(self._offboard_yaw_rate):
            self._yaw_rate_cmd_rad_s = self._offboard_yaw_rate
        else:
            self._yaw_rate_cmd_rad_s = 0.0

    # ---------------------------------------------------- supervision
    def _supervise(self, dt_s: float) -> None:
        t = self.time_s
        if self._mode == AUTO_TAKEOFF and self.landed_state == LANDED_IN_AIR:
            # Navigator: takeoff done -> loiter at the takeoff point (its target kept).
            self._mode = AUTO_LOITER
        if self._mode == OFFBOARD:
            if self.offboard_signal():
                self._signal_lost_s = None
            elif self._signal_lost_s is None:
                self._signal_lost_s = t
            elif self.armed and t - self._signal_lost_s >= FAILSAFE_ACTION_DELAY_S - 1e-9:
                self._enter(self._offboard_loss_mode())
                self._failsafe = True  # system_status CRITICAL, as the real SITL showed

    def _offboard_loss_mode(self) -> int:
        """COM_OBL_RC_ACT as the failsafe resolves it without RC."""
        action = round(self.get_param("COM_OBL_RC_ACT"))
        if action == 4:
            return AUTO_LAND
        if action == 5:
            return AUTO_LOITER
        return AUTO_RTL  # 3 Return; 0..2 need RC: NAV_RCL_ACT Return takes over

    def _yaw_rate_active(self) -> bool:
        return self._mode == OFFBOARD and self._yaw_rate_cmd_rad_s != 0.0

    def _shape_yaw_rate(self, shaped_rad_s: float, desired_rad_s: float, dt_s: float) -> float:
        lim = math.radians(
            min(self.get_param("MPC_YAWRAUTO_MAX"), self.get_param("MC_YAWRATE_MAX"))
        )
        return max(-lim, min(lim, desired_rad_s))

    def _preflight_disarm_s(self) -> float:
        return self.get_param("COM_DISARM_PRFLT")

    def _rtl_return_alt_m(self) -> float:
        """RtlDirect's return altitude above home with the cone (rtl_direct.cpp) [m]."""
        north, east, down = self.position_ned_m
        current = -down
        dist = math.hypot(north, east)
        acc_rad = self.get_param("NAV_ACC_RAD")
        ret = self.get_param("RTL_RETURN_ALT")
        cone = self.get_param("RTL_CONE_ANG")
        if cone > 0.0:
            if dist <= acc_rad:
                ret = 2.0 * dist
            else:
                if dist <= self.get_param("RTL_MIN_DIST"):
                    half = math.radians(max(1.0, min(89.0, cone)))
                    ret = min(dist / math.tan(half), ret)
                ret = max(ret, 2.0 * acc_rad)
        return max(ret, current)  # never descend to return

    @property
    def failsafe(self) -> bool:
        """A failsafe action is in force (HEARTBEAT.system_status CRITICAL)."""
        return self._failsafe

    def _on_landed(self) -> None:
        self._failsafe = False


class Px4Face(PersonalityFace):
    """The MAVLink face of the ``px4`` personality."""

    stack = PX4

    def __init__(
        self,
        vehicle: Px4Vehicle,
        *,
        n_links: int,
        system_id: int = 1,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        home: HomePosition,
    ) -> None:
        rates = {
            **BASE_RATES_HZ,
            ML.MAVLINK_MSG_ID_ESC_STATUS: 10.0,
            ML.MAVLINK_MSG_ID_ESC_INFO: 1.0,
            ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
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
        )
        self.px4 = vehicle
        self._requested: dict[tuple[int, int], float | None] = {}
        self._builders[ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS] = self._actuator_output_status_pwm
        self._commands[ML.MAV_CMD_GET_MESSAGE_INTERVAL] = self._cmd_get_message_interval

    def _heartbeat_fields(self) -> tuple[int, int, int]:
        v = self.px4
        base = ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if v.mode in _AUTO_MODES or v.mode == OFFBOARD:
            base |= (
                ML.MAV_MODE_FLAG_AUTO_ENABLED
                | ML.MAV_MODE_FLAG_GUIDED_ENABLED
                | ML.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        elif v.mode == POSCTL:
            base |= ML.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | ML.MAV_MODE_FLAG_STABILIZE_ENABLED
        if v.armed:
            base |= ML.MAV_MODE_FLAG_SAFETY_ARMED
        status = ML.MAV_STATE_ACTIVE if v.armed else ML.MAV_STATE_STANDBY
        if v.failsafe:
            status = ML.MAV_STATE_CRITICAL
        return MAV_AUTOPILOT_PX4, base, status

    def motor_pwm_us(self) -> list[int]:
        """All 16 outputs [us]: motors 1000..2000 armed, 900 disarmed; unused outputs 900."""
        v = self.px4
        if v.armed:
            motors = [pwm_us(u, PWM_MIN_US, PWM_MAX_US) for u in v.actuator_outputs()]
        else:
            motors = [PWM_DISARMED_US] * len(v.actuator_outputs())
        return motors + [PWM_DISARMED_US] * (N_OUTPUTS - len(motors))

    def _actuator_output_status_pwm(self) -> Any:
        pwm = [float(x) for x in self.motor_pwm_us()]
        return prepack(
            ML.MAVLink_actuator_output_status_message,
            self._boot_us(),
            N_OUTPUTS,  # the real SITL's ``active``: the number of outputs
            pwm + [0.0] * (32 - len(pwm)),
        )

    def _refuse_stream(self, msg_id: int) -> tuple[int, str]:
        # The real SITL: ESC_TELEMETRY_1_TO_4 and unknown ids -> MAV_RESULT_FAILED.
        return ML.MAV_RESULT_FAILED, ""

    def _set_interval(self, link: int, p1: float, p2: float) -> tuple[int, str]:
        result, reason = super()._set_interval(link, p1, p2)
        msg_id = int(p1) if math.isfinite(p1) else -1
        if result == 0 and msg_id in (
            ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
            ML.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        ):
            # Accepted as asked, sent no faster than the outputs are published.
            self._requested[(link, msg_id)] = self._schedule.interval_s(link, msg_id)
            interval = self._requested[(link, msg_id)]
            if interval is not None and interval < 1.0 / OUTPUT_PUBLISH_HZ:
                self._schedule.set_interval(link, msg_id, 1.0 / OUTPUT_PUBLISH_HZ, self.time_s)
        return result, reason

    def _cmd_get_message_interval(self, link: int, params: Sequence[float]) -> tuple[int, str]:
        # The real SITL answered ACCEPTED with the interval asked for (5000 us even for
        # ESC_STATUS), and ACCEPTED with -1 for a message it does not stream.
        msg_id = int(params[0]) if math.isfinite(params[0]) else -1
        if not 0 <= msg_id <= 0xFFFF:
            return ML.MAV_RESULT_DENIED, ""
        interval = self._requested.get((link, msg_id), self._schedule.interval_s(link, msg_id))
        if msg_id not in self._builders:
            interval = None
        interval_us = -1 if interval is None else round(interval * 1e6)
        self._send(link, ML.MAVLink_message_interval_message(msg_id, interval_us))
        return 0, ""
