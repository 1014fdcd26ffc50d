"""A recording MQTT subscriber on its own thread, for synchronous tests.

Wraps :func:`tests.conftest.mqtt_subscribed` (a real aiomqtt client that
reconnects by itself when the broker comes back) in a thread with its own event
loop, so a test that drives subprocesses and a pymavlink ground station can
read ``tap.of(topic)`` between steps.
"""

from __future__ import annotations

import asyncio
import threading
import time
from types import TracebackType

__all__ = ["MqttTap"]


class MqttTap:
    """Subscribe to ``topic`` on ``host:port`` until :meth:`close`; messages in arrival order."""

    def __init__(self, host: str, port: int, topic: str = "#") -> None:
        self.messages: list[tuple[str, bytes, bool]] = []
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(
            target=lambda: asyncio.run(self._main(host, port, topic)), daemon=True
        )
        self._thread.start()
        if not self._ready.wait(20.0):
            raise AssertionError(f"MQTT tap never subscribed on {host}:{port}")

    async def _main(self, host: str, port: int, topic: str) -> None:
        from tests.conftest import mqtt_subscribed

        async with mqtt_subscribed(host, port, topic, timeout_s=20.0) as sub:
            self._ready.set()
            seen = 0
            while not self._stop.is_set():
                with self._lock:
                    self.messages.extend(sub.messages[seen:])
                seen = len(sub.messages)
                await asyncio.sleep(0.05)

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
