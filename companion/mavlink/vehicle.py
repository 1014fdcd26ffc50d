"""The vehicle proxy: our side of the MAVLink conversation with the autopilot.

::

    async with open_link(url, source_system=1) as link:
        async with open_vehicle(link, VehicleConfig()) as vehicle:
            await vehicle.wait_detected(timeout_s=10)
            with vehicle.subscribe() as reports:
                async for report in reports:      # companion.telemetry reports
                    ...                           # (and CommandRequest)
            result = await vehicle.set_mode(MODE_DIAG_HOVER)   # MAV_RESULT
            vehicle.send_offsets([0.01, -0.01, 0.01, -0.01])

What it does
------------
- Sends our HEARTBEAT (ONBOARD_CONTROLLER, autopilot INVALID, component 191) every
  ``heartbeat_period_s``; from detection on with the vehicle's system id (before
  it, with ``target_system`` or the link's ``source_system``, so that a router that
  waits to hear from us starts forwarding).
- Detects the vehicle: the first HEARTBEAT from component 1 whose autopilot is not
  INVALID (or from ``target_system`` when configured); adopts its system id.
- Requests its streams with MAV_CMD_SET_MESSAGE_INTERVAL: ESC_STATUS and
  ACTUATOR_OUTPUT_STATUS at ``fast_rate_hz`` (default 200 Hz), ATTITUDE,
  LOCAL_POSITION_NED and EXTENDED_SYS_STATE at ``slow_rate_hz``, ESC_INFO at
  ``esc_info_rate_hz``, SCALED_PRESSURE (the barometer: pressure and air
  temperature, the session's air density) at ``air_data_rate_hz`` on every
  stack; for an ArduPilot vehicle also ESC_TELEMETRY_1_TO_4 and SERVO_OUTPUT_RAW.
  GLOBAL_POSITION_INT, which every stack streams by itself, is translated but
  not requested (its altitude is the air density's fallback without a barometer).
  It asks again, with backoff, for any stream that goes silent, and for all of
  them after a reboot (a heartbeat gap longer than ``vehicle_timeout_s``, or the
  vehicle's boot time going backwards).
- Translates messages into :mod:`companion.telemetry` reports and hands them to
  subscribers (bounded, drop-oldest for telemetry; acks, statustexts and incoming
  commands are never dropped for telemetry) and to registered callbacks.
- Sends commands with MAVSDK's confirmation handling (see :meth:`Vehicle.command_long`).

Time
----
Reports carry ``received_s`` (our clock) and, where the vehicle timestamps the
message, ``time_s`` = vehicle boot time. ArduPilot's ESC_TELEMETRY_1_TO_4 has no
timestamp: its ``time_s`` is the vehicle time of the latest timestamped message
before it in the stream (ATTITUDE, SERVO_OUTPUT_RAW, ESC_STATUS,
ACTUATOR_OUTPUT_STATUS, SYSTEM_TIME, LOCAL_POSITION_NED) when that one came within
0.1 s; with SERVO_OUTPUT_RAW at the same rate the error is at most one stream
period. After a longer silence it is that message's time plus our clock's time
since, and before any timestamped message our own clock.

SERVO_OUTPUT_RAW (ArduPilot) is mapped servo N -> rotor N with PWM 1000..2000 us
-> 0..1 (ArduPilot's default SERVOn_FUNCTION = MotorN and MOT_PWM_MIN/MAX), and
its 32-bit ``time_usec`` is unwrapped.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Final, TypeVar

from companion.errors import ConfigError, LinkError, VehicleError
from companion.mavlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    AUTOPILOT_COMPONENT_ID,
    mavlink,
)
from companion.mavlink.fastpath import wire_layout
from companion.mavlink.link import Link
from companion.mavlink.stacks import GENERIC, STACKS, Stack, stack_for_autopilot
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
    TelemetryReport,
)

__all__ = [
    "CommandRequest",
    "Subscription",
    "Vehicle",
    "VehicleConfig",
    "VehicleReport",
    "open_vehicle",
    "scaled_pressure_report",
]

_log = logging.getLogger(__name__)
_R = TypeVar("_R")

_INT16_MAX: Final = 32767
_STATUSTEXT_CHUNK: Final = 50
_MAX_PENDING_TEXTS: Final = 16
#: A boot-time step backwards larger than this is a reboot, not reordering.
_REBOOT_BACKSTEP_S: Final = 1.0
_SUPERVISOR_PERIOD_S: Final = 0.2
#: An untimestamped sample takes the previous timestamped message's time if that
#: came within this [local s]; otherwise it is extrapolated with our clock.
_ARRIVAL_REF_MAX_AGE_S: Final = 0.1

ID_HEARTBEAT: Final = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ID_ESC_STATUS: Final = mavlink.MAVLINK_MSG_ID_ESC_STATUS
ID_ESC_INFO: Final = mavlink.MAVLINK_MSG_ID_ESC_INFO
ID_ACTUATOR_OUTPUT_STATUS: Final = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
ID_ATTITUDE: Final = mavlink.MAVLINK_MSG_ID_ATTITUDE
ID_LOCAL_POSITION_NED: Final = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ID_EXTENDED_SYS_STATE: Final = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ID_ESC_TELEMETRY_1_TO_4: Final = mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4
ID_SERVO_OUTPUT_RAW: Final = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
ID_SCALED_PRESSURE: Final = mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE
#: SET_POSITION_TARGET_LOCAL_NED.type_mask: position and yaw rate used, the rest ignored.
POSITION_YAW_RATE_TYPE_MASK: Final = 1528


@dataclass(frozen=True, slots=True)
class CommandRequest:
    """A COMMAND_LONG addressed to us (e.g. MAV_CMD_USER_1 from a ground station).

    Answer it with :meth:`Vehicle.send_command_ack` (every copy: a retry carries a
    higher ``confirmation``).
    """

    received_s: float
    command: int
    params: tuple[float, ...]
    source_system: int
    source_component: int
    confirmation: int = 0


VehicleReport = TelemetryReport | CommandRequest

#: Reports a slow consumer must still get: they are rare and each one matters.
_KEEP: Final = (CommandAckReport, CommandRequest, StatusTextReport)


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """How the proxy talks to the vehicle. Rates in Hz, times in seconds."""

    target_system: int | None = None
    """The vehicle's system id; None: adopt the first autopilot heartbeat's."""
    rotor_count: int = 4
    fast_rate_hz: float = 200.0
    """ESC_STATUS and ACTUATOR_OUTPUT_STATUS (>= 100 Hz for the lock-in)."""
    slow_rate_hz: float = 20.0
    """ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE."""
    esc_info_rate_hz: float = 5.0
    air_data_rate_hz: float = 2.0
    """SCALED_PRESSURE (pressure and air temperature)."""
    heartbeat_period_s: float = 1.0
    vehicle_timeout_s: float = 3.0
    """No vehicle heartbeat for this long: disconnected (and a reboot on return)."""
    stream_silence_s: float = 1.0
    """A requested stream silent for this long (or 3 periods) is requested again."""
    stream_retry_max_s: float = 30.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    subscriber_queue: int = 4096
    request_streams: bool = True
    autopilot: str = "auto"
    """``auto`` (from HEARTBEAT.autopilot), ``generic``, ``ardupilot`` or ``px4``."""
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    """Motor PWM range that maps SERVO_OUTPUT_RAW (and PX4's ACTUATOR_OUTPUT_STATUS,
    which carries PWM on real PX4) to 0..1; the service reads the vehicle's own
    (ArduPilot MOT_PWM_MIN / MOT_PWM_MAX, PX4 PWM_MAIN_MINn / PWM_MAIN_MAXn)."""

    def __post_init__(self) -> None:
        if self.autopilot != "auto" and self.autopilot not in STACKS:
            raise ConfigError(
                f"autopilot must be auto or one of {', '.join(STACKS)}, got {self.autopilot!r}"
            )
        if not 0 <= self.pwm_min_us < self.pwm_max_us:
            raise ConfigError(
                f"pwm range must satisfy 0 <= min < max, got {self.pwm_min_us}..{self.pwm_max_us}"
            )
        if not 1 <= self.rotor_count <= 8:
            raise ConfigError(f"rotor_count must be 1..8, got {self.rotor_count}")
        for name in ("fast_rate_hz", "slow_rate_hz", "esc_info_rate_hz", "air_data_rate_hz"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0")
        for name in (
            "heartbeat_period_s",
            "vehicle_timeout_s",
            "stream_silence_s",
            "stream_retry_max_s",
            "command_timeout_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0")
        if self.command_retries < 0 or self.subscriber_queue < 1:
            raise ConfigError("command_retries must be >= 0 and subscriber_queue >= 1")


def _index(where: slice | int) -> int:
    if not isinstance(where, int):
        raise TypeError(f"expected a scalar field, got {where}")
    return where


def _first(where: slice | int, n: int) -> slice:
    """The first ``n`` elements of an array field (all of them if it is shorter)."""
    if not isinstance(where, slice):
        raise TypeError(f"expected an array field, got {where}")
    return slice(where.start, min(where.stop, where.start + n))


class Subscription:
    """A bounded stream of reports for one consumer.

    When full, the oldest *telemetry* report is dropped (the newest state is what
    matters); acks, statustexts and incoming commands are kept (up to a hard cap
    far above anything a working link produces).
    """

    def __init__(
        self,
        maxsize: int,
        kinds: tuple[type, ...] | None,
        on_close: Callable[[Subscription], None],
        on_push: Callable[[], None] | None = None,
    ) -> None:
        self._items: deque[VehicleReport] = deque()
        self._maxsize = maxsize
        self._hard_cap = maxsize + 1024
        self._kinds = kinds
        self._wakeup = asyncio.Event()
        self._on_push = on_push
        self._closed = False
        self._on_close = on_close
        self._last_drain_s = -math.inf
        self.dropped = 0

    def _push(self, report: VehicleReport) -> None:
        if self._closed or (self._kinds is not None and not isinstance(report, self._kinds)):
            return
        items = self._items
        if len(items) >= self._maxsize and not self._drop_oldest_telemetry():
            if not isinstance(report, _KEEP):
                self.dropped += 1
                return
            if len(items) >= self._hard_cap:
                items.popleft()
                self.dropped += 1
        items.append(report)
        self._wakeup.set()
        if self._on_push is not None:
            self._on_push()

    def _drop_oldest_telemetry(self) -> bool:
        items = self._items
        if items and not isinstance(items[0], _KEEP):
            items.popleft()
            self.dropped += 1
            return True
        for i, item in enumerate(items):
            if not isinstance(item, _KEEP):
                del items[i]
                self.dropped += 1
                return True
        return False

    def get_nowait(self) -> VehicleReport | None:
        """The next report, or None if none is queued."""
        return self._items.popleft() if self._items else None

    def take_all(self) -> list[VehicleReport]:
        """Everything queued now, oldest first (possibly nothing); never waits."""
        out = list(self._items)
        self._items.clear()
        return out

    async def get(self) -> VehicleReport:
        """The next report.

        Raises
        ------
        LinkError
            The subscription (or the vehicle proxy) was closed and nothing is left.
        """
        if not self._items:
            await self.get_first()
        return self._items.popleft()

    async def drain(self, min_interval_s: float = 0.0) -> list[VehicleReport]:
        """Wait for at least one report, then return everything queued.

        With ``min_interval_s`` > 0 it also waits until that long has passed since
        the previous drain, so a consumer that works in ticks (say 100 Hz) wakes once
        per tick instead of once per datagram: at 500 msg/s that is most of the
        CPU an asyncio consumer costs.

        Raises
        ------
        LinkError
            Closed and nothing left.
        """
        if min_interval_s > 0:
            loop = asyncio.get_running_loop()
            wait_s = self._last_drain_s + min_interval_s - loop.time()
            if wait_s > 0:
                await asyncio.sleep(wait_s)
            self._last_drain_s = loop.time()
        if not self._items:
            await self.get_first()
        return self.take_all()

    async def get_first(self) -> None:
        """Wait until a report is queued (without taking it)."""
        while not self._items:
            if self._closed:
                raise LinkError("subscription closed")
            self._wakeup.clear()
            await self._wakeup.wait()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop receiving; queued reports can still be read."""
        if not self._closed:
            self._closed = True
            self._wakeup.set()
            self._on_close(self)

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> VehicleReport:
        try:
            return await self.get()
        except LinkError:
            raise StopAsyncIteration from None

    def __enter__(self) -> Subscription:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(slots=True)
class _Stream:
    msg_id: int
    rate_hz: float
    silence_s: float
    backoff_s: float
    next_request_s: float = 0.0
    force: bool = True
    requests: int = 0


@dataclass(slots=True)
class _PendingCommand:
    target_component: int
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    result: int | None = None
    progress: int | None = None


class Vehicle:
    """Proxy of one vehicle over a :class:`~companion.mavlink.link.Link`.

    Run it with :func:`open_vehicle` (or ``await vehicle.run()`` inside your own
    TaskGroup). ``clock`` is the monotonic clock stamped into ``received_s``.
    """

    def __init__(
        self,
        link: Link,
        config: VehicleConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._link = link
        self.config = config if config is not None else VehicleConfig()
        self._clock = clock
        self._t0_s = clock()
        self.system_id: int | None = self.config.target_system
        if self.system_id is not None:
            link.source_system = self.system_id
        self.autopilot: int | None = None
        self.heartbeat: HeartbeatReport | None = None
        self.reboots = 0
        self.stream_requests = 0
        self._last_heartbeat_s = -math.inf
        self._detected = asyncio.Event()
        self._stop = asyncio.Event()
        self._subs: list[Subscription] = []
        self._listeners: list[Callable[[VehicleReport], None]] = []
        self._latest: dict[type, VehicleReport] = {}
        self._pending: dict[int, _PendingCommand] = {}
        self._command_locks: dict[int, asyncio.Lock] = {}
        self._streams: dict[int, _Stream] = {}
        self._last_seen_s: dict[int, float] = {}
        self._last_boot_s = -math.inf
        self._time_ref: tuple[float, float] | None = None
        self._servo_time_last_us = -1
        self._servo_time_wraps = 0
        self._pwm_range = (self.config.pwm_min_us, self.config.pwm_max_us)
        self._params: dict[str, float] = {}
        self._param_waiters: dict[str, list[asyncio.Future[float]]] = {}
        self._texts: dict[tuple[int, int, int], dict[int, str]] = {}
        self._statustext_id = 0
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

    # -- state -------------------------------------------------------------------------
    @property
    def link(self) -> Link:
        return self._link

    @property
    def detected(self) -> bool:
        return self._detected.is_set()

    @property
    def connected(self) -> bool:
        """A vehicle heartbeat arrived within ``vehicle_timeout_s``."""
        return self._clock() - self._last_heartbeat_s <= self.config.vehicle_timeout_s

    @property
    def last_heartbeat_s(self) -> float:
        """Our clock at the latest vehicle heartbeat (-inf before the first)."""
        return self._last_heartbeat_s

    async def wait_detected(self, timeout_s: float | None = None) -> int:
        """Wait for the vehicle's first heartbeat; return its system id.

        Raises
        ------
        VehicleError
            No vehicle within ``timeout_s``.
        """
        try:
            async with asyncio.timeout(timeout_s):
                await self._detected.wait()
        except TimeoutError as exc:
            raise VehicleError(f"no vehicle heartbeat within {timeout_s} s") from exc
        assert self.system_id is not None
        return self.system_id

    @property
    def stack(self) -> Stack:
        """The vehicle's stack: the configured one, else from HEARTBEAT.autopilot."""
        if self.config.autopilot != "auto":
            return STACKS[self.config.autopilot]
        if self.autopilot is None:
            return GENERIC
        return stack_for_autopilot(self.autopilot)

    def set_pwm_range(self, min_us: float, max_us: float) -> None:
        """Map motor PWM [us] ``min_us..max_us`` to 0..1 from now on (the vehicle's own range)."""
        if not (math.isfinite(min_us) and math.isfinite(max_us) and 0 <= min_us < max_us):
            raise ValueError(f"invalid PWM range {min_us}..{max_us}")
        self._pwm_range = (float(min_us), float(max_us))

    def _normalise_pwm(self, pwm_us: float) -> float:
        lo, hi = self._pwm_range
        return min(1.0, max(0.0, (pwm_us - lo) / (hi - lo)))

    def latest(self, kind: type[_R]) -> _R | None:
        """The newest report of a type (e.g. ``latest(EscReport)``), or None."""
        report = self._latest.get(kind)
        return report if isinstance(report, kind) else None

    def stream_age_s(self, msg_id: int) -> float:
        """Seconds since a message id was last received from the vehicle (inf: never)."""
        return self._clock() - self._last_seen_s.get(msg_id, -math.inf)

    def vehicle_time_estimate(self, received_s: float | None = None) -> float:
        """Vehicle boot time [s] at our clock ``received_s`` (default: now); see module notes."""
        now = self._clock() if received_s is None else received_s
        if self._time_ref is None:
            return now - self._t0_s
        vehicle_s, at_s = self._time_ref
        return vehicle_s + (now - at_s)

    def uptime_s(self) -> float:
        """Our time since this proxy was made (NAMED_VALUE_FLOAT time_boot_ms etc.)."""
        return self._clock() - self._t0_s

    # -- subscriptions -----------------------------------------------------------------
    def subscribe(
        self,
        *,
        kinds: tuple[type, ...] | None = None,
        maxsize: int | None = None,
        on_push: Callable[[], None] | None = None,
    ) -> Subscription:
        """A new bounded report stream (all kinds, or only ``kinds``).

        ``on_push``: called (synchronously, on the receive path) after each report is
        queued, for a consumer that waits on several wake-up sources at once.
        """
        sub = Subscription(
            maxsize if maxsize is not None else self.config.subscriber_queue,
            kinds,
            self._subs.remove,
            on_push,
        )
        self._subs.append(sub)
        return sub

    @property
    def pollable(self) -> bool:
        """True when the link can be read on demand (:meth:`poll`)."""
        return self._link.pollable

    def poll(self, next_poll_s: float | None = None) -> int:
        """Read the link now (see :meth:`companion.mavlink.link.Link.poll`): its reports
        reach subscriptions before this returns. Returns the message count."""
        return self._link.poll(next_poll_s)

    def add_listener(self, callback: Callable[[VehicleReport], None]) -> Callable[[], None]:
        """Call ``callback(report)`` synchronously for every report; returns an unsubscriber.

        The callback runs on the receive path: it must be quick and must not block.
        Exceptions it raises are logged and otherwise ignored.
        """
        self._listeners.append(callback)
        return lambda: self._listeners.remove(callback)

    def _publish(self, report: VehicleReport) -> None:
        self._latest[type(report)] = report
        for sub in self._subs:
            sub._push(report)
        for callback in self._listeners:
            try:
                callback(report)
            except Exception:
                _log.exception("vehicle report listener failed")

    # -- life cycle --------------------------------------------------------------------
    async def run(self) -> None:
        """Receive, heartbeat and supervise streams until the link closes or we are cancelled."""
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeat_loop(), name="vehicle heartbeat")
                tg.create_task(self._stream_supervisor(), name="vehicle streams")
                try:
                    await self._receive_loop()
                finally:
                    self._stop.set()
        finally:
            self._shutdown()

    def _shutdown(self) -> None:
        for pending in self._pending.values():
            pending.changed.set()
        for sub in list(self._subs):
            sub.close()

    async def _sleep_unless_stopped(self, delay_s: float) -> bool:
        """Sleep; True if we were asked to stop meanwhile."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(delay_s):
                await self._stop.wait()
        return self._stop.is_set()

    async def _receive_loop(self) -> None:
        link = self._link
        # Handled synchronously on the transport's receive path: one task switch per
        # datagram fewer than a queue + consumer task (it matters at 500 msg/s).
        link.set_receiver(self._handle_safely)
        # ... and the two 250 Hz streams without building pymavlink objects at all.
        link.set_values_receiver(ID_ESC_STATUS, self._esc_status_values)
        link.set_values_receiver(ID_ACTUATOR_OUTPUT_STATUS, self._actuator_output_values)
        try:
            await link.wait_closed()
            _log.info("vehicle link closed")
        finally:
            link.set_values_receiver(ID_ESC_STATUS, None)
            link.set_values_receiver(ID_ACTUATOR_OUTPUT_STATUS, None)
            link.set_receiver(None)

    def _handle_safely(self, msg: Any) -> None:
        try:
            self._handle(msg)
        except Exception:
            # One malformed-but-decodable message must not end the service.
            _log.exception("failed to handle %s", msg.get_type())

    async def _heartbeat_loop(self) -> None:
        period_s = self.config.heartbeat_period_s
        # Before the vehicle is known we still announce ourselves (with the link's
        # configured system id): a router's UDP server endpoint or a radio bridge
        # only starts forwarding to us once it has heard from us.
        while True:
            self.send_heartbeat()
            if await self._sleep_unless_stopped(period_s):
                return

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
            handler(msg, now)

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

    def _on_esc_status(self, msg: Any, now: float) -> None:
        n = self.config.rotor_count
        self._esc_status(
            now, msg.index, msg.time_usec, msg.rpm[:n], msg.voltage[:n], msg.current[:n]
        )

    def _accept_values(self, msg_id: int, src_system: int, src_component: int) -> float | None:
        """Local time now if a bare payload passes _handle's filters (in its order)."""
        now = self._clock()
        if src_system != self.system_id:
            return None
        self._last_seen_s[msg_id] = now
        return now if src_component == AUTOPILOT_COMPONENT_ID else None

    def _esc_status_values(self, src_system: int, src_component: int, v: tuple[Any, ...]) -> None:
        now = self._accept_values(ID_ESC_STATUS, src_system, src_component)
        if now is None:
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
            EscReport(
                received_s=now,
                time_s=time_s,
                rpm=tuple(map(float, rpm)),
                voltage_v=tuple(voltage),
                current_a=tuple(current),
            )
        )

    def _on_actuator_output_status(self, msg: Any, now: float) -> None:
        self._actuator_output(now, msg.time_usec, msg.actuator[: self.config.rotor_count])

    def _actuator_output_values(
        self, src_system: int, src_component: int, v: tuple[Any, ...]
    ) -> None:
        now = self._accept_values(ID_ACTUATOR_OUTPUT_STATUS, src_system, src_component)
        if now is None:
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
        self._publish(ActuatorReport(received_s=now, time_s=time_s, command=tuple(command)))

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

    def _esc_arrival_time(self, now: float) -> float:
        """Vehicle time of an ESC sample that carries no timestamp (see module notes).

        The vehicle time of the timestamped message that came just before it in
        the stream, when that one is recent: ArduPilot sends ESC_TELEMETRY and
        SERVO_OUTPUT_RAW from the same scheduler at the same rate, so the error
        is at most one stream period. Extrapolating with our own clock instead
        would add the receive batching's delay to the first sample of each batch
        (measured: stamps 70 ms ahead, then going backwards).
        """
        ref = self._time_ref
        if ref is not None and 0.0 <= now - ref[1] <= _ARRIVAL_REF_MAX_AGE_S:
            return ref[0]
        return self.vehicle_time_estimate(now)

    def _on_esc_telemetry(self, msg: Any, now: float) -> None:
        n = self.config.rotor_count
        time_s = self._esc_arrival_time(now)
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

    # -- commands ----------------------------------------------------------------------
    async def command_long(
        self,
        command: int,
        *params: float,
        target_component: int = AUTOPILOT_COMPONENT_ID,
        retries: int | None = None,
        timeout_s: float | None = None,
    ) -> int:
        """Send COMMAND_LONG to the vehicle and return the final MAV_RESULT.

        Retransmits up to ``retries`` times, ``timeout_s`` apart, with
        ``confirmation`` counting the retransmissions. As in MAVSDK: only an ACK
        from the command's target component for this command id (and addressed to
        us, or to nobody in particular) counts; MAV_RESULT_IN_PROGRESS stops the
        retransmissions and waits up to (remaining retries, at least 1) x
        ``timeout_s`` after each progress report; commands with the same id go out
        one at a time. Any other result (ACCEPTED, DENIED, TEMPORARILY_REJECTED,
        UNSUPPORTED, FAILED, ...) is returned.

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
                return await self._exchange(
                    command, values, pending, target_component, retries, timeout_s
                )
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
        PX4: param2 = main mode, param3 = sub mode (Commander splits them).
        """
        return await self.command_long(
            mavlink.MAV_CMD_DO_SET_MODE, *self.stack.set_mode_params(custom_mode)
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
        msg = self._link.codec.set_actuator_control_target_encode(
            int(self.uptime_s() * 1e6),
            ACTUATOR_GROUP_DIAG,
            self.system_id,
            AUTOPILOT_COMPONENT_ID,
            controls,
        )
        return self._send(msg)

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

        Returns the number of frames handed to the link.
        """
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


@contextlib.asynccontextmanager
async def open_vehicle(
    link: Link,
    config: VehicleConfig | None = None,
    *,
    clock: Callable[[], float] = time.monotonic,
) -> AsyncIterator[Vehicle]:
    """Run a :class:`Vehicle` proxy on ``link`` for the duration of the block."""
    vehicle = Vehicle(link, config, clock=clock)
    body_error: BaseException | None = None
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(vehicle.run(), name="vehicle proxy")
        try:
            yield vehicle
        except BaseException as exc:  # re-raised below, unwrapped
            body_error = exc
        finally:
            task.cancel()
    if body_error is not None:
        raise body_error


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
