"""The vehicle proxy's commands: COMMAND_LONG with ACK/retry, modes, parameters, streams.

Streams are requested with MAV_CMD_SET_MESSAGE_INTERVAL and supervised: one that
goes silent is requested again, with backoff; all of them after a reboot.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from typing import Any, Final

from companion.adapters.mavlink.vehicle.send import _Senders
from companion.adapters.mavlink.vehicle.state import (
    ID_ACTUATOR_OUTPUT_STATUS,
    ID_ATTITUDE,
    ID_ESC_INFO,
    ID_ESC_STATUS,
    ID_ESC_TELEMETRY_1_TO_4,
    ID_EXTENDED_SYS_STATE,
    ID_LOCAL_POSITION_NED,
    ID_SCALED_PRESSURE,
    ID_SERVO_OUTPUT_RAW,
    _PendingCommand,
    _Stream,
)
from companion.errors import LinkError, VehicleError
from rotorlink.dialect import AUTOPILOT_COMPONENT_ID, mavlink

_log = logging.getLogger("companion.mavlink.vehicle")

_SUPERVISOR_PERIOD_S: Final = 0.2
#: How long [s] to wait, after PX4's first final ACK of MAV_CMD_DO_SET_MODE, for its
#: verdict. PX4 answers a mode change twice: an ACCEPTED first, then the result of
#: Commander::handle_command (src/modules/commander/Commander.cpp: DO_SET_MODE is
#: ACCEPTED if ``_user_mode_intention.change()`` allows the mode, else
#: TEMPORARILY_REJECTED, e.g. OFFBOARD while OffboardChecks
#: (HealthAndArmingChecks/checks/offboardCheck.cpp) finds no setpoint within
#: COM_OF_LOSS_T). Measured on PX4 main SITL (SIH): both ACKs 0.1-12 ms apart,
#: "0 then 1" for an OFFBOARD request without setpoints, "0 then 0" with them. The
#: first one alone would read a refusal as a switch.
PX4_MODE_VERDICT_S: Final = 0.3


class _Commands(_Senders):
    """Layer 3 of :class:`Vehicle`: commands that wait for an answer, and the streams."""

    # -- streams -----------------------------------------------------------------------
    async def _stream_supervisor(self) -> None:
        while not await self._sleep_unless_stopped(_SUPERVISOR_PERIOD_S):
            if not self.config.request_streams or self.system_id is None or not self.connected:
                continue
            for stream in list(self._streams.values()):
                if self._stop.is_set():
                    return
                now = self._clock()
                silent = now - self._last_seen_s.get(stream.msg_id, -math.inf) > stream.silence_s
                if not silent and not stream.force:
                    stream.backoff_s = stream.silence_s
                    continue
                if now < stream.next_request_s:
                    continue
                stream.force = False
                stream.requests += 1
                stream.next_request_s = now + stream.backoff_s
                stream.backoff_s = min(stream.backoff_s * 2, self.config.stream_retry_max_s)
                try:
                    result = await self.set_message_interval(stream.msg_id, stream.rate_hz)
                except VehicleError as exc:
                    _log.debug("stream %d request: %s", stream.msg_id, exc)
                    continue
                if result != mavlink.MAV_RESULT_ACCEPTED:
                    _log.info(
                        "vehicle refused stream %d at %.0f Hz (MAV_RESULT %d)",
                        stream.msg_id,
                        stream.rate_hz,
                        result,
                    )

    def _plan_streams(self) -> None:
        cfg = self.config
        plan = {
            ID_ATTITUDE: cfg.slow_rate_hz,
            ID_LOCAL_POSITION_NED: cfg.slow_rate_hz,
            ID_EXTENDED_SYS_STATE: cfg.slow_rate_hz,
            # Every stack streams the barometer (ArduPilot: EXTRA3 group; PX4).
            ID_SCALED_PRESSURE: cfg.air_data_rate_hz,
        }
        if self.stack.name == "ardupilot":
            # ArduPilot sends neither ESC_STATUS nor ACTUATOR_OUTPUT_STATUS: its ESC data
            # is ESC_TELEMETRY_1_TO_4 (AP_ESC_Telem), its outputs SERVO_OUTPUT_RAW.
            # Rates above the main loop's (SCHED_LOOP_RATE, 400 Hz on copters) are refused.
            plan[ID_ESC_TELEMETRY_1_TO_4] = min(cfg.fast_rate_hz, 200.0)
            plan[ID_SERVO_OUTPUT_RAW] = min(cfg.fast_rate_hz, 200.0)
            plan[mavlink.MAVLINK_MSG_ID_SYSTEM_TIME] = 2.0
        else:
            plan[ID_ESC_STATUS] = cfg.fast_rate_hz
            plan[ID_ACTUATOR_OUTPUT_STATUS] = cfg.fast_rate_hz
            plan[ID_ESC_INFO] = cfg.esc_info_rate_hz
        for msg_id, rate_hz in plan.items():
            if msg_id not in self._streams:
                silence_s = max(cfg.stream_silence_s, 3.0 / rate_hz)
                self._streams[msg_id] = _Stream(msg_id, rate_hz, silence_s, silence_s)

    def _request_all_streams(self, why: str) -> None:
        _log.info("requesting vehicle streams (%s)", why)
        self._plan_streams()
        for stream in self._streams.values():
            stream.force = True
            stream.next_request_s = 0.0
            stream.backoff_s = stream.silence_s

    def _on_reboot(self, why: str) -> None:
        self.reboots += 1
        _log.warning("vehicle reboot detected (%s)", why)
        self._request_all_streams(why)

    # -- commands ----------------------------------------------------------------------
    async def command_long(
        self,
        command: int,
        *params: float,
        target_component: int = AUTOPILOT_COMPONENT_ID,
        retries: int | None = None,
        timeout_s: float | None = None,
        verdict_s: float = 0.0,
    ) -> int:
        """Send COMMAND_LONG to the vehicle and return the final MAV_RESULT.

        Retransmits up to ``retries`` times, ``timeout_s`` apart, with
        ``confirmation`` counting the retransmissions. As in MAVSDK: only an ACK
        from the command's target component for this command id (and addressed to
        us, or to nobody in particular) counts; MAV_RESULT_IN_PROGRESS stops the
        retransmissions and waits up to (remaining retries, at least 1) x
        ``timeout_s`` after each progress report; commands with the same id go out
        one at a time. Any other result (ACCEPTED, DENIED, TEMPORARILY_REJECTED,
        UNSUPPORTED, FAILED, ...) is returned. With ``verdict_s`` > 0 the vehicle
        may answer twice (PX4's DO_SET_MODE: see :data:`PX4_MODE_VERDICT_S`): after
        the first final ACK a second one is awaited up to ``verdict_s`` and, if it
        comes, is the result.

        Raises
        ------
        VehicleError
            No vehicle detected yet, no final ACK in time, or the link closed.
        """
        if len(params) > 7:
            raise ValueError("COMMAND_LONG has 7 parameters")
        if self.system_id is None:
            raise VehicleError(f"command {command}: no vehicle detected yet")
        retries = self.config.command_retries if retries is None else retries
        timeout_s = self.config.command_timeout_s if timeout_s is None else timeout_s
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        lock = self._command_locks.setdefault(command, asyncio.Lock())
        async with lock:
            pending = _PendingCommand(target_component)
            self._pending[command] = pending
            try:
                first = await self._exchange(
                    command, values, pending, target_component, retries, timeout_s
                )
                if verdict_s <= 0:
                    return first
                pending.result = None
                if not await self._wait_ack(pending, verdict_s) or pending.result is None:
                    return first
                if pending.result != first:
                    _log.info(
                        "command %d: first ACK MAV_RESULT %d, then the verdict %d",
                        command,
                        first,
                        pending.result,
                    )
                return pending.result
            finally:
                del self._pending[command]

    async def _wait_ack(self, pending: _PendingCommand, timeout_s: float) -> bool:
        pending.changed.clear()
        try:
            async with asyncio.timeout(timeout_s):
                await pending.changed.wait()
        except TimeoutError:
            return False
        if self._stop.is_set() and pending.result is None:
            raise VehicleError("vehicle proxy stopped")
        return True

    async def _exchange(
        self,
        command: int,
        values: list[float],
        pending: _PendingCommand,
        target_component: int,
        retries: int,
        timeout_s: float,
    ) -> int:
        assert self.system_id is not None
        codec = self._link.codec
        for attempt in range(retries + 1):
            msg = codec.command_long_encode(
                self.system_id, target_component, command, min(attempt, 255), *values
            )
            try:
                self._link.send_nowait(msg)
            except LinkError as exc:
                raise VehicleError(f"command {command}: link closed") from exc
            if not await self._wait_ack(pending, timeout_s):
                continue
            if pending.result is not None:
                return pending.result
            # IN_PROGRESS: the command arrived; wait for its outcome without resending.
            budget_s = max(retries - attempt, 1) * timeout_s
            while await self._wait_ack(pending, budget_s):
                if pending.result is not None:
                    return pending.result
            raise VehicleError(
                f"command {command}: in progress ({pending.progress}%), then no final ACK"
            )
        raise VehicleError(f"command {command}: no COMMAND_ACK after {retries + 1} attempts")

    async def set_mode(self, custom_mode: int) -> int:
        """MAV_CMD_DO_SET_MODE for HEARTBEAT.custom_mode ``custom_mode``, as the stack takes it.

        generic and ArduPilot: param1 = custom mode enabled, param2 = the mode;
        PX4: param2 = main mode, param3 = sub mode (Commander splits them), and the
        result is PX4's second ACK, its verdict (:data:`PX4_MODE_VERDICT_S`).
        """
        return await self.command_long(
            mavlink.MAV_CMD_DO_SET_MODE,
            *self.stack.set_mode_params(custom_mode),
            verdict_s=PX4_MODE_VERDICT_S if self.stack.name == "px4" else 0.0,
        )

    async def read_param(self, name: str, timeout_s: float = 1.0, retries: int = 2) -> float | None:
        """PARAM_REQUEST_READ ``name``; its value, or None when the vehicle has no such parameter.

        A vehicle that does not know a parameter does not answer at all
        (ArduPilot and PX4 both stay silent), so "no answer after the retries"
        means "absent"; a lossy link only costs the retries.
        """
        if self.system_id is None:
            return None
        key = name[:16]
        for _ in range(retries + 1):
            fut: asyncio.Future[float] = asyncio.get_running_loop().create_future()
            self._param_waiters.setdefault(key, []).append(fut)
            msg = self._link.codec.param_request_read_encode(
                self.system_id, AUTOPILOT_COMPONENT_ID, key.encode("ascii"), -1
            )
            self._send(msg)
            try:
                async with asyncio.timeout(timeout_s):
                    return await fut
            except TimeoutError:
                continue
            finally:
                waiters = self._param_waiters.get(key, [])
                if fut in waiters:
                    waiters.remove(fut)
        return None

    async def read_params(self, names: Sequence[str], timeout_s: float = 1.0) -> dict[str, float]:
        """The values of those of ``names`` the vehicle has (one request at a time)."""
        out: dict[str, float] = {}
        for name in names:
            value = await self.read_param(name, timeout_s=timeout_s)
            if value is not None:
                out[name] = value
        return out

    def _on_param_value(self, msg: Any, now: float) -> None:
        raw = msg.param_id
        name = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).rstrip(
            "\x00"
        )
        value = float(msg.param_value)
        self._params[name] = value
        for fut in self._param_waiters.pop(name, []):
            if not fut.done():
                fut.set_result(value)

    async def set_message_interval(self, msg_id: int, rate_hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL for one message (rate <= 0 stops it)."""
        self.stream_requests += 1
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        return await self.command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval_us
        )

    async def request_message(self, msg_id: int) -> int:
        """MAV_CMD_REQUEST_MESSAGE: ask for one instance of ``msg_id``."""
        return await self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id))
