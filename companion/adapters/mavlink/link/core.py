"""The transport-independent core of every link: codec, signing, stats, receive queue."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from companion.adapters.mavlink.fastpath import FrameDecoder, FrameEncoder, split_frames
from companion.adapters.mavlink.signing import enable_signing, signing_timestamp
from companion.errors import LinkError
from rotorlink.dialect import COMPANION_COMPONENT_ID, mavlink, new_codec

__all__ = ["DEFAULT_QUEUE_SIZE", "Link", "LinkStats", "ValuesReceiver"]

_log = logging.getLogger("companion.mavlink.link")

#: Received-message queue bound: ~8 s of the heaviest expected telemetry (500 msg/s).
DEFAULT_QUEUE_SIZE: Final = 4096
#: Output buffered per transport before frames are dropped (bounded memory when
#: the peer or the kernel stops taking data: the link must never stall the service).
_MAX_WRITE_BUFFER_BYTES: Final = 64 * 1024
#: An unsigned MAVLink 2 frame with an empty payload: header 10 + CRC 2 bytes.
_MIN_FRAME_BYTES: Final = 12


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
        self._values_receivers: dict[int, tuple[ValuesReceiver, int | None]] = {}
        self._fast = FrameDecoder()
        #: pymavlink's parser has taken bytes since its buffer was last known empty
        #: (only then can a datagram have left a partial frame in it).
        self._parser_fed = False
        self._fast_out = FrameEncoder()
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

    def send_fields(self, msg_id: int, fields: dict[str, Any]) -> bool:
        """Send message ``msg_id`` with ``fields`` (every field by name) now, as
        :meth:`send_nowait` would send the message object: the same bytes, without
        building one on an unsigned link (the service's 60 Hz offsets).

        Raises
        ------
        LinkError
            The link is closed.
        """
        codec = self._codec
        if self._signed:
            return self.send_nowait(mavlink.mavlink_map[msg_id](**fields))
        if self._closed:
            raise LinkError(f"{self.name}: link is closed") from self._error
        frame = self._fast_out.encode(
            msg_id, codec.seq, codec.srcSystem, codec.srcComponent, fields
        )
        codec.seq = (codec.seq + 1) % 256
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
        frame decoder may be tried first (see :mod:`companion.adapters.mavlink.fastpath`), on
        each frame when the datagram holds several whole frames.
        """
        self.stats.bytes_received += len(data)
        if not datagram or self._signed:
            return self._parse(data)
        n = len(data)
        if n > _MIN_FRAME_BYTES and n != _MIN_FRAME_BYTES + data[1]:
            frames = split_frames(data)  # several frames back to back (None: not that)
            if frames is not None:
                got = 0
                for frame in frames:
                    got += self._feed_frame(frame)
                return got
        return self._feed_frame(data)

    def _feed_frame(self, data: bytes) -> int:
        """One whole frame (or what should be one): the fast decoder, else pymavlink."""
        receivers = self._values_receivers
        if receivers and len(data) > 10:
            msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
            wanted = receivers.get(msg_id)
            if wanted is not None:
                values_receiver, count = wanted
                values = self._fast.values(data, count)
                if values is not None:
                    self.stats.received += 1
                    try:
                        values_receiver(data[5], data[6], values)
                    except Exception:  # the receiver's bug must not kill the transport
                        _log.exception("%s: values receiver failed on id %d", self.name, msg_id)
                    return 1
        msg = self._fast.decode(data)
        if msg is not None:
            self.stats.received += 1
            self._deliver(msg)
            return 1
        return self._parse(data)

    def _parse(self, data: bytes) -> int:
        """pymavlink's parser over ``data`` (any transport, any frame)."""
        stats = self.stats
        self._parser_fed = True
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

    def _parser_holds_bytes(self) -> bool:
        """Whether pymavlink's parser buffers a partial frame (the fast path never feeds it)."""
        if not self._parser_fed:
            return False
        if self._codec.buf_len() > 0:
            return True
        self._parser_fed = False
        return False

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

    def set_values_receiver(
        self, msg_id: int, receiver: ValuesReceiver | None, *, count: int | None = None
    ) -> None:
        """Hand plain frames of ``msg_id`` to ``receiver(src_system, src_component, values)``.

        ``values`` is the payload unpacked in wire order
        (:meth:`~companion.adapters.mavlink.fastpath.FrameDecoder.decode_values`), only
        its first ``count`` values when ``count`` is given; no pymavlink
        object is built, which is most of a message's receive cost. Only whole
        unsigned MAVLink 2 frames of a datagram (one, or several back to back) take
        this path; everything else (stream transports, signed links, MAVLink 1)
        still reaches :meth:`set_receiver`'s receiver or the queue as a message
        object, so the receiver must handle ``msg_id`` both ways. ``None`` removes it.
        """
        if receiver is None:
            self._values_receivers.pop(msg_id, None)
        else:
            if count is not None:
                self._fast.check_count(msg_id, count)  # refused here, not per frame
            self._values_receivers[msg_id] = (receiver, count)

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
