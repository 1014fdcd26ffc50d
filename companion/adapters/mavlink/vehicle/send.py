"""The vehicle proxy's senders: messages that need no answer (never block, never raise)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

from companion.adapters.mavlink.vehicle.state import (
    _STATUSTEXT_CHUNK,
    _log,
    _VehicleState,
)
from companion.errors import LinkError
from rotorlink.dialect import ACTUATOR_GROUP_DIAG, AUTOPILOT_COMPONENT_ID, mavlink

#: SET_POSITION_TARGET_LOCAL_NED.type_mask: position and yaw rate used, the rest ignored.
POSITION_YAW_RATE_TYPE_MASK: Final = 1528
_ID_SET_ACTUATOR_CONTROL_TARGET: Final = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET


class _Senders(_VehicleState):
    """Layer 2 of :class:`Vehicle`: the senders (need no answer, never block or raise)."""

    # -- senders -----------------------------------------------------------------------
    def _send(self, msg: Any) -> bool:
        # Senders run on every exit path of a session (zero offsets, final reports):
        # a closed link there is "not sent", not a second error.
        try:
            return self._link.send_nowait(msg)
        except LinkError:
            return False

    def send_heartbeat(self) -> bool:
        """Our HEARTBEAT (ONBOARD_CONTROLLER, autopilot INVALID, ACTIVE)."""
        msg = self._link.codec.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
        )
        return self._send(msg)

    def send_offsets(self, offsets: Sequence[float]) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET (group_mlx 3) to the vehicle: controls[i] = offsets[i].

        Returns False when nothing could be sent (no vehicle yet, link down).
        """
        if len(offsets) > 8:
            raise ValueError("at most 8 offsets")
        if self.system_id is None:
            return False
        controls = [float(v) for v in offsets] + [0.0] * (8 - len(offsets))
        fields = {
            "time_usec": int(self.uptime_s() * 1e6),
            "group_mlx": ACTUATOR_GROUP_DIAG,
            "target_system": self.system_id,
            "target_component": AUTOPILOT_COMPONENT_ID,
            "controls": controls,
        }
        # Packed without a message object (the same bytes): 60 times a second.
        try:
            return self._link.send_fields(_ID_SET_ACTUATOR_CONTROL_TARGET, fields)
        except LinkError:
            return False

    def send_position_target(
        self, x_m: float, y_m: float, z_m: float, yaw_rate_rad_s: float
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: hold (x, y, z) [m, NED] with a yaw rate [rad/s].

        type_mask 1528 = ignore velocity (8 | 16 | 32), acceleration (64 | 128 | 256)
        and yaw angle (1024): position and yaw rate used. ArduCopter GUIDED and
        PX4 OFFBOARD both take this combination. Returns False when nothing could
        be sent (no vehicle yet, link down).
        """
        if self.system_id is None:
            return False
        msg = self._link.codec.set_position_target_local_ned_encode(
            int(self.uptime_s() * 1e3) & 0xFFFFFFFF,
            self.system_id,
            AUTOPILOT_COMPONENT_ID,
            mavlink.MAV_FRAME_LOCAL_NED,
            POSITION_YAW_RATE_TYPE_MASK,
            float(x_m),
            float(y_m),
            float(z_m),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            float(yaw_rate_rad_s),
        )
        return self._send(msg)

    def send_statustext(self, severity: int, text: str) -> int:
        """STATUSTEXT; texts over 50 characters go as MAVLink 2 chunks (id, chunk_seq).

        Returns the number of frames handed to the link. While a vehicle that was
        there is gone (no heartbeat for ``vehicle_timeout_s``: a reboot, a dead radio)
        the text is held instead (the latest :data:`HELD_STATUSTEXTS`) and sent when
        its heartbeat is back: ground stations hear the companion only through the
        vehicle, and a session's report said into a dead link was lost for good.
        """
        if self.detected and not self.connected:
            self._held_texts.append((severity, text))
            _log.info("vehicle gone: STATUSTEXT held until it is back: %s", text)
            return 0
        return self._send_statustext_now(severity, text)

    def _send_held_texts(self) -> None:
        """The STATUSTEXTs held while the vehicle was gone, oldest first."""
        while self._held_texts:
            severity, text = self._held_texts.popleft()
            self._send_statustext_now(severity, text)

    def _send_statustext_now(self, severity: int, text: str) -> int:
        data = text.encode("ascii", "replace")[: _STATUSTEXT_CHUNK * 256 - 1]
        codec = self._link.codec
        if len(data) <= _STATUSTEXT_CHUNK:
            return int(self._send(codec.statustext_encode(severity, data, 0, 0)))
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        chunks = [data[i : i + _STATUSTEXT_CHUNK] for i in range(0, len(data), _STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == _STATUSTEXT_CHUNK:
            chunks.append(b"")  # a full last chunk is not terminated: end the series
        sent = 0
        for seq, chunk in enumerate(chunks):
            msg = codec.statustext_encode(severity, chunk, self._statustext_id, seq)
            sent += int(self._send(msg))
        return sent

    def send_named_float(self, name: str, value: float) -> bool:
        """NAMED_VALUE_FLOAT with time_boot_ms = our uptime (name: at most 10 ASCII chars)."""
        raw = name.encode("ascii")
        if len(raw) > 10:
            raise ValueError(f"NAMED_VALUE_FLOAT name {name!r} is longer than 10 characters")
        msg = self._link.codec.named_value_float_encode(
            int(self.uptime_s() * 1e3) & 0xFFFFFFFF, raw, float(value)
        )
        return self._send(msg)

    def send_command_ack(
        self,
        command: int,
        result: int,
        *,
        target_system: int,
        target_component: int,
        progress: int = 0,
        result_param2: int = 0,
    ) -> bool:
        """COMMAND_ACK for a command addressed to us (see :class:`CommandRequest`)."""
        msg = self._link.codec.command_ack_encode(
            command, result, progress, result_param2, target_system, target_component
        )
        return self._send(msg)
