"""The emulator's MAVLink face, as a sans-I/O core.

:class:`MavlinkVehicle` wraps one simulated vehicle and ``n`` numbered links.
Datagrams go in with :meth:`MavlinkVehicle.receive`, simulated time moves with
:meth:`MavlinkVehicle.advance_to`, and the frames to send come out of
:meth:`MavlinkVehicle.drain` as ``(link, bytes)``. No sockets, no clock: the
adapter (:mod:`sitl_sim.emulator`) owns both, which is what lets the unit tests
drive the protocol deterministically and the benchmark measure it alone.

What it does, as an autopilot does:

- routing between links (MAVLink's routing rules: broadcast and untargeted
  messages go to every other link, targeted ones to the link their target was
  last heard on; messages for another component are forwarded, not acted on),
- telemetry streams at rates set by ``MAV_CMD_SET_MESSAGE_INTERVAL`` per link,
  scheduled in simulated time, timestamps = simulated boot time,
- the commands of docs/INTERFACES.md (every copy ACKed, the vehicle acts idempotently),
- the parameter protocol, DIAG_HOVER offset intake, companion heartbeats,
- MAVLink 2 signing: with a key, every frame out is signed and everything in
  except heartbeats and radio status must carry a valid signature.

Garbage, truncated frames, CRC errors, unknown ids and wrong targets are
counted and dropped; nothing a peer sends can raise out of :meth:`receive`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from companion.mavlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    FORCE_DISARM_MAGIC,
    UNSIGNED_ALLOWED_IDS,
    mavlink,
    new_codec,
)
from companion.mavlink.stacks import GENERIC, Stack
from sitl_sim.esc_telemetry import EscTelemetryModel
from sitl_sim.mavlink_fastframe import FAST_FRAMING, Prepacked, prepack
from sitl_sim.mavlink_streams import StreamSchedule
from sitl_sim.personality.esc import EscRoundRobin

__all__ = [
    "DEFAULT_HOME",
    "DEFAULT_RATES_HZ",
    "HomePosition",
    "LinkCounters",
    "MavlinkVehicle",
    "VehicleLike",
]

log = logging.getLogger(__name__)

ML: Any = mavlink  # the generated module is untyped; one alias keeps mypy quiet once

#: Default per-link stream rates [Hz, simulated time]. Modest: a ground station on
#: a radio does not want more; the companion raises ESC_STATUS and
#: ACTUATOR_OUTPUT_STATUS to 250 Hz on its own link.
DEFAULT_RATES_HZ: Final[dict[int, float]] = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    ML.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    ML.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    ML.MAVLINK_MSG_ID_ESC_STATUS: 10.0,
    ML.MAVLINK_MSG_ID_ESC_INFO: 1.0,
    ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
    ML.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    # The barometer (ArduPilot's EXTRA3 / SENSOR group; PX4 streams it too).
    ML.MAVLINK_MSG_ID_SCALED_PRESSURE: 2.0,
}

STATUSTEXT_CHUNK_LEN: Final = 50

# MAV_SYS_STATUS_SENSOR bits the emulator claims, all healthy: gyro, accel, mag,
# baro, GPS, angular rate / attitude / position control, motor outputs, AHRS,
# battery. Ground stations and SDKs read them as "sensors present and calibrated".
_SENSORS: Final = (
    1 | 2 | 4 | 8 | 32 | (1 << 10) | (1 << 11) | (1 << 12) | (1 << 14) | (1 << 15) | (1 << 21)
) | (1 << 25)

# MAV_PROTOCOL_CAPABILITY: PARAM_FLOAT, COMMAND_INT, SET_ACTUATOR_TARGET, MAVLINK2.
_CAPABILITIES: Final = 2 | 8 | 32 | 8192

#: Scheduler entries on this "link" are the face's own timed work (ESC polls), not sends.
INTERNAL_LINK: Final = -1
#: Internal schedule id of the round-robin ESC poll.
_ESC_POLL: Final = 0x10000
#: ESCs whose telemetry the face reports (ESC_STATUS carries four).
N_ESCS: Final = 4
ESC_RATE_PARAM: Final = "SIM_ESC_RATE"

_EARTH_RADIUS_M: Final = 6_378_137.0
_UINT16_MAX: Final = 65535
_INT16_MAX: Final = 32767


class _Outcome(Protocol):
    @property
    def accepted(self) -> bool: ...
    @property
    def reason(self) -> str: ...
    @property
    def temporary(self) -> bool: ...


class _Event(Protocol):
    @property
    def severity(self) -> int: ...
    @property
    def text(self) -> str: ...


class _EscSample(Protocol):
    @property
    def time_s(self) -> float: ...
    @property
    def rpm(self) -> tuple[float, ...]: ...
    @property
    def voltage_v(self) -> tuple[float, ...]: ...
    @property
    def current_a(self) -> tuple[float, ...]: ...
    @property
    def temperature_c(self) -> tuple[float, ...]: ...


class VehicleLike(Protocol):
    """What the MAVLink face needs of a vehicle (:class:`sitl_sim.vehicle.SimVehicle`)."""

    @property
    def time_s(self) -> float: ...
    @property
    def physics_dt_s(self) -> float: ...
    @property
    def armed(self) -> bool: ...
    @property
    def mode(self) -> int: ...
    @property
    def landed_state(self) -> int: ...
    @property
    def position_ned_m(self) -> tuple[float, float, float]: ...
    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]: ...
    @property
    def attitude_rad(self) -> tuple[float, float, float]: ...
    @property
    def body_rates_rad_s(self) -> tuple[float, float, float]: ...
    @property
    def battery_voltage_v(self) -> float: ...
    @property
    def battery_current_a(self) -> float: ...
    @property
    def battery_remaining(self) -> float: ...

    def baro_sample(self) -> tuple[float, float]: ...
    def advance(self, duration_s: float) -> None: ...
    def esc_sample(self) -> _EscSample: ...
    def actuator_outputs(self) -> tuple[float, ...]: ...
    def arm(self, arm: bool, force: bool = False) -> _Outcome: ...
    def takeoff(self, altitude_m: float) -> _Outcome: ...
    def land(self) -> _Outcome: ...
    def set_mode(self, custom_mode: int) -> _Outcome: ...
    def submit_offsets(self, offsets: Sequence[float]) -> None: ...
    def companion_heartbeat(self) -> None: ...
    def param_names(self) -> list[str]: ...
    def get_param(self, name: str) -> float: ...
    def set_param(self, name: str, value: float) -> float: ...
    def pop_events(self) -> Sequence[_Event]: ...


@dataclass(frozen=True)
class HomePosition:
    """Where the simulated vehicle boots (NED origin), WGS-84 degrees and metres AMSL."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0


DEFAULT_HOME: Final = HomePosition()


@dataclass
class LinkCounters:
    """Per-link traffic counters (what a status page or a test wants to see)."""

    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # garbage, truncated frames, CRC errors
    rx_rejected_signature: int = 0  # unsigned or wrongly signed, not allowed unsigned
    rx_unknown: int = 0  # valid frame, message id not in the dialect
    rx_errors: int = 0  # a handler failed on a decoded message (logged with traceback)
    tx_messages: int = 0
    forwarded_out: int = 0


@dataclass
class _Link:
    parser: Any
    encoder: Any
    counters: LinkCounters = field(default_factory=LinkCounters)


def _reset_parser(parser: Any) -> None:
    # A UDP datagram carries whole frames: a truncated frame must not swallow the
    # start of the next datagram, so the parser restarts at each boundary
    # (pymavlink has no public reset; these are the three fields of its state).
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = ML.HEADER_LEN_V1 + 2


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _clamp_int(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        return lo
    return max(lo, min(hi, round(value)))


class MavlinkVehicle:
    """One simulated vehicle behind ``n_links`` MAVLink links (sans-I/O).

    Parameters
    ----------
    vehicle
        The simulated vehicle; this object is the only one that advances it.
    n_links
        Number of links, numbered ``0 .. n_links - 1``.
    system_id
        MAVLink system id of the vehicle (component id is 1, AUTOPILOT1).
    signing_key
        32-byte MAVLink 2 secret key, or None for no signing.
    signing_timestamp
        Initial signing timestamp (10 us since 2015, from the wall clock: the
        adapter passes it, this core has no clock). Incoming streams whose
        timestamps are more than a minute older are rejected as replays.
    home
        Geodetic origin for GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION.
    rates_hz
        Default stream rates per message id (simulated Hz), for every link.

    Notes
    -----
    The autopilot personalities (:mod:`sitl_sim.personality`) subclass this
    face: :attr:`stack` says how MAV_CMD_DO_SET_MODE encodes a mode, and they
    replace builders, handlers and default rates after ``__init__``. With the
    vehicle's ``SIM_ESC_RATE`` > 0, ESC values are refreshed round-robin
    (:class:`sitl_sim.personality.esc.EscRoundRobin`), one ESC per poll.
    """

    #: The stack whose DO_SET_MODE encoding this face decodes.
    stack: Stack = GENERIC

    def __init__(
        self,
        vehicle: VehicleLike,
        *,
        n_links: int,
        system_id: int = 1,
        signing_key: bytes | None = None,
        signing_timestamp: int = 0,
        home: HomePosition = DEFAULT_HOME,
        rates_hz: dict[int, float] | None = None,
    ) -> None:
        if n_links < 1:
            raise ValueError("at least one link is needed")
        if not 1 <= system_id <= 255:
            raise ValueError(f"system id must be 1..255, got {system_id}")
        self._vehicle = vehicle
        self.system_id = system_id
        self.component_id = AUTOPILOT_COMPONENT_ID
        self._home = home
        self._signing_key = signing_key
        self._links: list[_Link] = []
        for index in range(n_links):
            parser = new_codec(system_id, self.component_id)
            encoder = new_codec(system_id, self.component_id)
            if signing_key is not None:
                for mav in (parser, encoder):
                    mav.signing.secret_key = signing_key
                    mav.signing.timestamp = signing_timestamp
                    mav.signing.link_id = index
                encoder.signing.sign_outgoing = True
                parser.signing.allow_unsigned_callback = _allow_unsigned
            self._links.append(_Link(parser, encoder))
        self._routes: dict[tuple[int, int], int] = {}  # (sysid, compid) -> link last heard on
        self._outbox: list[tuple[int, bytes]] = []
        self._schedule = StreamSchedule()
        self._default_rates = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        now = vehicle.time_s
        for link in range(n_links):
            for msg_id, rate in self._default_rates.items():
                if rate > 0:
                    self._schedule.set_interval(link, msg_id, 1.0 / rate, now)
        self._builders: dict[int, Callable[[], Any]] = {
            ML.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            ML.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            ML.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            ML.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            ML.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            ML.MAVLINK_MSG_ID_ESC_STATUS: self._esc_status,
            ML.MAVLINK_MSG_ID_ESC_INFO: self._esc_info,
            ML.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            ML.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            ML.MAVLINK_MSG_ID_SCALED_PRESSURE: self._scaled_pressure,
        }
        self._esc_cache: _EscSample | None = None
        self._esc_cache_time_s = math.nan
        self._esc_info_counter = 0
        self._statustext_id = 0
        self._log_counts: dict[tuple[int, str], int] = {}
        self._handlers: dict[int, Callable[[int, Any], None]] = {
            ML.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            ML.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            ML.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            ML.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            ML.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            ML.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            ML.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            ML.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            ML.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: self._on_set_actuator_control_target,
        }
        self._param_names = list(vehicle.param_names())
        self._internal: dict[int, Callable[[], None]] = {_ESC_POLL: self._esc_poll}
        #: Personalities' commands: MAV_CMD -> handler(link, params) -> (result, text).
        self._commands: dict[int, Callable[[int, Sequence[float]], tuple[int, str]]] = {}
        self._esc_rr: EscRoundRobin | None = None
        self._esc_model: EscTelemetryModel | None = None
        self._configure_esc_rate()

    # ------------------------------------------------------------------ public

    @property
    def n_links(self) -> int:
        """Number of links."""
        return len(self._links)

    @property
    def time_s(self) -> float:
        """Simulated seconds since boot."""
        return self._vehicle.time_s

    @property
    def physics_dt_s(self) -> float:
        """The vehicle's physics step [s]: simulated time moves in multiples of it."""
        return self._vehicle.physics_dt_s

    def counters(self, link: int) -> LinkCounters:
        """Traffic counters of ``link`` (live object)."""
        return self._links[link].counters

    def stream_interval_s(self, link: int, msg_id: int) -> float | None:
        """The current stream interval of ``msg_id`` on ``link`` (None when off)."""
        return self._schedule.interval_s(link, msg_id)

    def set_signing_time(self, timestamp: int) -> None:
        """Bring the signing clock up to ``timestamp`` (10 us since 2015, from the wall clock).

        Signing timestamps must track real time: outgoing ones so that peers accept
        them, the reference for incoming ones so that a frame recorded long ago is
        not accepted as the start of a new stream. They never go backwards.
        """
        if self._signing_key is None:
            return
        for state in self._links:
            for mav in (state.parser, state.encoder):
                mav.signing.timestamp = max(mav.signing.timestamp, timestamp)

    def drain(self) -> list[tuple[int, bytes]]:
        """Frames to send, as ``(link, frame)``, in order; empties the outbox."""
        out, self._outbox = self._outbox, []
        return out

    def advance_to(self, target_time_s: float, max_chunk_s: float = 0.01) -> None:
        """Advance the vehicle to ``target_time_s``, emitting every stream due on the way.

        The vehicle is stepped in whole physics steps, stopping at each stream's
        due time so that every message carries the state of its own instant.
        ``max_chunk_s`` bounds one physics call so that a long advance still
        interleaves telemetry the way a real flight controller would.
        """
        vehicle = self._vehicle
        dt = vehicle.physics_dt_s
        while True:
            now = vehicle.time_s
            self._emit_due(now)
            if now >= target_time_s - 0.5 * dt:
                return
            stop = min(target_time_s, self._schedule.next_due_s(), now + max_chunk_s)
            steps = max(1, math.ceil((stop - now) / dt - 1e-6))
            vehicle.advance(steps * dt)
            self._emit_events()

    def receive(self, link: int, datagram: bytes) -> None:
        """Take one datagram that arrived on ``link``: parse, route, act.

        Never raises on anything a peer can send.
        """
        state = self._links[link]
        counters = state.counters
        counters.rx_datagrams += 1
        parser = state.parser
        _reset_parser(parser)
        try:
            msg = parser.parse_char(datagram)
            while msg is not None:
                self._dispatch(link, msg)
                msg = parser.parse_char(b"")
        except Exception:
            # pymavlink's robust mode should not raise; if a corner of it does,
            # the link lives on and the log says where.
            counters.rx_errors += 1
            self._log_limited(link, "parser", logging.ERROR, "parser raised", exc=True)
        finally:
            _reset_parser(parser)

    def send_statustext(self, severity: int, text: str) -> None:
        """Broadcast a STATUSTEXT on every link (chunked when over 50 characters)."""
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= STATUSTEXT_CHUNK_LEN:
            self._broadcast(ML.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._statustext_id = self._statustext_id % _UINT16_MAX + 1
        chunks = [
            raw[i : i + STATUSTEXT_CHUNK_LEN] for i in range(0, len(raw), STATUSTEXT_CHUNK_LEN)
        ]
        if len(chunks[-1]) == STATUSTEXT_CHUNK_LEN:
            chunks.append(b"")  # the last chunk must carry the terminating NUL
        for seq, chunk in enumerate(chunks):
            self._broadcast(
                ML.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq)
            )

    # ------------------------------------------------------------------ output

    def _send(self, link: int, msg: Any, packed: dict[int, bytes] | None = None) -> None:
        """Queue ``msg`` for ``link`` with that link's sequence number (and signature).

        ``packed`` caches the frame of each message id for this instant: when the
        same message goes to several links, only the first pays for pymavlink's
        pack; the others get a copy with their own sequence number and CRC.
        """
        state = self._links[link]
        encoder = state.encoder
        seq = encoder.seq
        frame: bytes | None = None
        if isinstance(msg, Prepacked):
            if self._signing_key is None and FAST_FRAMING:
                frame = msg.frame(seq, self.system_id, self.component_id)
            else:
                msg = msg.message()
        if frame is None and packed is not None and self._signing_key is None and FAST_FRAMING:
            # (``msg.id`` would be wrong: BATTERY_STATUS and STATUSTEXT have an ``id`` field)
            first = packed.get(msg.get_msgId())
            if first is not None:
                frame = _with_seq(first, seq, msg.crc_extra)
        if frame is None:
            frame = msg.pack(encoder)
            if packed is not None:
                packed[msg.get_msgId()] = frame
        encoder.seq = (seq + 1) % 256
        state.counters.tx_messages += 1
        self._outbox.append((link, frame))

    def _broadcast(self, msg: Any) -> None:
        packed: dict[int, bytes] = {}
        for link in range(len(self._links)):
            self._send(link, msg, packed)

    def _emit_due(self, now: float) -> None:
        due = self._schedule.pop_due(now)
        if not due:
            return
        built: dict[int, Any] = {}
        packed: dict[int, bytes] = {}
        for link, msg_id in due:
            if link == INTERNAL_LINK:
                self._internal[msg_id]()
                continue
            msg = built.get(msg_id)
            if msg is None:
                msg = built[msg_id] = self._builders[msg_id]()
            self._send(link, msg, packed)

    def _emit_events(self) -> list[str]:
        said = []
        for event in self._vehicle.pop_events():
            self.send_statustext(event.severity, event.text)
            said.append(event.text)
        return said

    # ------------------------------------------------------------------ telemetry builders

    def _boot_ms(self) -> int:
        return int(self._vehicle.time_s * 1000.0) & 0xFFFFFFFF

    def _boot_us(self) -> int:
        return round(self._vehicle.time_s * 1e6)

    def _geodetic(self) -> tuple[int, int, int, int]:
        """(lat 1e7 deg, lon 1e7 deg, alt AMSL mm, relative alt mm): flat earth at home."""
        north, east, down = self._vehicle.position_ned_m
        home = self._home
        lat = home.lat_deg + math.degrees(north / _EARTH_RADIUS_M)
        lon = home.lon_deg + math.degrees(
            east / (_EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg)))
        )
        rel_mm = _clamp_int(-down * 1000.0, -(2**31), 2**31 - 1)
        alt_mm = _clamp_int(home.alt_amsl_m * 1000.0 - down * 1000.0, -(2**31), 2**31 - 1)
        return round(lat * 1e7), round(lon * 1e7), alt_mm, rel_mm

    def _heartbeat(self) -> Any:
        vehicle = self._vehicle
        base_mode = (
            ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | ML.MAV_MODE_FLAG_STABILIZE_ENABLED
            | ML.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if vehicle.armed:
            base_mode |= ML.MAV_MODE_FLAG_SAFETY_ARMED
        status = ML.MAV_STATE_ACTIVE if vehicle.armed else ML.MAV_STATE_STANDBY
        return ML.MAVLink_heartbeat_message(
            ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_GENERIC, base_mode, int(vehicle.mode), status, 3
        )

    def _sys_status(self) -> Any:
        vehicle = self._vehicle
        return ML.MAVLink_sys_status_message(
            _SENSORS,
            _SENSORS,
            _SENSORS,
            0,
            _clamp_int(vehicle.battery_voltage_v * 1000.0, 0, _UINT16_MAX - 1),
            _clamp_int(vehicle.battery_current_a * 100.0, -1, _INT16_MAX),
            _clamp_int(vehicle.battery_remaining * 100.0, 0, 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _gps_raw_int(self) -> Any:
        lat, lon, alt, _ = self._geodetic()
        vn, ve, _ = self._vehicle.velocity_ned_m_s
        speed = math.hypot(vn, ve)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0 if speed > 0.2 else 0.0
        return ML.MAVLink_gps_raw_int_message(
            self._boot_us(),
            3,  # GPS_FIX_TYPE_3D_FIX
            lat,
            lon,
            alt,
            80,  # eph [cm] -> HDOP 0.8
            120,
            _clamp_int(speed * 100.0, 0, _UINT16_MAX - 1),
            _clamp_int(cog * 100.0, 0, 35999),
            14,
        )

    def _attitude(self) -> Any:
        roll, pitch, yaw = self._vehicle.attitude_rad
        p, q, r = self._vehicle.body_rates_rad_s
        return ML.MAVLink_attitude_message(self._boot_ms(), roll, pitch, yaw, p, q, r)

    def _local_position_ned(self) -> Any:
        x, y, z = self._vehicle.position_ned_m
        vx, vy, vz = self._vehicle.velocity_ned_m_s
        return ML.MAVLink_local_position_ned_message(self._boot_ms(), x, y, z, vx, vy, vz)

    def _global_position_int(self) -> Any:
        lat, lon, alt, rel = self._geodetic()
        vx, vy, vz = self._vehicle.velocity_ned_m_s
        yaw_deg = math.degrees(self._vehicle.attitude_rad[2]) % 360.0
        lim = _INT16_MAX
        return ML.MAVLink_global_position_int_message(
            self._boot_ms(),
            lat,
            lon,
            alt,
            rel,
            _clamp_int(vx * 100.0, -lim, lim),
            _clamp_int(vy * 100.0, -lim, lim),
            _clamp_int(vz * 100.0, -lim, lim),
            _clamp_int(yaw_deg * 100.0, 0, 35999),
        )

    def _extended_sys_state(self) -> Any:
        # vtol_state 0 = MAV_VTOL_STATE_UNDEFINED (not a VTOL).
        return ML.MAVLink_extended_sys_state_message(0, int(self._vehicle.landed_state))

    def _battery_status(self) -> Any:
        vehicle = self._vehicle
        voltages = [_clamp_int(vehicle.battery_voltage_v * 1000.0, 0, _UINT16_MAX - 1)]
        voltages += [_UINT16_MAX] * 9
        return ML.MAVLink_battery_status_message(
            0,
            1,  # MAV_BATTERY_FUNCTION_ALL
            1,  # MAV_BATTERY_TYPE_LIPO
            _INT16_MAX,  # temperature unknown
            voltages,
            _clamp_int(vehicle.battery_current_a * 100.0, -1, _INT16_MAX),
            -1,
            -1,
            _clamp_int(vehicle.battery_remaining * 100.0, 0, 100),
        )

    def _esc_now(self, fresh: bool) -> _EscSample:
        # One noise draw per instant: two links streaming ESC_STATUS at the same
        # time see the same sample, as two ground stations behind one ESC would.
        now = self._vehicle.time_s
        cached = self._esc_cache
        if cached is None or (fresh and self._esc_cache_time_s != now):
            cached = self._esc_cache = self._vehicle.esc_sample()
            self._esc_cache_time_s = now
        return cached

    def set_esc_telemetry_model(self, model: EscTelemetryModel | None) -> None:
        """Apply an ESC telemetry model (a preset of :mod:`sitl_sim.esc_telemetry`) to the poll.

        The batch campaign's model, run one poll at a time (docs/TELEMETRY.md):
        the preset's order (round robin or all at once), mean current, slow EDT
        current frames, low-pass and wire quanta. The refresh rate stays the
        vehicle's SIM_ESC_RATE (0: every message a fresh sample, no model) and the
        stamps are the links' own. None: the default live model (round robin, mean
        current, no quanta beyond the message builders' wire formats).
        """
        self._esc_model = model
        self._configure_esc_rate()

    def _configure_esc_rate(self) -> None:
        """(Re)start the round-robin ESC poll at the vehicle's SIM_ESC_RATE (0: every sample)."""
        rate = (
            float(self._vehicle.get_param(ESC_RATE_PARAM))
            if ESC_RATE_PARAM in self._param_names
            else 0.0
        )
        now = self._vehicle.time_s
        if rate > 0.0:
            model = self._esc_model
            if model is not None:
                model = model.with_overrides(esc_rate_hz=rate)
            self._esc_rr = EscRoundRobin(N_ESCS, rate, self._vehicle.esc_sample(), model)
            self._schedule.set_interval(INTERNAL_LINK, _ESC_POLL, None, now)
            self._schedule.set_interval(INTERNAL_LINK, _ESC_POLL, self._esc_rr.poll_interval_s, now)
        else:
            self._esc_rr = None
            self._schedule.set_interval(INTERNAL_LINK, _ESC_POLL, None, now)

    def _esc_poll(self) -> None:
        if self._esc_rr is not None:
            average = getattr(self._vehicle, "esc_current_average", None)
            self._esc_rr.poll(self._vehicle.esc_sample(), average() if average else None)

    def _on_param_changed(self, name: str) -> None:
        """A parameter was set (hook; personalities extend it)."""
        if name == ESC_RATE_PARAM:
            self._configure_esc_rate()

    def _esc_status(self) -> Any:
        rr = self._esc_rr
        if rr is not None:
            held = rr.readings
            return prepack(
                ML.MAVLink_esc_status_message,
                0,
                round(rr.newest_time_s * 1e6),
                [_clamp_int(r.rpm, -(2**31), 2**31 - 1) for r in held],
                [r.voltage_v for r in held],
                [r.current_a for r in held],
            )
        sample = self._esc_now(fresh=True)
        return prepack(
            ML.MAVLink_esc_status_message,
            0,
            round(sample.time_s * 1e6),
            [_clamp_int(v, -(2**31), 2**31 - 1) for v in sample.rpm],
            [float(v) for v in sample.voltage_v],
            [float(v) for v in sample.current_a],
        )

    def _esc_info(self) -> Any:
        sample = self._esc_now(fresh=False)
        temps = (
            sample.temperature_c
            if self._esc_rr is None
            else tuple(r.temperature_c for r in self._esc_rr.readings)
        )
        self._esc_info_counter = (self._esc_info_counter + 1) % (_UINT16_MAX + 1)
        return ML.MAVLink_esc_info_message(
            0,
            self._boot_us(),
            self._esc_info_counter,
            4,
            5,  # ESC_CONNECTION_TYPE_DSHOT
            0b1111,  # all four ESCs online
            [0, 0, 0, 0],
            [0, 0, 0, 0],
            [_clamp_int(t * 100.0, -_INT16_MAX, _INT16_MAX) for t in temps],
        )

    def _actuator_output_status(self) -> Any:
        outputs = [float(u) for u in self._vehicle.actuator_outputs()]
        return prepack(
            ML.MAVLink_actuator_output_status_message,
            self._boot_us(),
            0b1111,
            outputs + [0.0] * (32 - len(outputs)),
        )

    def _scaled_pressure(self) -> Any:
        # press_abs [hPa], press_diff [hPa] (no airspeed sensor: 0), temperature
        # [cdegC], temperature_press_diff (extension, 0: not available).
        pressure_pa, temperature_c = self._vehicle.baro_sample()
        return ML.MAVLink_scaled_pressure_message(
            self._boot_ms(),
            pressure_pa * 0.01,
            0.0,
            _clamp_int(temperature_c * 100.0, -_INT16_MAX, _INT16_MAX),
            0,
        )

    def _home_position(self) -> Any:
        home = self._home
        return ML.MAVLink_home_position_message(
            round(home.lat_deg * 1e7),
            round(home.lon_deg * 1e7),
            round(home.alt_amsl_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self._boot_us(),
        )

    def _autopilot_version(self) -> Any:
        return ML.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            0x00010000 | 0xFF,  # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5349544C00000000 | self.system_id,  # "SITL" + sysid: stable per vehicle
        )

    # ------------------------------------------------------------------ input

    def _dispatch(self, link: int, msg: Any) -> None:
        counters = self._links[link].counters
        msg_id = msg.get_msgId()
        if msg_id < 0:  # MAVLink_bad_data
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason:
                counters.rx_rejected_signature += 1
                self._log_limited(
                    link, "signature", logging.WARNING, "rejected unsigned or badly signed frame"
                )
            else:
                counters.rx_bad += 1
                self._log_limited(link, "bad", logging.DEBUG, f"bad data: {reason}")
            return
        counters.rx_messages += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.system_id, self.component_id):
            return  # our own frame looped back (or an impostor): never act or forward
        self._routes[src] = link
        if isinstance(msg, ML.MAVLink_unknown):
            counters.rx_unknown += 1
            if self._signing_key is not None:
                # pymavlink checks signatures only on ids it knows: an unknown id
                # on a signed link is unauthenticated, so it is not passed on.
                return
        for_us = self._route(link, msg)
        if not for_us:
            return
        handler = self._handlers.get(msg_id)
        if handler is None:
            return
        try:
            handler(link, msg)
        except Exception:
            counters.rx_errors += 1
            self._log_limited(
                link,
                f"handler{msg_id}",
                logging.ERROR,
                f"handling {msg.get_type()} failed",
                exc=True,
            )
        self._emit_events()

    def _route(self, link: int, msg: Any) -> bool:
        """Forward ``msg`` per MAVLink routing; return whether it is also for this vehicle."""
        target_system = int(getattr(msg, "target_system", 0) or 0)
        target_component = int(getattr(msg, "target_component", 0) or 0)
        out: list[int]
        if target_system == 0:
            out = [i for i in range(len(self._links)) if i != link]
            for_us = True
        else:
            if target_component == 0:
                links = {via for (sysid, _), via in self._routes.items() if sysid == target_system}
            else:
                known = self._routes.get((target_system, target_component))
                links = set() if known is None else {known}
            out = sorted(links - {link})
            for_us = target_system == self.system_id and target_component in (0, self.component_id)
        if out:
            frame = bytes(msg.get_msgbuf())
        for i in out:
            self._outbox.append((i, frame))
            self._links[i].counters.forwarded_out += 1
        return for_us

    def _on_heartbeat(self, link: int, msg: Any) -> None:
        if (
            msg.get_srcSystem() != self.system_id
            or msg.get_srcComponent() != COMPANION_COMPONENT_ID
        ):
            return
        # Unsigned heartbeats pass a signed link (to be seen), but only a signed one
        # may keep DIAG_HOVER alive: liveness of the companion is a safety input.
        if self._signing_key is None or getattr(msg, "_signed", False):
            self._vehicle.companion_heartbeat()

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

    def _set_interval(self, link: int, p1: float, p2: float) -> tuple[int, str]:
        if not _finite(p1, p2):
            return ML.MAV_RESULT_DENIED, ""
        msg_id = int(p1)
        if msg_id not in self._builders:
            return self._refuse_stream(msg_id)
        now = self._vehicle.time_s
        if p2 == -1.0:
            self._schedule.set_interval(link, msg_id, None, now)
        elif p2 == 0.0:
            rate = self._default_rates.get(msg_id, 0.0)
            self._schedule.set_interval(link, msg_id, 1.0 / rate if rate > 0 else None, now)
        elif p2 > 0.0:
            self._schedule.set_interval(link, msg_id, p2 * 1e-6, now)
        else:
            return ML.MAV_RESULT_DENIED, ""
        return ML.MAV_RESULT_ACCEPTED, ""

    def _refuse_stream(self, msg_id: int) -> tuple[int, str]:
        """MAV_RESULT (and text) for SET_MESSAGE_INTERVAL of a message this face cannot stream."""
        return ML.MAV_RESULT_DENIED, ""

    def _on_set_actuator_control_target(self, link: int, msg: Any) -> None:
        if msg.group_mlx != ACTUATOR_GROUP_DIAG:
            return
        offsets = [float(c) for c in msg.controls[:4]]
        if not _finite(*offsets):
            self._log_limited(link, "offsets", logging.WARNING, "non-finite offsets dropped")
            return
        self._vehicle.submit_offsets(offsets)

    def _param_value(self, name: str, index: int) -> Any:
        return ML.MAVLink_param_value_message(
            name.encode("ascii"),
            float(self._vehicle.get_param(name)),
            ML.MAV_PARAM_TYPE_REAL32,
            len(self._param_names),
            index,
        )

    def _on_param_request_list(self, link: int, msg: Any) -> None:
        for index, name in enumerate(self._param_names):
            self._send(link, self._param_value(name, index))

    def _on_param_request_read(self, link: int, msg: Any) -> None:
        index = int(msg.param_index)
        if index >= 0:
            if index >= len(self._param_names):
                return
            name = self._param_names[index]
        else:
            name = _param_id(msg.param_id)
            if name not in self._param_names:
                return
            index = self._param_names.index(name)
        self._send(link, self._param_value(name, index))

    def _on_param_set(self, link: int, msg: Any) -> None:
        name = _param_id(msg.param_id)
        if name not in self._param_names:
            self.send_statustext(ML.MAV_SEVERITY_WARNING, f"unknown parameter {name[:30]}")
            return
        try:
            self._vehicle.set_param(name, float(msg.param_value))
        except (ValueError, KeyError) as exc:
            self.send_statustext(
                ML.MAV_SEVERITY_WARNING, f"{name}: {exc}"[: STATUSTEXT_CHUNK_LEN * 2]
            )
        else:
            self._on_param_changed(name)
        # Success or not, everyone learns the value now in force (the protocol's
        # way of saying "refused" is to echo the unchanged value).
        value_msg = self._param_value(name, self._param_names.index(name))
        self._broadcast(value_msg)

    def _on_timesync(self, link: int, msg: Any) -> None:
        if msg.tc1 == 0:
            self._send(
                link, ML.MAVLink_timesync_message(round(self._vehicle.time_s * 1e9), msg.ts1)
            )

    # ------------------------------------------------------------------ logging

    def _log_limited(
        self, link: int, kind: str, level: int, text: str, *, exc: bool = False
    ) -> None:
        # A flood must not become a log flood: the first few, then every 1000th.
        key = (link, kind)
        count = self._log_counts.get(key, 0) + 1
        self._log_counts[key] = count
        if count <= 3 or count % 1000 == 0:
            log.log(level, "link %d: %s (occurrence %d)", link, text, count, exc_info=exc)


_MCRF4XX: Callable[[bytes, int], int] | None = getattr(ML, "mcrf4xx", None)
_SEQ_OFFSET: Final = 4  # MAVLink 2 header: magic, len, incompat, compat, seq, ...


def _with_seq(frame: bytes, seq: int, crc_extra: int) -> bytes:
    """An unsigned MAVLink 2 ``frame`` with another sequence number (CRC recomputed)."""
    assert _MCRF4XX is not None
    out = bytearray(frame)
    out[_SEQ_OFFSET] = seq
    crc = _MCRF4XX(bytes(out[1:-2]), 0xFFFF)
    crc = _MCRF4XX(bytes((crc_extra,)), crc)
    out[-2] = crc & 0xFF
    out[-1] = crc >> 8
    return bytes(out)


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED_IDS


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).strip("\x00")
