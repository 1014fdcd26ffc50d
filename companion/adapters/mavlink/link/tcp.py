"""The TCP client link; it reconnects with backoff when the peer goes away."""

from __future__ import annotations

import asyncio
import logging
from typing import Any, Final

from companion.adapters.mavlink.link.core import _MAX_WRITE_BUFFER_BYTES, Link
from companion.adapters.mavlink.link.url import ConnectUrl
from companion.errors import LinkError

__all__ = ["TcpLink"]

_log = logging.getLogger("companion.mavlink.link")

_TCP_BACKOFF_S: Final = (0.2, 5.0)


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, link: TcpLink) -> None:
        self._link = link

    def data_received(self, data: bytes) -> None:
        self._link.feed(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self._link._on_connection_lost(exc)

    def pause_writing(self) -> None:
        self._link._writable.clear()

    def resume_writing(self) -> None:
        self._link._writable.set()


class TcpLink(Link):
    """TCP client; after a loss it reconnects with exponential backoff (0.2 .. 5 s)."""

    def __init__(self, url: ConnectUrl, **kwargs: Any) -> None:
        super().__init__(name=str(url), **kwargs)
        self._url = url
        self._transport: asyncio.Transport | None = None
        self._lost = asyncio.Event()
        self._writable = asyncio.Event()
        self._writable.set()
        self.reconnects = 0

    @property
    def connected(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    async def _connect(self) -> None:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_connection(
            lambda: _StreamProtocol(self), self._url.host, self._url.port
        )
        self._lost.clear()
        self._writable.set()
        self._transport = transport

    async def _open(self) -> None:
        try:
            await self._connect()
        except OSError as exc:
            raise LinkError(f"cannot connect {self._url}: {exc.strerror or exc}") from exc

    def _start_tasks(self, tg: asyncio.TaskGroup) -> None:
        tg.create_task(self._keep_connected(), name=f"{self.name} reconnect")

    async def _keep_connected(self) -> None:
        delay_s = _TCP_BACKOFF_S[0]
        while not self.closed:
            await self._lost.wait()
            if self.closed:
                return
            await asyncio.sleep(delay_s)
            if self.closed:
                return
            try:
                await self._connect()
            except OSError as exc:
                _log.debug("%s: reconnect failed: %s", self.name, exc)
                delay_s = min(delay_s * 2, _TCP_BACKOFF_S[1])
                continue
            self.reconnects += 1
            delay_s = _TCP_BACKOFF_S[0]
            _log.info("%s: reconnected", self.name)

    def _on_connection_lost(self, exc: Exception | None) -> None:
        self._transport = None
        self._writable.set()
        self._lost.set()
        if not self.closed:
            _log.warning("%s: connection lost (%s)", self.name, exc or "closed by peer")
        # Restart the parser: a frame cut in half must not swallow the next stream.
        self._reset_parser()

    def _write(self, frame: bytes) -> bool:
        transport = self._transport
        if transport is None or transport.is_closing():
            return False
        if transport.get_write_buffer_size() > _MAX_WRITE_BUFFER_BYTES:
            return False
        transport.write(frame)
        return True

    async def _drain(self) -> None:
        if not self._writable.is_set() and not self.closed:
            await self._writable.wait()

    def _close_transport(self) -> None:
        self._lost.set()  # wakes the reconnect task so it can see we are closed
        self._writable.set()
        if self._transport is not None:
            self._transport.close()
