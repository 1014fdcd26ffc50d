"""The MAVLink face shared by the ArduCopter and PX4 personalities.

A :class:`sitl_sim.mavlink.MavlinkVehicle` with a stack's vocabulary:
its HEARTBEAT, the stack's DO_SET_MODE encoding (:mod:`rotorlink.stacks`),
SET_POSITION_TARGET_LOCAL_NED intake, MAV_CMD_NAV_RETURN_TO_LAUNCH, and motor
outputs in PWM microseconds (SERVO_OUTPUT_RAW). Routing, signing, stream
scheduling, parameters and the rest are the generic face's, unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

from sitl_sim.mavlink import DEFAULT_RATES_HZ, HomePosition, MavlinkVehicle
from sitl_sim.mavlink.core import ML
from sitl_sim.mavlink.fastframe import prepack
from sitl_sim.personality.autopilot import AutopilotVehicle

__all__ = [
    "BASE_RATES_HZ",
    "PersonalityFace",
    "pwm_us",
]


def pwm_us(command: float, pwm_min_us: float, pwm_max_us: float) -> int:
    """PWM pulse [us] for a normalised command 0..1, linear between the two limits."""
    u = 0.0 if not math.isfinite(command) else max(0.0, min(1.0, command))
    return round(pwm_min_us + u * (pwm_max_us - pwm_min_us))


class PersonalityFace(MavlinkVehicle):
    """The MAVLink face of an autopilot personality (subclassed per stack).

    Parameters
    ----------
    vehicle
        The personality's vehicle.
    n_links, system_id, signing_key, signing_timestamp, home
        As :class:`sitl_sim.mavlink.MavlinkVehicle`.
    rates_hz
        The stack's default stream rates.
    refused
        Message ids the stack does not stream (SET_MESSAGE_INTERVAL refused).
    """

    def __init__(
        self,
        vehicle: AutopilotVehicle,
        *,
        n_links: int,
        system_id: int = 1,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        home: HomePosition,
        rates_hz: dict[int, float],
        refused: Sequence[int] = (),
    ) -> None:
        super().__init__(
            vehicle,
            n_links=n_links,
            system_id=system_id,
            signing_key=signing_key,
            signing_timestamp=signing_timestamp,
            home=home,
            rates_hz=rates_hz,
        )
        self.autopilot_vehicle = vehicle
        for msg_id in refused:
            self._builders.pop(msg_id, None)
        self._builders[ML.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW] = self._servo_output_raw
        self._handlers[ML.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED] = (
            self._on_set_position_target_local_ned
        )
        self._commands[ML.MAV_CMD_NAV_RETURN_TO_LAUNCH] = self._cmd_rtl
        self._builders[ML.MAVLINK_MSG_ID_SYSTEM_TIME] = self._system_time

    # -------------------------------------------------------------- per stack
    def motor_pwm_us(self) -> list[int]:
        """Each motor's output pulse now [us] (override)."""
        raise NotImplementedError

    def _heartbeat_fields(self) -> tuple[int, int, int]:
        """(autopilot, base_mode, system_status) of the HEARTBEAT (override)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ shared
    def _heartbeat(self) -> Any:
        autopilot, base_mode, status = self._heartbeat_fields()
        return prepack(
            ML.MAVLink_heartbeat_message,
            ML.MAV_TYPE_QUADROTOR,
            autopilot,
            base_mode,
            int(self.autopilot_vehicle.mode),
            status,
            3,
        )

    def _servo_output_raw(self) -> Any:
        pwm = self.motor_pwm_us()
        raw = [*pwm, *([0] * 16)][:16]
        # time_usec is uint32 in SERVO_OUTPUT_RAW: boot microseconds, wrapping.
        return prepack(ML.MAVLink_servo_output_raw_message, self._boot_us() & 0xFFFFFFFF, 0, *raw)

    def _system_time(self) -> Any:
        # Both stacks stream SYSTEM_TIME on request. This core has no wall clock:
        # time_unix_usec 0 is the message's "unknown".
        return prepack(ML.MAVLink_system_time_message, 0, self._boot_ms())

    def _on_set_position_target_local_ned(self, link: int, msg: Any) -> None:
        self.autopilot_vehicle.submit_position_target(
            int(msg.type_mask),
            int(msg.coordinate_frame),
            (float(msg.x), float(msg.y), float(msg.z)),
            float(msg.yaw),
            float(msg.yaw_rate),
        )

    def _cmd_rtl(self, link: int, params: Sequence[float]) -> tuple[int, str]:
        result, reason = self._outcome(self.autopilot_vehicle.return_to_launch())
        return result, reason


#: Rates the personalities start from: the generic face's, minus its own streams.
BASE_RATES_HZ: Final[dict[int, float]] = {
    k: v
    for k, v in DEFAULT_RATES_HZ.items()
    if k
    not in (
        ML.MAVLINK_MSG_ID_ESC_STATUS,
        ML.MAVLINK_MSG_ID_ESC_INFO,
        ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    )
}
