"""UDP links: ``udpin`` (bind, reply to the last valid sender) and ``udpout`` (fixed peer)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
from typing import Any, Final

from companion.adapters.mavlink.link.core import Link
from companion.adapters.mavlink.link.url import ConnectUrl
from companion.errors import LinkError

__all__ = ["UdpLink"]

_log = logging.getLogger("companion.mavlink.link")

#: UDP receive buffer asked of the kernel: over a second of 2 x 250 Hz telemetry at
#: the kernel's per-datagram overhead, so a batched read or a busy loop loses nothing.
_RCVBUF_BYTES: Final = 1 << 20
_MAX_DATAGRAM_BYTES: Final = 65535
#: A poller that promised to come back is this late before the link reads itself [s].
_POLL_MARGIN_S: Final = 0.01
#: Datagrams read per wake-up at most, so a flood cannot hold the event loop.
_MAX_DATAGRAMS_PER_READ: Final = 512


class UdpLink(Link):
    """``udpin`` (bind, reply to the last valid sender) or ``udpout`` (fixed peer).

    A non-blocking socket under ``loop.add_reader`` rather than an asyncio datagram
    transport: the transport reads one datagram per event-loop iteration, and at
    2 x 250 Hz telemetry the loop's per-wake-up cost is most of what receiving costs.
    Here every read drains what the kernel holds, and with ``rx_batch_s`` > 0 the
    link then stops watching the socket for that long, so a steady stream costs one
    wake-up per ``rx_batch_s`` and the kernel buffers the datagrams meanwhile
    (enlarged to ``_RCVBUF_BYTES``). A datagram after a quiet spell is read at once;
    the added latency is at most ``rx_batch_s`` while data keeps coming.

    Parameters
    ----------
    rx_batch_s
        Read at most once per this many seconds while datagrams keep arriving
        (0: on every datagram). The vehicle proxy's consumers work in 5-10 ms ticks,
        so a few milliseconds cost nothing they can see.
    """

    def __init__(self, url: ConnectUrl, *, rx_batch_s: float = 0.0, **kwargs: Any) -> None:
        super().__init__(name=str(url), **kwargs)
        if not (math.isfinite(rx_batch_s) and 0.0 <= rx_batch_s <= 0.1):
            raise ValueError(f"rx_batch_s must be within [0, 0.1] s, got {rx_batch_s}")
        self._url = url
        self._rx_batch_s = rx_batch_s
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._watching = False
        self._timer: asyncio.TimerHandle | None = None
        self._peer: Any = None

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound (host, port); useful with port 0."""
        if self._sock is None:
            raise LinkError(f"{self.name}: not open")
        sockname = self._sock.getsockname()
        return str(sockname[0]), int(sockname[1])

    @property
    def peer(self) -> Any:
        """Where we send: fixed for udpout, learnt for udpin (None until then)."""
        return self._peer

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        url = self._url
        try:
            if url.scheme == "udpin":
                infos = await loop.getaddrinfo(
                    url.host, url.port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE
                )
                family, _, _, _, bind_to = infos[0]
            else:
                infos = await loop.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
                family, _, _, _, self._peer = infos[0]
                bind_to = ("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0)
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except (OSError, socket.gaierror) as exc:
            raise LinkError(f"cannot open {url}: {exc.strerror or exc}") from exc
        try:
            sock.setblocking(False)
            with contextlib.suppress(OSError):  # a smaller buffer only costs headroom
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            sock.bind(bind_to)
        except OSError as exc:
            sock.close()
            raise LinkError(f"cannot open {url}: {exc.strerror or exc}") from exc
        self._sock = sock
        self._loop = loop
        self._watch()

    @property
    def pollable(self) -> bool:
        return True

    def poll(self, next_poll_s: float | None = None) -> int:
        n = self._read_all()
        loop = self._loop
        if next_poll_s is not None and loop is not None and not self._closed:
            # The poller reads from now on; the link only steps in if it stops.
            # (A timer re-armed per poll, not one that fires and checks the promise:
            # that one woke the loop by itself between a 60 Hz poller's wake-ups.)
            self._unwatch()
            if self._timer is not None:
                self._timer.cancel()
            fallback_s = max(next_poll_s, 0.0) + max(self._rx_batch_s, _POLL_MARGIN_S)
            self._timer = loop.call_later(fallback_s, self._on_batch_due)
        return n

    def _watch(self) -> None:
        if not self._watching and self._sock is not None and self._loop is not None:
            self._loop.add_reader(self._sock.fileno(), self._on_readable)
            self._watching = True

    def _unwatch(self) -> None:
        if self._watching and self._sock is not None and self._loop is not None:
            self._loop.remove_reader(self._sock.fileno())
            self._watching = False

    def _on_readable(self) -> None:
        if self._read_all() and self._rx_batch_s > 0.0 and self._loop is not None:
            # A stream is flowing: let the kernel collect the next batch.
            self._unwatch()
            self._timer = self._loop.call_later(self._rx_batch_s, self._on_batch_due)

    def _on_batch_due(self) -> None:
        self._timer = None
        if self._closed:
            return
        if self._read_all() and self._loop is not None:
            self._timer = self._loop.call_later(self._rx_batch_s, self._on_batch_due)
        else:
            self._watch()  # quiet: wait for the next datagram, event-driven

    def _read_all(self) -> int:
        """Read and feed every queued datagram (bounded per call); return how many."""
        sock = self._sock
        if sock is None:
            return 0
        # First every read, then every datagram's decoding, in arrival order: the
        # system calls in between evicted the decoder's code and data from the caches
        # each time, which cost more than the decoding itself (at 580 datagrams/s).
        received: list[tuple[bytes, Any]] = []
        recvfrom = sock.recvfrom
        while len(received) < _MAX_DATAGRAMS_PER_READ:
            try:
                received.append(recvfrom(_MAX_DATAGRAM_BYTES))
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                # ICMP port-unreachable while the peer is not up yet: normal, keep going.
                _log.debug("%s: %s", self.name, exc)
                break
        if not received:
            return 0
        self.stats.reads += 1
        feed, learn = self.feed, self._url.scheme == "udpin"
        for data, addr in received:
            if self._parser_holds_bytes():
                # A datagram carries whole frames: a truncated one left by the previous
                # datagram must not swallow the start of this one.
                self.stats.bad += 1
                self._reset_parser()
            if feed(data, datagram=True) and learn:
                self._peer = addr
        return len(received)

    def _write(self, frame: bytes) -> bool:
        sock = self._sock
        if sock is None or self._peer is None or self._closed:
            return False
        try:
            sock.sendto(frame, self._peer)
        except (BlockingIOError, InterruptedError):
            return False  # the kernel stopped taking datagrams: drop, never queue
        except OSError as exc:
            _log.debug("%s: send failed: %s", self.name, exc)
            return False
        return True

    def _close_transport(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._unwatch()
        if self._sock is not None:
            self._sock.close()
