"""The vehicle proxy's receive path: MAVLink messages -> :mod:`companion.telemetry` reports.

It filters what is ours (the vehicle's system, its autopilot component), detects
the vehicle and its reboots, and publishes one report per message.

Time
----
Reports carry ``received_s`` (our clock) and, where the vehicle timestamps the
message, ``time_s`` = vehicle boot time. ArduPilot's ESC_TELEMETRY_1_TO_4 has no
timestamp: its ``time_s`` is the vehicle time of the latest timestamped message
before it in the stream (ATTITUDE, SERVO_OUTPUT_RAW, ESC_STATUS,
ACTUATOR_OUTPUT_STATUS, SYSTEM_TIME, LOCAL_POSITION_NED); with SERVO_OUTPUT_RAW at
the same rate the error is at most one stream period. "Just before it in the
stream" is judged by the MAVLink sequence numbers (at most
``_ARRIVAL_REF_MAX_FRAMES`` frames of the vehicle's in between), not by our
arrival times: reads are batched, and after a stall of the companion a whole
batch carries one arrival instant however much vehicle time it spans. Without
such a neighbour, a timestamped message that came within 0.1 s is used; after a
longer silence it is that message's time plus our clock's time since, and
before any timestamped message our own clock.

SERVO_OUTPUT_RAW (ArduPilot) is mapped servo N -> rotor N with PWM 1000..2000 us
-> 0..1 (ArduPilot's default SERVOn_FUNCTION = MotorN and MOT_PWM_MIN/MAX), and
its 32-bit ``time_usec`` is unwrapped.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, Final, TypeVar

from companion.adapters.mavlink.fastpath import wire_layout
from companion.adapters.mavlink.link import Link
from companion.adapters.mavlink.vehicle.commands import _Commands
from companion.adapters.mavlink.vehicle.config import VehicleConfig
from companion.adapters.mavlink.vehicle.state import (
    _STATUSTEXT_CHUNK,
    ID_ACTUATOR_OUTPUT_STATUS,
    ID_ATTITUDE,
    ID_ESC_INFO,
    ID_ESC_STATUS,
    ID_ESC_TELEMETRY_1_TO_4,
    ID_EXTENDED_SYS_STATE,
    ID_HEARTBEAT,
    ID_LOCAL_POSITION_NED,
    ID_SCALED_PRESSURE,
    ID_SERVO_OUTPUT_RAW,
)
from companion.adapters.mavlink.vehicle.subscriptions import CommandRequest
from companion.telemetry import (
    ActuatorReport,
    AirDataReport,
    AttitudeReport,
    CommandAckReport,
    EscInfoReport,
    EscReport,
    ExtendedStateReport,
    GlobalPositionReport,
    HeartbeatReport,
    PositionReport,
    StatusTextReport,
)
from rotorlink.dialect import AUTOPILOT_COMPONENT_ID, mavlink

__all__ = ["scaled_pressure_report"]

_log = logging.getLogger("companion.mavlink.vehicle")
_T = TypeVar("_T")

_INT16_MAX: Final = 32767
_MAX_PENDING_TEXTS: Final = 16
#: A boot-time step backwards larger than this is a reboot, not reordering.
_REBOOT_BACKSTEP_S: Final = 1.0
#: An untimestamped sample takes the previous timestamped message's time if that
#: came within this [local s]; otherwise it is extrapolated with our clock.
_ARRIVAL_REF_MAX_AGE_S: Final = 0.1
#: ... or, whatever our arrival times say, if the vehicle sent at most this many
#: frames from that message to this one (MAVLink ``seq``, modulo 256). We ask
#: ArduPilot for ESC_TELEMETRY_1_TO_4 and SERVO_OUTPUT_RAW at one rate, so an
#: ESC message follows a SERVO_OUTPUT_RAW with at most a few frames of the
#: slower streams between. A reordered (older) frame is about 256 "ahead" and
#: does not qualify. After an outage the counter lands within 8 of the old
#: reference by chance (8 in 256): one or two samples then keep the old time.
_ARRIVAL_REF_MAX_FRAMES: Final = 8


def _slot_builder(cls: type[_T]) -> Callable[..., _T]:
    """A constructor of the frozen, slotted dataclass ``cls`` that sets its slots through
    their descriptors: the same instance as ``cls(...)`` with the same arguments
    (positional, in field order; defaults kept) at about half the cost.

    The generated ``__init__`` of a frozen dataclass goes through
    ``object.__setattr__`` per field, which is most of what building the two
    250 Hz reports costs; the slot descriptors' setters skip that lookup. Only for
    classes without ``__post_init__`` or default factories (checked here).
    """
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    if hasattr(cls, "__post_init__") or any(
        f.default_factory is not dataclasses.MISSING or not f.init for f in fields
    ):
        raise TypeError(f"{cls.__name__}: not a plain frozen dataclass")
    namespace: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    params, body = [], []
    for k, f in enumerate(fields):
        if not f.name.isidentifier():
            raise ValueError(f"unexpected field name {f.name!r}")
        namespace[f"_set{k}"] = vars(cls)[f.name].__set__
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            namespace[f"_default{k}"] = f.default
            params.append(f"{f.name}=_default{k}")
        body.append(f"    _set{k}(o, {f.name})\n")
    source = f"def build({', '.join(params)}):\n    o = _new(_cls)\n{''.join(body)}    return o\n"
    exec(source, namespace)
    builder: Callable[..., _T] = namespace["build"]
    return builder


_esc_report: Final = _slot_builder(EscReport)
_actuator_report: Final = _slot_builder(ActuatorReport)


def _index(where: slice | int) -> int:
    if not isinstance(where, int):
        raise TypeError(f"expected a scalar field, got {where}")
    return where


def _first(where: slice | int, n: int) -> slice:
    """The first ``n`` elements of an array field (all of them if it is shorter)."""
    if not isinstance(where, slice):
        raise TypeError(f"expected an array field, got {where}")
    return slice(where.start, min(where.stop, where.start + n))


class _Decoder(_Commands):
    """Layer 4 of :class:`Vehicle`: the receive path (message -> report, filters, detection)."""

    def __init__(
        self,
        link: Link,
        config: VehicleConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(link, config, clock=clock)
        self._handlers: dict[int, Callable[[Any, float], None]] = {
            ID_ESC_STATUS: self._on_esc_status,
            ID_ACTUATOR_OUTPUT_STATUS: self._on_actuator_output_status,
            ID_ESC_INFO: self._on_esc_info,
            ID_SCALED_PRESSURE: self._on_scaled_pressure,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._on_global_position,
            ID_ATTITUDE: self._on_attitude,
            ID_LOCAL_POSITION_NED: self._on_local_position,
            ID_EXTENDED_SYS_STATE: self._on_extended_sys_state,
            ID_ESC_TELEMETRY_1_TO_4: self._on_esc_telemetry,
            mavlink.MAVLINK_MSG_ID_PARAM_VALUE: self._on_param_value,
            ID_SERVO_OUTPUT_RAW: self._on_servo_output_raw,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: self._on_system_time,
            mavlink.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
            mavlink.MAVLINK_MSG_ID_COMMAND_ACK: self._on_command_ack,
        }
        # The two 250 Hz streams also arrive as bare unpacked payloads (UDP, unsigned):
        # where their fields sit, cut to the rotor count once.
        n = self.config.rotor_count
        esc = wire_layout(ID_ESC_STATUS)
        act = wire_layout(ID_ACTUATOR_OUTPUT_STATUS)
        self._esc_at = (
            _index(esc["index"]),
            _index(esc["time_usec"]),
            _first(esc["rpm"], n),
            _first(esc["voltage"], n),
            _first(esc["current"], n),
        )
        self._act_at = (_index(act["time_usec"]), _first(act["actuator"], n))
        #: How many leading values the two receivers read (ACTUATOR_OUTPUT_STATUS:
        #: 4 of 32 actuators on a quadrotor; the rest are not even unpacked).
        self._esc_values_count = 1 + max(
            self._esc_at[0], self._esc_at[1], *(s.stop - 1 for s in self._esc_at[2:])
        )
        self._act_values_count = 1 + max(self._act_at[0], self._act_at[1].stop - 1)
        #: MAVLink ``seq`` of the message that set ``_time_ref`` (-1: unknown, e.g. a
        #: bare payload of the fast path, which carries none).
        self._time_ref_seq = -1

    # -- receive path ------------------------------------------------------------------
    def _handle(self, msg: Any) -> None:
        msg_id = msg.get_msgId()
        now = self._clock()
        src_system = msg.get_srcSystem()
        if msg_id == ID_HEARTBEAT:
            self._on_heartbeat(msg, now)
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            self._on_command_long(msg, now)
            return
        if src_system != self.system_id:
            return
        self._last_seen_s[msg_id] = now
        handler = self._handlers.get(msg_id)
        if handler is not None:
            if msg_id == mavlink.MAVLINK_MSG_ID_STATUSTEXT or msg_id == (
                mavlink.MAVLINK_MSG_ID_COMMAND_ACK
            ):
                if msg.get_srcComponent() == self._link.source_component:
                    return
            elif msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
                return
            ref = self._time_ref
            handler(msg, now)
            if self._time_ref is not ref:
                self._time_ref_seq = msg.get_seq()

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if (
            msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID
            or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID
        ):
            return
        sysid = msg.get_srcSystem()
        if self.system_id is None:
            self.system_id = sysid
            self._link.source_system = sysid
        elif sysid != self.system_id:
            return
        first = not self._detected.is_set()
        gap_s = now - self._last_heartbeat_s
        self._last_heartbeat_s = now
        self.autopilot = msg.autopilot
        self._last_seen_s[ID_HEARTBEAT] = now
        if first:
            self._detected.set()
            _log.info("vehicle detected: system %d (autopilot %d)", sysid, msg.autopilot)
            self._request_all_streams("vehicle detected")
        elif gap_s > self.config.vehicle_timeout_s:
            self._on_reboot(f"heartbeat back after {gap_s:.1f} s")
            self._send_held_texts()
        report = HeartbeatReport(
            received_s=now,
            armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=int(msg.custom_mode),
            system_status=int(msg.system_status),
            base_mode=int(msg.base_mode),
        )
        self.heartbeat = report
        self._publish(report)

    def _note_boot_time(self, time_s: float, now: float) -> None:
        if time_s < self._last_boot_s - _REBOOT_BACKSTEP_S:
            self._on_reboot(f"boot time went back {self._last_boot_s:.1f} -> {time_s:.1f} s")
        self._last_boot_s = time_s
        self._time_ref = (time_s, now)
        self._time_ref_seq = -1  # _handle records it when a whole message set this

    def _on_esc_status(self, msg: Any, now: float) -> None:
        n = self.config.rotor_count
        self._esc_status(
            now, msg.index, msg.time_usec, msg.rpm[:n], msg.voltage[:n], msg.current[:n]
        )

    def _esc_status_values(self, src_system: int, src_component: int, v: tuple[Any, ...]) -> None:
        # _handle's filters in its order, written out (this runs 250 times a second).
        now = self._clock()
        if src_system != self.system_id:
            return
        self._last_seen_s[ID_ESC_STATUS] = now
        if src_component != AUTOPILOT_COMPONENT_ID:
            return
        index, time_usec, rpm, voltage, current = self._esc_at
        self._esc_status(now, v[index], v[time_usec], v[rpm], v[voltage], v[current])

    def _esc_status(
        self,
        now: float,
        index: int,
        time_usec: int,
        rpm: Sequence[int],
        voltage: Sequence[float],
        current: Sequence[float],
    ) -> None:
        if index != 0:
            return  # ESCs 5..8: not a quadrotor's
        time_s = time_usec * 1e-6
        self._note_boot_time(time_s, now)
        self._publish(
            _esc_report(now, time_s, tuple(map(float, rpm)), tuple(voltage), tuple(current))
        )

    def _on_actuator_output_status(self, msg: Any, now: float) -> None:
        self._actuator_output(now, msg.time_usec, msg.actuator[: self.config.rotor_count])

    def _actuator_output_values(
        self, src_system: int, src_component: int, v: tuple[Any, ...]
    ) -> None:
        now = self._clock()  # _handle's filters, as above
        if src_system != self.system_id:
            return
        self._last_seen_s[ID_ACTUATOR_OUTPUT_STATUS] = now
        if src_component != AUTOPILOT_COMPONENT_ID:
            return
        time_usec, actuator = self._act_at
        self._actuator_output(now, v[time_usec], v[actuator])

    def _actuator_output(self, now: float, time_usec: int, command: Sequence[float]) -> None:
        time_s = time_usec * 1e-6
        self._note_boot_time(time_s, now)
        if self.stack.name == "px4":
            # Real PX4 fills ACTUATOR_OUTPUT_STATUS with the output driver's values:
            # PWM in microseconds (1000-2000, 900 disarmed), not 0..1 commands.
            command = [self._normalise_pwm(v) if math.isfinite(v) else math.nan for v in command]
        self._publish(_actuator_report(now, time_s, tuple(command)))

    def _on_esc_info(self, msg: Any, now: float) -> None:
        if msg.index != 0:
            return
        n = self.config.rotor_count
        valid = min(n, int(msg.count)) if msg.count else n
        temperature = tuple(
            (t * 0.01 if t != _INT16_MAX and i < valid else math.nan)
            for i, t in enumerate(msg.temperature[:n])
        )
        self._publish(
            EscInfoReport(
                received_s=now,
                time_s=msg.time_usec * 1e-6,
                temperature_c=temperature,
                failure_flags=tuple(int(f) for f in msg.failure_flags[:n]),
            )
        )

    def _on_global_position(self, msg: Any, now: float) -> None:
        self._publish(
            GlobalPositionReport(
                received_s=now,
                time_s=msg.time_boot_ms * 1e-3,
                altitude_amsl_m=msg.alt * 1e-3,
                relative_altitude_m=msg.relative_alt * 1e-3,
            )
        )

    def _on_scaled_pressure(self, msg: Any, now: float) -> None:
        self._publish(scaled_pressure_report(msg, now))

    def _on_attitude(self, msg: Any, now: float) -> None:
        time_s = msg.time_boot_ms * 1e-3
        self._note_boot_time(time_s, now)
        self._publish(
            AttitudeReport(
                received_s=now,
                time_s=time_s,
                roll_rad=msg.roll,
                pitch_rad=msg.pitch,
                yaw_rad=msg.yaw,
                rollspeed_rad_s=msg.rollspeed,
                pitchspeed_rad_s=msg.pitchspeed,
                yawspeed_rad_s=msg.yawspeed,
            )
        )

    def _on_local_position(self, msg: Any, now: float) -> None:
        time_s = msg.time_boot_ms * 1e-3
        self._time_ref = (time_s, now)
        self._publish(
            PositionReport(
                received_s=now,
                time_s=time_s,
                x_m=msg.x,
                y_m=msg.y,
                z_m=msg.z,
                vx_m_s=msg.vx,
                vy_m_s=msg.vy,
                vz_m_s=msg.vz,
            )
        )

    def _on_extended_sys_state(self, msg: Any, now: float) -> None:
        self._publish(ExtendedStateReport(received_s=now, landed_state=int(msg.landed_state)))

    def _on_system_time(self, msg: Any, now: float) -> None:
        self._time_ref = (msg.time_boot_ms * 1e-3, now)

    def _esc_arrival_time(self, now: float, seq: int = -1) -> float:
        """Vehicle time of an ESC sample that carries no timestamp (see module notes).

        The vehicle time of the timestamped message that came just before it in
        the stream: ArduPilot sends ESC_TELEMETRY and SERVO_OUTPUT_RAW from the
        same scheduler at the same rate (GCS_MAVLINK::update_send,
        libraries/GCS_MAVLink/GCS_Common.cpp), so the error is at most one
        stream period. Extrapolating with our own clock instead would add the
        receive batching's delay to the first sample of each batch (measured:
        stamps 70 ms ahead, then going backwards). For the same reason the
        neighbour is found by sequence number (``seq``, the ESC frame's): our
        arrival times of a batch read after a stall of the companion all lie
        long after the previous batch, whose last SERVO_OUTPUT_RAW is still the
        stream neighbour (measured on a loaded machine: reads 100-500 ms apart,
        and each time the first ESC samples of the batch stamped 60-250 ms late).
        """
        ref = self._time_ref
        if ref is not None:
            if 0.0 <= now - ref[1] <= _ARRIVAL_REF_MAX_AGE_S:
                return ref[0]
            ref_seq = self._time_ref_seq
            if ref_seq >= 0 and seq >= 0 and 0 < (seq - ref_seq) % 256 <= _ARRIVAL_REF_MAX_FRAMES:
                return ref[0]
        return self.vehicle_time_estimate(now)

    def _on_esc_telemetry(self, msg: Any, now: float) -> None:
        n = self.config.rotor_count
        time_s = self._esc_arrival_time(now, msg.get_seq())
        self._publish(
            EscReport(
                received_s=now,
                time_s=time_s,
                rpm=tuple(float(v) for v in msg.rpm[:n]),
                voltage_v=tuple(v * 0.01 for v in msg.voltage[:n]),
                current_a=tuple(v * 0.01 for v in msg.current[:n]),
                source="ESC_TELEMETRY_1_TO_4",
                sample_count=tuple(int(c) for c in msg.count[:n]),
            )
        )
        self._publish(
            EscInfoReport(
                received_s=now,
                time_s=time_s,
                temperature_c=tuple(float(v) for v in msg.temperature[:n]),
                failure_flags=(0,) * min(n, 4),
            )
        )

    def _on_servo_output_raw(self, msg: Any, now: float) -> None:
        if msg.port != 0:
            return
        raw_us = int(msg.time_usec)
        if raw_us < self._servo_time_last_us - (1 << 31):
            self._servo_time_wraps += 1  # the uint32 microsecond clock wrapped (71.6 min)
        self._servo_time_last_us = raw_us
        time_s = (raw_us + (self._servo_time_wraps << 32)) * 1e-6
        self._time_ref = (time_s, now)
        n = self.config.rotor_count
        command = []
        for i in range(1, n + 1):
            pwm = getattr(msg, f"servo{i}_raw", 0)
            command.append(self._normalise_pwm(pwm) if pwm else math.nan)
        self._publish(
            ActuatorReport(
                received_s=now, time_s=time_s, command=tuple(command), source="SERVO_OUTPUT_RAW"
            )
        )

    def _on_statustext(self, msg: Any, now: float) -> None:
        text = msg.text
        if msg.id == 0:
            self._publish(StatusTextReport(received_s=now, severity=int(msg.severity), text=text))
            return
        key = (msg.get_srcSystem(), msg.get_srcComponent(), int(msg.id))
        chunks = self._texts.setdefault(key, {})
        chunks[int(msg.chunk_seq)] = text
        if len(text.encode("ascii", "replace")) >= _STATUSTEXT_CHUNK:
            if len(self._texts) > _MAX_PENDING_TEXTS:
                # An unterminated series (lost last chunk) must not accumulate forever.
                del self._texts[next(iter(self._texts))]
            return
        del self._texts[key]
        full = "".join(chunks[i] for i in sorted(chunks))
        self._publish(StatusTextReport(received_s=now, severity=int(msg.severity), text=full))

    def _on_command_ack(self, msg: Any, now: float) -> None:
        link = self._link
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if (target_system and target_system != link.source_system) or (
            target_component and target_component != link.source_component
        ):
            return  # an ack for someone else that the vehicle routed to us
        pending = self._pending.get(msg.command)
        if pending is not None and pending.target_component in (0, msg.get_srcComponent()):
            if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                pending.progress = int(getattr(msg, "progress", 0))
            else:
                pending.result = int(msg.result)
            pending.changed.set()
        self._publish(
            CommandAckReport(received_s=now, command=int(msg.command), result=int(msg.result))
        )

    def _on_command_long(self, msg: Any, now: float) -> None:
        link = self._link
        if msg.target_component != link.source_component:
            return
        if msg.target_system not in (0, link.source_system):
            return
        self._publish(
            CommandRequest(
                received_s=now,
                command=int(msg.command),
                params=(
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    msg.param5,
                    msg.param6,
                    msg.param7,
                ),
                source_system=msg.get_srcSystem(),
                source_component=msg.get_srcComponent(),
                confirmation=int(msg.confirmation),
            )
        )


def scaled_pressure_report(msg: Any, received_s: float) -> AirDataReport:
    """The :class:`~companion.telemetry.AirDataReport` of a SCALED_PRESSURE message.

    ``press_abs`` [hPa] -> Pa; ``temperature`` [cdegC] -> degC. A pressure that
    is not positive and finite becomes NaN; so does the temperature then (a
    vehicle without a barometer sends zeros).
    """
    press_hpa = float(msg.press_abs)
    ok = math.isfinite(press_hpa) and press_hpa > 0.0
    return AirDataReport(
        received_s=received_s,
        time_s=msg.time_boot_ms * 1e-3,
        pressure_pa=press_hpa * 100.0 if ok else math.nan,
        temperature_c=int(msg.temperature) * 0.01 if ok else math.nan,
    )
