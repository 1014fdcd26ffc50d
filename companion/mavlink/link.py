"""An asyncio MAVLink 2 link: UDP, TCP or serial bytes into pymavlink's parser.

::

    async with open_link("udpin:0.0.0.0:14540", source_system=1) as link:
        await link.send(link.codec.heartbeat_encode(18, 8, 0, 0, 4))
        async for msg in link:          # pymavlink message objects
            ...

Every transport feeds the generated dialect's parser (``parse_buffer``) from an
asyncio protocol or reader callback, so nothing blocks the event loop and no thread
is started (serial ports use ``os.open`` + ``termios`` + ``loop.add_reader``).
Datagrams holding one plain frame (the usual case) take the equivalent, faster
:class:`~companion.mavlink.fastpath.FrameDecoder` first.
Garbage, CRC failures, unknown message ids and signing rejections are counted in
:class:`LinkStats` and logged at debug level; they never raise. Received messages
go to a bounded queue that drops its oldest entry when full, so a flood cannot
grow memory; ``stats.dropped`` says how often that happened.

URLs (``--connect``)
    ``udpin:HOST:PORT``   bind there; reply to whoever last sent a valid frame
    ``udpout:HOST:PORT``  send to HOST:PORT from an ephemeral port, take replies on it
    ``tcp:HOST:PORT``     TCP client; reconnects with backoff if the peer goes away
    ``serial:DEVICE:BAUD``  raw 8N1 serial port (BAUD defaults to 57600)
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import math
import os
import socket
import termios
import time
import tty
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any, Final

from companion.errors import ConfigError, LinkError
from companion.mavlink.dialect import COMPANION_COMPONENT_ID, mavlink, new_codec
from companion.mavlink.fastpath import FrameDecoder
from companion.mavlink.signing import enable_signing, signing_timestamp

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_QUEUE_SIZE",
    "ConnectUrl",
    "Link",
    "LinkStats",
    "SerialLink",
    "TcpLink",
    "UdpLink",
    "ValuesReceiver",
    "open_link",
    "parse_connect_url",
]

_log = logging.getLogger(__name__)

DEFAULT_CONNECT: Final = "udpin:0.0.0.0:14540"
#: Received-message queue bound: ~8 s of the heaviest expected telemetry (500 msg/s).
DEFAULT_QUEUE_SIZE: Final = 4096
_DEFAULT_BAUD: Final = 57600
#: Output buffered per transport before frames are dropped (bounded memory when
#: the peer or the kernel stops taking data: the link must never stall the service).
_MAX_WRITE_BUFFER_BYTES: Final = 64 * 1024
#: UDP receive buffer asked of the kernel: over a second of 2 x 250 Hz telemetry at
#: the kernel's per-datagram overhead, so a batched read or a busy loop loses nothing.
_RCVBUF_BYTES: Final = 1 << 20
_MAX_DATAGRAM_BYTES: Final = 65535
#: A poller that promised to come back is this late before the link reads itself [s].
_POLL_MARGIN_S: Final = 0.01
#: Datagrams read per wake-up at most, so a flood cannot hold the event loop.
_MAX_DATAGRAMS_PER_READ: Final = 512
_TCP_BACKOFF_S: Final = (0.2, 5.0)


@dataclass(frozen=True, slots=True)
class ConnectUrl:
    """A parsed ``--connect`` URL."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_connect_url(url: str) -> ConnectUrl:
    """Parse ``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P`` or ``serial:DEV[:BAUD]``.

    ``udp:`` is accepted as ``udpin:`` (as in MAVProxy).

    Raises
    ------
    ConfigError
        The URL is malformed (a usage error, exit code 2).
    """
    scheme, sep, rest = url.strip().partition(":")
    scheme = scheme.lower()
    if not sep or not rest:
        raise ConfigError(f"bad --connect URL {url!r}: expected SCHEME:ADDRESS")
    if scheme == "udp":
        scheme = "udpin"
    if scheme == "serial":
        device, colon, baud_text = rest.rpartition(":")
        if not colon:
            device, baud_text = rest, str(_DEFAULT_BAUD)
        try:
            baud = int(baud_text)
        except ValueError as exc:
            raise ConfigError(
                f"bad --connect URL {url!r}: baud {baud_text!r} is not a number"
            ) from exc
        if not device or baud <= 0:
            raise ConfigError(f"bad --connect URL {url!r}: expected serial:/dev/ttyX:BAUD")
        return ConnectUrl("serial", device=device, baud=baud)
    if scheme not in ("udpin", "udpout", "tcp"):
        raise ConfigError(f"bad --connect URL {url!r}: scheme must be udpin, udpout, tcp or serial")
    host, colon, port_text = rest.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError as exc:
        raise ConfigError(f"bad --connect URL {url!r}: port {port_text!r} is not a number") from exc
    if not colon or not host or not 0 <= port <= 65535 or (port == 0 and scheme != "udpin"):
        raise ConfigError(f"bad --connect URL {url!r}: expected {scheme}:HOST:PORT")
    return ConnectUrl(scheme, host=host, port=port)


@dataclass(slots=True)
class LinkStats:
    """Counters of one link (monotonic; read them, do not reset them)."""

    received: int = 0
    """Valid messages accepted (queued)."""
    bad: int = 0
    """Frames or bytes the parser rejected: bad prefix, length or CRC."""
    unknown: int = 0
    """Well-formed frames with a message id this dialect does not know."""
    rejected: int = 0
    """Frames refused by signing (unsigned or badly signed, not whitelisted)."""
    dropped: int = 0
    """Received messages discarded because the queue was full (oldest first)."""
    reads: int = 0
    """Reads of the transport that found data (UDP: wake-ups of the receive path)."""
    sent: int = 0
    send_failed: int = 0
    """Frames not sent: no peer known yet, transport down, or output buffer full."""
    bytes_received: int = 0
    bytes_sent: int = 0


#: ``receiver(src_system, src_component, values)``: see :meth:`Link.set_values_receiver`.
ValuesReceiver = Callable[[int, int, tuple[Any, ...]], None]


class _Closed:
    """Queue sentinel: the link was closed."""


_CLOSED: Final = _Closed()


class Link:
    """Transport-independent core: codec, signing, stats, bounded receive queue.

    Subclasses provide ``_write`` (and optionally ``_open``, ``_close_transport``,
    ``_drain``) and call :meth:`feed` with every chunk of bytes they receive.

    Parameters
    ----------
    source_system, source_component
        Our MAVLink address for everything we send. ``source_system`` may be changed
        later (the vehicle proxy adopts the vehicle's system id).
    signing_key
        32-byte MAVLink 2 signing key: outgoing frames are signed, and incoming
        frames that are unsigned or badly signed are rejected except HEARTBEAT
        and RADIO_STATUS.
    queue_size
        Bound of the received-message queue (drop-oldest beyond it).
    """

    def __init__(
        self,
        *,
        source_system: int,
        source_component: int = COMPANION_COMPONENT_ID,
        signing_key: bytes | None = None,
        queue_size: int = DEFAULT_QUEUE_SIZE,
        name: str = "link",
    ) -> None:
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self.name = name
        self.stats = LinkStats()
        self._codec: Any = new_codec(source_system, source_component)
        self._signed = signing_key is not None
        if signing_key is not None:
            enable_signing(self._codec, signing_key)
        self._queue: asyncio.Queue[Any] = asyncio.Queue(queue_size)
        self._receiver: Callable[[Any], None] | None = None
        self._values_receivers: dict[int, ValuesReceiver] = {}
        self._fast = FrameDecoder()
        self._closed = False
        self._closed_event = asyncio.Event()
        self._error: LinkError | None = None

    # -- identity ------------------------------------------------------------------
    @property
    def codec(self) -> Any:
        """The dialect codec: build messages with ``link.codec.<name>_encode(...)``."""
        return self._codec

    @property
    def source_system(self) -> int:
        return int(self._codec.srcSystem)

    @source_system.setter
    def source_system(self, value: int) -> None:
        self._codec.srcSystem = int(value)

    @property
    def source_component(self) -> int:
        return int(self._codec.srcComponent)

    @property
    def signed(self) -> bool:
        return self._signed

    @property
    def closed(self) -> bool:
        return self._closed

    # -- sending -------------------------------------------------------------------
    def encode(self, msg: Any) -> bytes:
        """Pack ``msg`` as our next frame (sequence number, signature)."""
        codec = self._codec
        if self._signed:
            # A signing timestamp must never fall behind wall time, or a peer that
            # restarts would take our frames for replays.
            codec.signing.timestamp = max(codec.signing.timestamp, signing_timestamp(time.time()))
        frame: bytes = msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        return frame

    def send_nowait(self, msg: Any) -> bool:
        """Send ``msg`` now; False if it could not be handed to the transport.

        Raises
        ------
        LinkError
            The link is closed.
        """
        if self._closed:
            raise LinkError(f"{self.name}: link is closed") from self._error
        frame = self.encode(msg)
        if self._write(frame):
            self.stats.sent += 1
            self.stats.bytes_sent += len(frame)
            return True
        self.stats.send_failed += 1
        return False

    async def send(self, msg: Any) -> bool:
        """Send ``msg``; on stream transports wait while the peer's window is full."""
        ok = self.send_nowait(msg)
        await self._drain()
        return ok

    # -- receiving -----------------------------------------------------------------
    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        """Parse received bytes; deliver the valid messages; return how many there were.

        ``datagram``: ``data`` is one whole datagram (UDP, in-memory), so the fast
        single-frame decoder may be tried first (see :mod:`companion.mavlink.fastpath`).
        """
        stats = self.stats
        stats.bytes_received += len(data)
        if datagram and not self._signed:
            if self._values_receivers and len(data) > 10:
                values_receiver = self._values_receivers.get(
                    data[7] | (data[8] << 8) | (data[9] << 16)
                )
                if values_receiver is not None:
                    got = self._fast.decode_values(data)
                    if got is not None:
                        stats.received += 1
                        try:
                            values_receiver(got[1], got[2], got[3])
                        except Exception:  # the receiver's bug must not kill the transport
                            _log.exception("%s: values receiver failed on id %d", self.name, got[0])
                        return 1
            msg = self._fast.decode(data)
            if msg is not None:
                stats.received += 1
                self._deliver(msg)
                return 1
        try:
            msgs = self._codec.parse_buffer(data)
        except Exception as exc:  # a parser bug must not kill the link
            stats.bad += 1
            _log.debug("%s: parser error %r; resynchronising", self.name, exc)
            self._reset_parser()
            return 0
        if not msgs:
            return 0
        good = 0
        for msg in msgs:
            if msg.get_msgId() < 0:
                self._count_rejected(msg)
                continue
            good += 1
            stats.received += 1
            self._deliver(msg)
        return good

    def _deliver(self, msg: Any) -> None:
        receiver = self._receiver
        if receiver is not None:
            try:
                receiver(msg)
            except Exception:  # the receiver's bug must not kill the transport
                _log.exception("%s: receiver failed on %s", self.name, msg.get_type())
            return
        queue = self._queue
        if queue.full():
            queue.get_nowait()
            self.stats.dropped += 1
        queue.put_nowait(msg)

    def _count_rejected(self, msg: Any) -> None:
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_UNKNOWN:
            self.stats.unknown += 1
            what = msg.get_type()
        elif getattr(msg, "reason", "") == "Invalid signature":
            self.stats.rejected += 1
            what = "signing rejection"
        else:
            self.stats.bad += 1
            what = getattr(msg, "reason", "bad data")
        if _log.isEnabledFor(logging.DEBUG):
            _log.debug("%s: dropped frame (%s)", self.name, what)

    def _reset_parser(self) -> None:
        codec = self._codec
        codec.buf = bytearray()
        codec.buf_index = 0
        codec.expected_length = mavlink.HEADER_LEN_V1 + 2

    async def recv(self) -> Any:
        """The next received message.

        Raises
        ------
        LinkError
            The link was closed (or its transport failed) and the queue is empty.
        """
        item = await self._queue.get()
        if item is _CLOSED:
            # Leave the sentinel for any other waiting consumer.
            self._queue.put_nowait(_CLOSED)
            raise LinkError(f"{self.name}: link closed") from self._error
        return item

    def recv_nowait(self) -> Any | None:
        """A queued message, or None if there is none right now."""
        try:
            item = self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)
            return None
        return item

    @property
    def pollable(self) -> bool:
        """True when :meth:`poll` reads anything (UDP); other transports deliver by callback."""
        return False

    def poll(self, next_poll_s: float | None = None) -> int:
        """Read what the transport holds now and deliver it; return the message count.

        ``next_poll_s``: the caller promises to poll again within this long, so the
        link need not wake up to read by itself before then (plus a margin). A
        consumer that ticks anyway (the service, at the offset rate) thus reads the
        socket on its own wake-ups instead of adding the link's. Transports that
        deliver from protocol callbacks (TCP, serial) have nothing to poll: 0.
        """
        return 0

    def set_values_receiver(self, msg_id: int, receiver: ValuesReceiver | None) -> None:
        """Hand plain frames of ``msg_id`` to ``receiver(src_system, src_component, values)``.

        ``values`` is the payload unpacked in wire order
        (:meth:`~companion.mavlink.fastpath.FrameDecoder.decode_values`); no pymavlink
        object is built, which is most of a message's receive cost. Only whole
        unsigned MAVLink 2 frames, one per datagram, take this path; everything else
        (stream transports, signed links, MAVLink 1, several frames per datagram)
        still reaches :meth:`set_receiver`'s receiver or the queue as a message
        object, so the receiver must handle ``msg_id`` both ways. ``None`` removes it.
        """
        if receiver is None:
            self._values_receivers.pop(msg_id, None)
        else:
            self._values_receivers[msg_id] = receiver

    def set_receiver(self, receiver: Callable[[Any], None] | None) -> None:
        """Deliver messages by calling ``receiver(msg)`` on the receive path instead of queueing.

        Saves a task switch per message (what the vehicle proxy uses). Messages
        already queued are handed over first. ``None`` goes back to queueing.
        """
        self._receiver = receiver
        if receiver is None:
            return
        while (msg := self.recv_nowait()) is not None:
            receiver(msg)

    async def wait_closed(self) -> None:
        """Return once the link is closed."""
        await self._closed_event.wait()

    def __aiter__(self) -> Link:
        return self

    async def __anext__(self) -> Any:
        try:
            return await self.recv()
        except LinkError:
            if self._error is not None:
                raise
            raise StopAsyncIteration from None

    # -- life cycle ----------------------------------------------------------------
    def close(self, error: LinkError | None = None) -> None:
        """Close the transport; consumers see the end of iteration (or ``error``)."""
        if self._closed:
            return
        self._closed = True
        self._error = error
        self._closed_event.set()
        with contextlib.suppress(Exception):
            self._close_transport()
        if self._queue.full():
            self._queue.get_nowait()
            self.stats.dropped += 1
        self._queue.put_nowait(_CLOSED)

    async def __aenter__(self) -> Link:
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        self.close()

    async def _open(self) -> None:
        """Open the transport."""

    def _start_tasks(self, tg: asyncio.TaskGroup) -> None:
        """Start helper tasks (they must end once the link is closed)."""

    def _write(self, frame: bytes) -> bool:
        raise NotImplementedError

    def _close_transport(self) -> None:
        """Release the transport."""

    async def _drain(self) -> None:
        """Wait until the transport accepts more output (stream transports)."""


# -- UDP ---------------------------------------------------------------------------------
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
        n = 0
        while n < _MAX_DATAGRAMS_PER_READ:
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                # ICMP port-unreachable while the peer is not up yet: normal, keep going.
                _log.debug("%s: %s", self.name, exc)
                break
            n += 1
            self._on_datagram(data, addr)
        if n:
            self.stats.reads += 1
        return n

    def _on_datagram(self, data: bytes, addr: Any) -> None:
        if self._codec.buf_len() > 0:
            # A datagram carries whole frames: a truncated one left by the previous
            # datagram must not swallow the start of this one.
            self.stats.bad += 1
            self._reset_parser()
        if self.feed(data, datagram=True) and self._url.scheme == "udpin":
            self._peer = addr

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


# -- TCP ---------------------------------------------------------------------------------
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


# -- serial ------------------------------------------------------------------------------
class SerialLink(Link):
    """A raw serial port through ``os.open`` + ``termios`` + ``loop.add_reader``.

    Notes
    -----
    No pyserial and no thread: the descriptor is non-blocking, reads happen in the
    loop's reader callback, and writes that the driver cannot take at once are kept
    in a bounded buffer flushed from a writer callback.
    """

    def __init__(self, url: ConnectUrl, **kwargs: Any) -> None:
        super().__init__(name=str(url), **kwargs)
        self._url = url
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wbuf = bytearray()

    async def _open(self) -> None:
        url = self._url
        speed = getattr(termios, f"B{url.baud}", None)
        if speed is None:
            raise LinkError(f"cannot open {url}: unsupported baud rate {url.baud}")
        try:
            fd = os.open(url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"cannot open {url}: {exc.strerror or exc}") from exc
        try:
            tty.setraw(fd, termios.TCSANOW)
            attrs = termios.tcgetattr(fd)
            attrs[2] |= termios.CLOCAL | termios.CREAD
            attrs[2] &= ~termios.CRTSCTS
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise LinkError(f"cannot configure {url}: {exc}") from exc
        self._fd = fd
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(fd, self._on_readable)

    def _on_readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        while True:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                self.close(LinkError(f"{self.name}: read failed: {exc.strerror or exc}"))
                return
            if not data:
                self.close(LinkError(f"{self.name}: device closed"))
                return
            self.feed(data)

    def _write(self, frame: bytes) -> bool:
        fd = self._fd
        if fd is None:
            return False
        if self._wbuf:
            if len(self._wbuf) + len(frame) > _MAX_WRITE_BUFFER_BYTES:
                return False
            self._wbuf += frame
            return True
        try:
            n = os.write(fd, frame)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.ENXIO, errno.EBADF):
                return False
            raise LinkError(f"{self.name}: write failed: {exc.strerror or exc}") from exc
        if n < len(frame):
            self._wbuf += frame[n:]
            assert self._loop is not None
            self._loop.add_writer(fd, self._on_writable)
        return True

    def _on_writable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            n = os.write(fd, self._wbuf)
        except BlockingIOError:
            return
        except OSError:
            n = len(self._wbuf)  # device gone: discard, the reader will report it
        del self._wbuf[:n]
        if not self._wbuf and self._loop is not None:
            self._loop.remove_writer(fd)

    def _close_transport(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(fd)
            self._loop.remove_writer(fd)
        os.close(fd)


# -- factory -----------------------------------------------------------------------------
def _make_link(url: ConnectUrl, kwargs: dict[str, Any], rx_batch_s: float) -> Link:
    if url.scheme in ("udpin", "udpout"):
        return UdpLink(url, rx_batch_s=rx_batch_s, **kwargs)
    if url.scheme == "tcp":
        return TcpLink(url, **kwargs)
    return SerialLink(url, **kwargs)


@contextlib.asynccontextmanager
async def open_link(
    url: str | ConnectUrl = DEFAULT_CONNECT,
    *,
    source_system: int,
    source_component: int = COMPANION_COMPONENT_ID,
    signing_key: bytes | None = None,
    queue_size: int = DEFAULT_QUEUE_SIZE,
    rx_batch_s: float = 0.0,
) -> AsyncIterator[Link]:
    """Open a link for the duration of an ``async with`` block.

    ``rx_batch_s`` applies to UDP links (see :class:`UdpLink`); stream transports
    already receive in chunks.

    Raises
    ------
    ConfigError
        ``url`` is malformed.
    LinkError
        The transport could not be opened.
    """
    spec = parse_connect_url(url) if isinstance(url, str) else url
    link = _make_link(
        spec,
        {
            "source_system": source_system,
            "source_component": source_component,
            "signing_key": signing_key,
            "queue_size": queue_size,
        },
        rx_batch_s,
    )
    await link._open()
    body_error: BaseException | None = None
    async with asyncio.TaskGroup() as tg:
        link._start_tasks(tg)
        try:
            yield link
        except BaseException as exc:  # re-raised below, unwrapped
            # Raised after the TaskGroup so callers see the body's own exception,
            # not an ExceptionGroup around it.
            body_error = exc
        finally:
            link.close()
    if body_error is not None:
        raise body_error
