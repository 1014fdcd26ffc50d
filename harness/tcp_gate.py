"""A TCP port that refuses connections until opened, then forwards them to a target.

A test puts it between a client and a server to decide when the client may
reach the server: closed, a connection is refused (as by a server that is
down); after :meth:`TcpGate.open`, every connection is forwarded, byte for
byte, both ways. Used to let a subscriber resubscribe to a restarted broker
before the service under test reconnects (tests/reliability/test_mqtt_outage.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from types import TracebackType

__all__ = ["TcpGate"]


def _free_tcp_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class TcpGate:
    """Forward ``host:port`` (chosen free, see :attr:`url`) to ``target`` once opened."""

    def __init__(self, target_host: str, target_port: int, host: str = "127.0.0.1") -> None:
        self.host = host
        self.port = _free_tcp_port(host)
        self._target = (target_host, target_port)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._server: asyncio.Server | None = None

    @property
    def url(self) -> str:
        """``mqtt://host:port`` of the gate."""
        return f"mqtt://{self.host}:{self.port}"

    def open(self, timeout_s: float = 5.0) -> None:
        """Start listening and forwarding (returns once the port listens)."""
        fut = asyncio.run_coroutine_threadsafe(self._start(), self._loop)
        fut.result(timeout_s)

    async def _start(self) -> None:
        self._server = await asyncio.start_server(self._serve, self.host, self.port)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            t_reader, t_writer = await asyncio.open_connection(*self._target)
        except OSError:
            writer.close()
            return

        async def pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            with contextlib.suppress(OSError):
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            with contextlib.suppress(OSError):
                dst.close()

        await asyncio.gather(pipe(reader, t_writer), pipe(t_reader, writer))

    def close(self) -> None:
        """Stop listening and the forwarding thread."""

        async def stop() -> None:
            if self._server is not None:
                self._server.close()

        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(5.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)

    def __enter__(self) -> TcpGate:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
