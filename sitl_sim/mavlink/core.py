"""The bottom layer of the MAVLink face: links, the outbox, sending, logging.

:class:`_FaceCore` holds the state every layer of
:class:`sitl_sim.mavlink.vehicle.MavlinkVehicle` shares (declared here, set in
its ``__init__``) and the output path: a link's sequence numbers and
signatures, the per-instant frame cache of :meth:`_FaceCore._send`, broadcast,
chunked STATUSTEXT, rate-limited logging.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

from rotorlink.dialect import UNSIGNED_ALLOWED_IDS, mavlink
from sitl_sim.esc_telemetry import EscTelemetryModel
from sitl_sim.mavlink.fastframe import FAST_FRAMING, Prepacked, body_of
from sitl_sim.mavlink.fastframe import frame as fast_frame
from sitl_sim.mavlink.interface import (
    HomePosition,
    LinkCounters,
    VehicleLike,
    _EscSample,
    _Event,
)
from sitl_sim.mavlink.streams import StreamSchedule
from sitl_sim.personality.esc import EscRoundRobin

__all__ = ["INTERNAL_LINK", "ML", "STATUSTEXT_CHUNK_LEN"]

#: The logger the face has always used (before the package, it was one module).
log = logging.getLogger("sitl_sim.mavlink_vehicle")

ML: Any = mavlink  # the generated module is untyped; one alias keeps mypy quiet once


STATUSTEXT_CHUNK_LEN: Final = 50


#: Scheduler entries on this "link" are the face's own timed work (ESC polls), not sends.
INTERNAL_LINK: Final = -1


_UINT16_MAX: Final = 65535

_INT16_MAX: Final = 32767


@dataclass
class _Link:
    parser: Any
    encoder: Any
    counters: LinkCounters = field(default_factory=LinkCounters)


def _reset_parser(parser: Any) -> None:
    # A UDP datagram carries whole frames: a truncated frame must not swallow the
    # start of the next datagram, so the parser restarts at each boundary
    # (pymavlink has no public reset; these are the three fields of its state).
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = ML.HEADER_LEN_V1 + 2


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _clamp_int(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        return lo
    return max(lo, min(hi, round(value)))


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED_IDS


class _FaceCore:
    """Links, routing table, outbox and the output path (the face's bottom layer)."""

    # The face's state; :class:`sitl_sim.mavlink.vehicle.MavlinkVehicle` sets all of it
    # in its ``__init__`` (one place, one order), the layers above use it.
    _vehicle: VehicleLike
    system_id: int
    component_id: int
    _home: HomePosition
    _signing_key: bytes | None
    _links: list[_Link]
    _routes: dict[tuple[int, int], int]  # (sysid, compid) -> link last heard on
    _outbox: list[tuple[int, bytes]]
    _schedule: StreamSchedule
    _default_rates: dict[int, float]
    _builders: dict[int, Callable[[], Any]]
    #: A report of every ESC now: the mean current since the previous report where the
    #: vehicle keeps the charge (:meth:`sitl_sim.vehicle.SimVehicle.esc_report`), else
    #: its ``esc_sample``.
    _esc_report: Callable[[], _EscSample]
    #: The motor commands ACTUATOR_OUTPUT_STATUS reports: the mean since the previous
    #: report where the vehicle keeps it (``reported_outputs``), else ``actuator_outputs``.
    _reported_outputs: Callable[[], Sequence[float]]
    _esc_cache: _EscSample | None
    _esc_cache_time_s: float
    _esc_info_counter: int
    _statustext_id: int
    _log_counts: dict[tuple[int, str], int]
    _handlers: dict[int, Callable[[int, Any], None]]
    _param_names: list[str]
    _internal: dict[int, Callable[[], None]]
    #: Personalities' commands: MAV_CMD -> handler(link, params) -> (result, text).
    _commands: dict[int, Callable[[int, Sequence[float]], tuple[int, str]]]
    _esc_rr: EscRoundRobin | None
    _esc_model: EscTelemetryModel | None
    _fast_framing: bool

    @property
    def n_links(self) -> int:
        """Number of links."""
        return len(self._links)

    @property
    def time_s(self) -> float:
        """Simulated seconds since boot."""
        return self._vehicle.time_s

    @property
    def physics_dt_s(self) -> float:
        """The vehicle's physics step [s]: simulated time moves in multiples of it."""
        return self._vehicle.physics_dt_s

    def counters(self, link: int) -> LinkCounters:
        """Traffic counters of ``link`` (live object)."""
        return self._links[link].counters

    def set_signing_time(self, timestamp: int) -> None:
        """Bring the signing clock up to ``timestamp`` (10 us since 2015, from the wall clock).

        Signing timestamps must track real time: outgoing ones so that peers accept
        them, the reference for incoming ones so that a frame recorded long ago is
        not accepted as the start of a new stream. They never go backwards.
        """
        if self._signing_key is None:
            return
        for state in self._links:
            for mav in (state.parser, state.encoder):
                mav.signing.timestamp = max(mav.signing.timestamp, timestamp)

    def drain(self) -> list[tuple[int, bytes]]:
        """Frames to send, as ``(link, frame)``, in order; empties the outbox."""
        out, self._outbox = self._outbox, []
        return out

    def send_statustext(self, severity: int, text: str) -> None:
        """Broadcast a STATUSTEXT on every link (chunked when over 50 characters)."""
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= STATUSTEXT_CHUNK_LEN:
            self._broadcast(ML.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._statustext_id = self._statustext_id % _UINT16_MAX + 1
        chunks = [
            raw[i : i + STATUSTEXT_CHUNK_LEN] for i in range(0, len(raw), STATUSTEXT_CHUNK_LEN)
        ]
        if len(chunks[-1]) == STATUSTEXT_CHUNK_LEN:
            chunks.append(b"")  # the last chunk must carry the terminating NUL
        for seq, chunk in enumerate(chunks):
            self._broadcast(
                ML.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq)
            )

    def set_fast_framing(self, on: bool) -> None:
        """Frame with :mod:`sitl_sim.mavlink.fastframe` (default) or, off, with pymavlink.

        Off is the reference path: every frame of every link packed by pymavlink's
        ``msg.pack`` (the same bytes, slower; the benchmark's baseline). Without
        pymavlink's C CRC the fast path is unavailable and this stays off.
        """
        self._fast_framing = bool(on) and FAST_FRAMING

    def _send(
        self, link: int, msg: Any, packed: dict[int, tuple[bytes, int]] | None = None
    ) -> None:
        """Queue ``msg`` for ``link`` with that link's sequence number (and signature).

        ``packed`` caches the wire body of each message id for this instant: when the
        same message goes to several links, it is packed once, and each link pays
        only for its own header, CRC and signature (:func:`fastframe.frame`). A
        :class:`Prepacked` message comes packed already.
        """
        state = self._links[link]
        encoder = state.encoder
        seq = encoder.seq
        if self._fast_framing:
            if type(msg) is Prepacked:
                frame = msg.frame(seq, self.system_id, self.component_id, encoder.signing)
            else:
                # (``msg.id`` would be wrong: BATTERY_STATUS and STATUSTEXT have an ``id`` field)
                msg_id = msg.get_msgId()
                first = None if packed is None else packed.get(msg_id)
                if first is None:
                    frame = msg.pack(encoder)
                    if packed is not None:
                        packed[msg_id] = (body_of(frame), msg.crc_extra)
                else:
                    frame = fast_frame(
                        msg_id,
                        first[1],
                        first[0],
                        seq,
                        self.system_id,
                        self.component_id,
                        encoder.signing,
                    )
        else:
            if type(msg) is Prepacked:
                msg = msg.message()
            frame = msg.pack(encoder)
        encoder.seq = (seq + 1) & 0xFF
        state.counters.tx_messages += 1
        self._outbox.append((link, frame))

    def _broadcast(self, msg: Any) -> None:
        packed: dict[int, tuple[bytes, int]] = {}
        for link in range(len(self._links)):
            self._send(link, msg, packed)

    def _emit_events(self, events: Sequence[_Event] | None = None) -> list[str]:
        """Say the vehicle's events (``events``, else those it has now); their texts."""
        said = []
        for event in self._vehicle.pop_events() if events is None else events:
            self.send_statustext(event.severity, event.text)
            said.append(event.text)
        return said

    def _log_limited(
        self, link: int, kind: str, level: int, text: str, *, exc: bool = False
    ) -> None:
        # A flood must not become a log flood: the first few, then every 1000th.
        key = (link, kind)
        count = self._log_counts.get(key, 0) + 1
        self._log_counts[key] = count
        if count <= 3 or count % 1000 == 0:
            log.log(level, "link %d: %s (occurrence %d)", link, text, count, exc_info=exc)
