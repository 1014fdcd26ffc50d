"""Unsigned MAVLink 2 framing for the emulator's high-rate streams.

pymavlink builds a message object and frames it in pure Python (about 10-25 us a
frame); at 250 Hz on two links that is a third of the emulator's budget. This
module frames a payload that the *dialect's own* ``struct`` layout packed, with
the dialect's CRC_EXTRA and pymavlink's C CRC, in a few microseconds, and
produces the same bytes as ``msg.pack(mav)`` (a test holds it to that, byte for
byte). Nothing here defines a message: layouts and CRC extras come from the
generated dialect module. Signed links keep using pymavlink's packer.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from rotorlink.dialect import mavlink

__all__ = ["FAST_FRAMING", "Prepacked", "frame_v2", "prepack", "with_seq"]

_ML: Any = mavlink
_CRC: Callable[[bytes, int], int] | None = getattr(_ML, "mcrf4xx", None)
#: False when pymavlink's C CRC (fastcrc) is missing: then every frame goes through
#: pymavlink, slower but identical.
FAST_FRAMING: Final = _CRC is not None

_HEADER: Final = struct.Struct("<BBBBBBBHB")
_CRC_FMT: Final = struct.Struct("<H")
_SEQ_OFFSET: Final = 4  # MAVLink 2 header: magic, len, incompat, compat, seq, ...


def frame_v2(
    msg_id: int, crc_extra: int, payload: bytes, seq: int, system_id: int, component_id: int
) -> bytes:
    """One unsigned MAVLink 2 frame around ``payload`` (trailing zeros trimmed, as pymavlink)."""
    assert _CRC is not None, "fast framing needs fastcrc"
    body = payload.rstrip(b"\x00") or payload[:1]
    header = _HEADER.pack(
        0xFD, len(body), 0, 0, seq, system_id, component_id, msg_id & 0xFFFF, msg_id >> 16
    )
    crc = _CRC(header[1:] + body + bytes((crc_extra,)), 0xFFFF)
    return header + body + _CRC_FMT.pack(crc)


@dataclass(frozen=True, slots=True)
class Prepacked:
    """A message as its dialect class, packed payload and constructor arguments.

    ``args`` (in the class's constructor order) rebuild the pymavlink message when
    a link needs what only pymavlink does (signing).
    """

    cls: Any
    payload: bytes
    args: tuple[Any, ...]

    def message(self) -> Any:
        """The equivalent pymavlink message object."""
        return self.cls(*self.args)

    def frame(self, seq: int, system_id: int, component_id: int) -> bytes:
        """The unsigned frame of this message."""
        return frame_v2(self.cls.id, self.cls.crc_extra, self.payload, seq, system_id, component_id)


def with_seq(frame: bytes, seq: int, crc_extra: int) -> bytes:
    """An unsigned MAVLink 2 ``frame`` with another sequence number (CRC recomputed)."""
    assert _CRC is not None
    out = bytearray(frame)
    out[_SEQ_OFFSET] = seq
    crc = _CRC(bytes(out[1:-2]), 0xFFFF)
    crc = _CRC(bytes((crc_extra,)), crc)
    out[-2] = crc & 0xFF
    out[-1] = crc >> 8
    return bytes(out)


def prepack(cls: Any, *args: Any) -> Prepacked:
    """Pack ``cls(*args)``'s payload with the dialect's layout, without building the object.

    ``args`` follow the class's ``fieldnames`` (constructor order); array fields are
    sequences of the declared length.
    """
    flat: list[Any] = []
    for index, length in _plan(cls):
        value = args[index]
        if length:
            if len(value) != length:
                raise ValueError(f"{cls.msgname}: array field needs {length} values")
            flat.extend(value)
        else:
            flat.append(value)
    return Prepacked(cls, cls.unpacker.pack(*flat), args)


_PLANS: dict[Any, tuple[tuple[int, int], ...]] = {}


def _plan(cls: Any) -> tuple[tuple[int, int], ...]:
    """(constructor argument index, array length or 0) in wire order, once per class."""
    plan = _PLANS.get(cls)
    if plan is None:
        position = {name: i for i, name in enumerate(cls.fieldnames)}
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        plan = tuple(
            # char[n] packs as one bytes value, other arrays element by element
            (position[name], 0 if types[name] == "char" else length)
            for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
        )
        _PLANS[cls] = plan
    return plan
