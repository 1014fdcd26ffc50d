"""The vehicle proxy's life cycle: :class:`Vehicle` and :func:`open_vehicle`."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

from companion.adapters.mavlink.link import Link
from companion.adapters.mavlink.vehicle.config import VehicleConfig
from companion.adapters.mavlink.vehicle.decode import _Decoder
from companion.adapters.mavlink.vehicle.state import ID_ACTUATOR_OUTPUT_STATUS, ID_ESC_STATUS

__all__ = ["Vehicle", "open_vehicle"]

_log = logging.getLogger("companion.mavlink.vehicle")


class Vehicle(_Decoder):
    """Proxy of one vehicle over a :class:`~companion.adapters.mavlink.link.Link`.

    Run it with :func:`open_vehicle` (or ``await vehicle.run()`` inside your own
    TaskGroup). ``clock`` is the monotonic clock stamped into ``received_s``.
    """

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

    async def _receive_loop(self) -> None:
        link = self._link
        # Handled synchronously on the transport's receive path: one task switch per
        # datagram fewer than a queue + consumer task (it matters at 500 msg/s).
        link.set_receiver(self._handle_safely)
        # ... and the two 250 Hz streams without building pymavlink objects at all.
        link.set_values_receiver(
            ID_ESC_STATUS, self._esc_status_values, count=self._esc_values_count
        )
        link.set_values_receiver(
            ID_ACTUATOR_OUTPUT_STATUS, self._actuator_output_values, count=self._act_values_count
        )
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
