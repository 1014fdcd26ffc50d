"""The vehicle proxy's state and fan-out: the base class of every layer of :class:`Vehicle`.

What the proxy knows of the vehicle (system id, stack, heartbeat, clocks) and
who hears its reports (subscriptions, listeners, the latest of each kind).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final, TypeVar

from companion.adapters.mavlink.link import Link
from companion.adapters.mavlink.vehicle.config import VehicleConfig
from companion.adapters.mavlink.vehicle.subscriptions import Subscription, VehicleReport
from companion.errors import VehicleError
from companion.telemetry import HeartbeatReport
from rotorlink.dialect import mavlink
from rotorlink.stacks import GENERIC, STACKS, Stack, stack_for_autopilot

_log = logging.getLogger("companion.mavlink.vehicle")
_R = TypeVar("_R")

_STATUSTEXT_CHUNK: Final = 50
#: STATUSTEXTs kept while the vehicle is gone (the latest ones: a session's report and
#: what led to it); a ground station reaches the companion only through the vehicle.
HELD_STATUSTEXTS: Final = 8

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


class _VehicleState:
    """Layer 1 of :class:`~companion.adapters.mavlink.vehicle.proxy.Vehicle`: state, fan-out."""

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
        #: Our STATUSTEXTs said while the vehicle was gone, sent when its heartbeat is back.
        self._held_texts: deque[tuple[int, str]] = deque(maxlen=HELD_STATUSTEXTS)
        self._statustext_id = 0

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
        """Read the link now (see :meth:`companion.adapters.mavlink.link.Link.poll`): its reports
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

    async def _sleep_unless_stopped(self, delay_s: float) -> bool:
        """Sleep; True if we were asked to stop meanwhile."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(delay_s):
                await self._stop.wait()
        return self._stop.is_set()
