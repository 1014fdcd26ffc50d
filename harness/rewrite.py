"""Datagram rewrites for :class:`harness.relay.LossyRelay` transforms.

:class:`EscDropout` makes one ESC fall silent inside ESC_STATUS: its rpm, voltage
and current read 0, which is what an autopilot reports for an ESC whose
telemetry timed out (PX4 zeroes the entry; ArduPilot stops updating it).
Switch it with :attr:`EscDropout.active`; frames are re-packed with their
original sequence number, system and component, so only the content changes.

:class:`MsgTap` only watches: which message ids crossed the relay, and when.
"""

from __future__ import annotations

import itertools
import time

from rotorlink.dialect import MAVLINK_MSG_ID_ESC_STATUS, mavlink, new_codec

__all__ = ["EscDropout", "MsgTap"]


class EscDropout:
    """A relay transform: ESC ``rotor`` (1-based) reports nothing while :attr:`active`."""

    def __init__(self, rotor: int) -> None:
        if not 1 <= rotor <= 4:
            raise ValueError(f"rotor must be 1..4, got {rotor}")
        self.rotor = rotor
        self.active = False
        self.rewritten = 0
        self._rx = new_codec(255, 0)
        self._tx = new_codec(1, 1)

    def __call__(self, data: bytes) -> bytes | None:
        # ESC_STATUS id 291 = 0x000123 at bytes 7..9 of a MAVLink 2 frame: skip the
        # parse for everything else (the relay thread carries 500 datagrams/s).
        if not self.active or len(data) < 10 or data[0] != 0xFD:
            return data
        if int.from_bytes(data[7:10], "little") != MAVLINK_MSG_ID_ESC_STATUS:
            return data
        self._rx.buf, self._rx.buf_index = bytearray(), 0
        self._rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        try:
            msgs = self._rx.parse_buffer(data) or []
        except mavlink.MAVError:
            return data
        out = bytearray()
        for msg in msgs:
            if msg.get_msgId() != MAVLINK_MSG_ID_ESC_STATUS or msg.index != 0:
                return data
            k = self.rotor - 1
            rpm, volt, cur = list(msg.rpm), list(msg.voltage), list(msg.current)
            rpm[k], volt[k], cur[k] = 0, 0.0, 0.0
            new = mavlink.MAVLink_esc_status_message(msg.index, msg.time_usec, rpm, volt, cur)
            self._tx.seq = msg.get_seq()
            self._tx.srcSystem, self._tx.srcComponent = msg.get_srcSystem(), msg.get_srcComponent()
            out += new.pack(self._tx)
        if not out:
            return data
        self.rewritten += 1
        return bytes(out)


class MsgTap:
    """A pass-through relay transform that records ``(monotonic time, message id)`` of
    every MAVLink 2 frame at the start of a datagram (the endpoints send one per datagram)."""

    def __init__(self) -> None:
        self.seen: list[tuple[float, int]] = []

    def __call__(self, data: bytes) -> bytes | None:
        if len(data) >= 10 and data[0] == 0xFD:
            self.seen.append((time.monotonic(), int.from_bytes(data[7:10], "little")))
        return data

    def count(self, msg_id: int, after_s: float, before_s: float = float("inf")) -> int:
        """Frames of ``msg_id`` seen in ``(after_s, before_s)`` (monotonic seconds)."""
        return sum(1 for t, m in list(self.seen) if m == msg_id and after_s < t < before_s)

    def longest_gap_s(self, msg_id: int, after_s: float) -> float:
        """The longest stretch (monotonic seconds) without ``msg_id`` after ``after_s``."""
        times = [t for t, m in list(self.seen) if m == msg_id and t > after_s]
        return max((b - a for a, b in itertools.pairwise(times)), default=0.0)
