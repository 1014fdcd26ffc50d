"""The MAVLink face's commands: COMMAND_LONG / COMMAND_INT and legacy SET_MODE.

The commands of docs/INTERFACES.md: arm / disarm (forced with
:data:`rotorlink.dialect.FORCE_DISARM_MAGIC`), takeoff, land, DO_SET_MODE
in the stack's encoding, message intervals and requests. Every copy is ACKed on
the link it came from (the vehicle acts idempotently); a personality adds or
replaces commands in ``_commands``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from rotorlink.dialect import FORCE_DISARM_MAGIC
from rotorlink.stacks import GENERIC, Stack
from sitl_sim.mavlink.core import ML, _finite
from sitl_sim.mavlink.interface import _Outcome
from sitl_sim.mavlink.params import _Params

__all__: list[str] = []


class _Commands(_Params):
    """Command handling (the layer above :class:`sitl_sim.mavlink.params._Params`)."""

    #: The stack whose DO_SET_MODE encoding this face decodes.
    stack: Stack = GENERIC

    def _on_set_mode(self, link: int, msg: Any) -> None:
        # Legacy SET_MODE (no ACK in the protocol): honoured for old ground stations.
        if msg.base_mode & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            outcome = self._vehicle.set_mode(int(msg.custom_mode))
            if not outcome.accepted:
                self.send_statustext(
                    ML.MAV_SEVERITY_WARNING, outcome.reason or "mode change refused"
                )

    def _on_command_long(self, link: int, msg: Any) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(link, msg, int(msg.command), params)

    def _on_command_int(self, link: int, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, msg, int(msg.command), params)

    def _command(self, link: int, msg: Any, command: int, p: Sequence[float]) -> None:
        """Execute one command copy and ACK it on the link it came from."""
        follow_up: Callable[[], None] | None = None
        result = ML.MAV_RESULT_ACCEPTED
        reason = ""
        vehicle = self._vehicle
        if command in self._commands:  # a personality's own (or its variant of ours)
            result, reason = self._commands[command](link, p)
        elif command == ML.MAV_CMD_COMPONENT_ARM_DISARM:
            if not _finite(p[0]) or p[0] not in (0.0, 1.0):
                result, reason = ML.MAV_RESULT_DENIED, "arm: param1 must be 0 or 1"
            else:
                result, reason = self._outcome(
                    vehicle.arm(p[0] == 1.0, force=p[1] == FORCE_DISARM_MAGIC)
                )
        elif command == ML.MAV_CMD_NAV_TAKEOFF:
            # param7 is the climb target above home in metres; NaN asks for the
            # vehicle's default altitude.
            result, reason = self._outcome(vehicle.takeoff(p[6]))
        elif command == ML.MAV_CMD_NAV_LAND:
            result, reason = self._outcome(vehicle.land())
        elif command == ML.MAV_CMD_DO_SET_MODE:
            if not _finite(p[0], p[1]) or not int(p[0]) & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result, reason = ML.MAV_RESULT_DENIED, "set mode: only custom modes (param1=1)"
            else:
                sub = p[2] if _finite(p[2]) else 0.0
                mode = self.stack.mode_from_set_mode(p[1], sub)
                result, reason = self._outcome(vehicle.set_mode(mode))
        elif command == ML.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, reason = self._set_interval(link, p[0], p[1])
        elif command == ML.MAV_CMD_GET_MESSAGE_INTERVAL:
            if _finite(p[0]) and int(p[0]) in self._builders:
                msg_id = int(p[0])
                interval = self._schedule.interval_s(link, msg_id)
                interval_us = -1 if interval is None else round(interval * 1e6)

                def follow_up() -> None:
                    self._send(link, ML.MAVLink_message_interval_message(msg_id, interval_us))
            else:
                result = ML.MAV_RESULT_DENIED
        elif command in (ML.MAV_CMD_REQUEST_MESSAGE, ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = (
                ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                if command == ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                else (int(p[0]) if _finite(p[0]) else -1)
            )
            builder = self._builders.get(msg_id)
            if builder is None:
                result = ML.MAV_RESULT_DENIED
            else:

                def follow_up() -> None:
                    self._send(link, builder())
        else:
            result = ML.MAV_RESULT_UNSUPPORTED
        self._send(
            link,
            ML.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )
        if follow_up is not None:
            follow_up()
        said = self._emit_events()
        if reason and reason not in said:  # the vehicle may have said why itself
            self.send_statustext(ML.MAV_SEVERITY_WARNING, reason)

    @staticmethod
    def _outcome(outcome: _Outcome) -> tuple[int, str]:
        if outcome.accepted:
            return ML.MAV_RESULT_ACCEPTED, ""
        result = ML.MAV_RESULT_TEMPORARILY_REJECTED if outcome.temporary else ML.MAV_RESULT_DENIED
        forced = getattr(outcome, "mav_result", None)  # a stack's own refusal code
        if forced is not None:
            result = int(forced)
        return result, outcome.reason or "command refused"
