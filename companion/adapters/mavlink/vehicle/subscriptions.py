"""What the vehicle proxy hands its consumers: reports, in bounded subscriptions."""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Final

from companion.errors import LinkError
from companion.telemetry import CommandAckReport, StatusTextReport, TelemetryReport

__all__ = ["CommandRequest", "Subscription", "VehicleReport"]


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
        #: Mirrors ``_wakeup.is_set()``: a push sets the event only when it is clear
        #: (Event.set per report was a call per message at 500 msg/s).
        self._signalled = False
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
        if not self._signalled:
            self._signalled = True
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
            self._signalled = False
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
            self._signalled = True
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
