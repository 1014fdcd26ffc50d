"""Recording MQTT subscribers on a real broker (``tests/conftest.py``'s ``mqtt_broker``).

``mqtt_subscribed(host, port, topic)``
    An async context manager yielding an :class:`MqttSubscriber`: a plain
    aiomqtt client subscribed to ``topic`` (wildcards allowed) that records
    ``(topic, payload, retained)`` and reconnects by itself when the broker
    is restarted under it. ``await sub.wait_for(lambda: ..., "what")`` waits
    (up to ``timeout_s``) until a predicate over ``sub.messages`` holds;
    ``sub.of(topic)`` lists the payloads of one topic; ``sub.ready`` is set
    while subscribed.
``MqttTap(host, port, topic)``
    :func:`mqtt_subscribed` in a thread with its own event loop, so a test that
    drives subprocesses and a pymavlink ground station can read ``tap.of(topic)``
    between steps.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from types import TracebackType

__all__ = ["MqttSubscriber", "MqttTap", "mqtt_subscribed"]


@dataclass
class MqttSubscriber:
    """What :func:`mqtt_subscribed` yields (see the module docstring)."""

    timeout_s: float = 15.0
    messages: list[tuple[str, bytes, bool]] = field(default_factory=list)
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    def of(self, topic: str) -> list[bytes]:
        """Payloads received on exactly ``topic``, in arrival order."""
        return [p for t, p, _ in self.messages if t == topic]

    async def wait_for(self, pred: Callable[[], bool], what: str) -> None:
        """Wait until ``pred()`` holds; TimeoutError naming ``what`` after ``timeout_s``."""
        try:
            async with asyncio.timeout(self.timeout_s):
                while not pred():
                    self.changed.clear()
                    await self.changed.wait()
        except TimeoutError:
            raise TimeoutError(
                f"waited {self.timeout_s} s for {what}; got {self.messages!r}"
            ) from None


@contextlib.asynccontextmanager
async def mqtt_subscribed(
    host: str, port: int, topic: str, *, timeout_s: float = 15.0
) -> AsyncIterator[MqttSubscriber]:
    """A recording subscriber on a real broker (see the module docstring)."""
    import aiomqtt  # only tests that use MQTT pay for the import

    sub = MqttSubscriber(timeout_s=timeout_s)

    async def loop() -> None:
        while True:
            try:
                async with aiomqtt.Client(host, port, timeout=3) as client:
                    await client.subscribe(topic, qos=1)
                    sub.ready.set()
                    async for m in client.messages:
                        payload = m.payload if isinstance(m.payload, bytes) else b""
                        sub.messages.append((str(m.topic), payload, bool(m.retain)))
                        sub.changed.set()
            except aiomqtt.MqttError:
                sub.ready.clear()
                await asyncio.sleep(0.05)

    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(loop())
        try:
            async with asyncio.timeout(timeout_s):
                await sub.ready.wait()
            yield sub
        finally:
            task.cancel()


class MqttTap:
    """Subscribe to ``topic`` on ``host:port`` until :meth:`close`; messages in arrival order."""

    def __init__(self, host: str, port: int, topic: str = "#") -> None:
        self.messages: list[tuple[str, bytes, bool]] = []
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._sub: MqttSubscriber | None = None
        self._thread = threading.Thread(
            target=lambda: asyncio.run(self._main(host, port, topic)), daemon=True
        )
        self._thread.start()
        if not self._ready.wait(20.0):
            raise AssertionError(f"MQTT tap never subscribed on {host}:{port}")

    async def _main(self, host: str, port: int, topic: str) -> None:
        async with mqtt_subscribed(host, port, topic, timeout_s=20.0) as sub:
            self._sub = sub
            self._ready.set()
            seen = 0
            while not self._stop.is_set():
                with self._lock:
                    self.messages.extend(sub.messages[seen:])
                seen = len(sub.messages)
                await asyncio.sleep(0.05)

    def wait_subscribed(self, timeout_s: float) -> None:
        """Until the tap is subscribed now (again, after a broker restart)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            sub = self._sub
            if sub is not None and sub.ready.is_set():
                return
            time.sleep(0.05)
        raise AssertionError(f"the MQTT tap did not resubscribe within {timeout_s} s")

    def of(self, topic: str) -> list[bytes]:
        """Payloads received on exactly ``topic``."""
        with self._lock:
            return [p for t, p, _ in self.messages if t == topic]

    def wait_for(self, pred: object, timeout_s: float, what: str) -> None:
        """Poll ``pred()`` until true; AssertionError naming ``what`` after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred():  # type: ignore[operator]
                return
            time.sleep(0.1)
        raise AssertionError(f"waited {timeout_s} s for {what}; got {self.messages!r}")

    def close(self) -> None:
        """Unsubscribe and stop the thread."""
        self._stop.set()
        self._thread.join(10.0)

    def __enter__(self) -> MqttTap:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
