"""A fast decoder for the common case: whole, unsigned MAVLink 2 frames in a datagram.

pymavlink's ``parse_buffer`` is general (byte streams, MAVLink 1, signing, resync)
and costs about 20-30 us per message in CPython; at the 500+ messages per second
the diagnosis needs, that alone is several per cent of a small companion's core.
A UDP datagram from an autopilot normally holds exactly one complete frame, from
some senders (the emulator's batched links, radios and bridges) several whole
frames back to back: :func:`split_frames` cuts the latter into frames, and
:class:`FrameDecoder` decodes one frame directly into the *same* pymavlink message
objects (same classes, fields, header, ``_msgbuf``), and returns None for anything
else so the caller falls back to pymavlink's parser: signed or MAVLink 1 frames,
truncated frames, unknown ids, bad CRCs.

Notes
-----
Equivalence with pymavlink's ``decode`` is tested for every message of the dialect.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from typing import Any, Final

from rotorlink.dialect import mavlink

__all__ = ["FrameDecoder", "FrameEncoder", "split_frames", "wire_layout"]

_new: Final = object.__new__


def _crc16_python(data: bytes, crc: int) -> int:
    acc = mavlink.x25crc()
    acc.crc = crc
    acc.accumulate(data)
    return int(acc.crc)


#: CRC-16/MCRF4XX (MAVLink's X.25 checksum): the C implementation pymavlink itself
#: uses when it is installed, else pymavlink's Python one.
_crc16: Final[Callable[[bytes, int], int]] = mavlink.mcrf4xx or _crc16_python

_MAGIC_V2: Final = 0xFD
_HEADER_LEN: Final = 10
_CRC_LEN: Final = 2


def split_frames(data: bytes) -> list[bytes] | None:
    """The frames of ``data`` when it is whole unsigned MAVLink 2 frames back to back.

    None when anything else is in it: a MAVLink 1 or signed frame, a truncated
    frame, bytes between frames (the caller then parses the whole datagram as a
    byte stream). Only the length bytes are looked at: each frame's CRC is checked
    when it is decoded.
    """
    n = len(data)
    frames: list[bytes] = []
    start = 0
    while start < n:
        if n - start < _HEADER_LEN + _CRC_LEN or data[start] != _MAGIC_V2 or data[start + 2]:
            return None
        end = start + _HEADER_LEN + data[start + 1] + _CRC_LEN
        if end > n:
            return None
        frames.append(data[start:end])
        start = end
    return frames


class _Plan:
    """How to turn one message type's unpacked tuple into a message object."""

    __slots__ = (
        "build",
        "cls",
        "crc_extra",
        "names",
        "prefixes",
        "simple_order",
        "size",
        "slices",
        "strings",
        "template",
        "unpack",
        "unpack_from",
    )

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.names: tuple[str, ...] = tuple(cls.fieldnames)
        self.strings = any(t == "char" for t in cls.fieldtypes)
        # What the generated constructor sets besides the fields (type name, field
        # list, instance field, flags) is the same for every message of the class:
        # taken once from a throw-away instance and copied per message, which skips
        # the constructor chain (about a third of the decode). Messages with text
        # fields keep the constructor: it also decodes the text.
        self.template: dict[str, Any] | None = None
        if not self.strings:
            sample = cls(*([None] * len(self.names)))
            skip = {*self.names, "_header", "_msgbuf", "_payload", "_crc"}
            self.template = {k: v for k, v in vars(sample).items() if k not in skip}
        self.crc_extra = bytes([cls.crc_extra])
        self.unpack = cls.unpacker.unpack
        self.unpack_from = cls.unpacker.unpack_from
        self.size = cls.unpacker.size
        #: ``count`` -> (unpack, unpack_from, size) of the payload's first ``count``
        #: values in wire order (:meth:`prefix`).
        self.prefixes: dict[int, tuple[Any, Any, int]] = {}
        orders: list[int] = list(cls.orders)
        lengths: list[int] = list(cls.lengths)
        # ``lengths`` is in wire order; ``orders[i]`` is the wire position of the
        # i-th declared field (as pymavlink's decode uses them).
        starts = [sum(lengths[:k]) for k in range(len(lengths))]
        self.slices: list[tuple[int, int]] = [(starts[o], lengths[o]) for o in orders]
        self.simple_order: list[int] | None = (
            [starts[o] for o in orders] if all(n == 1 for n in lengths) else None
        )
        self.build: Callable[[tuple[Any, ...]], dict[str, Any]] | None = None
        if self.template is not None:
            self.build = _compile_builder(self.names, self.slices)

    def prefix(self, count: int) -> tuple[Any, Any, int]:
        """(unpack, unpack_from, size) of a struct over the first ``count`` values.

        Raises
        ------
        ValueError
            ``count`` is not within the payload's values, or the message has text
            fields (a text field is one value of many bytes: no prefix by count).
        """
        got = self.prefixes.get(count)
        if got is not None:
            return got
        fmt: str = self.cls.unpacker.format
        tokens = re.findall(r"(\d*)([a-zA-Z?])", fmt)
        if self.strings or any(code == "s" for _, code in tokens):
            raise ValueError(f"{self.cls.msgname}: text fields, no prefix unpacking")
        total = sum(int(k or 1) for k, _ in tokens)
        if not 1 <= count <= total:
            raise ValueError(f"{self.cls.msgname}: {count} values of {total}")
        parts, left = [], count
        for k, code in tokens:
            take = min(int(k or 1), left)
            parts.append(f"{take}{code}")
            left -= take
            if left == 0:
                break
        packer = struct.Struct(fmt[0] + "".join(parts))
        got = self.prefixes[count] = (packer.unpack, packer.unpack_from, packer.size)
        return got


def _compile_builder(
    names: tuple[str, ...], slices: list[tuple[int, int]]
) -> Callable[[tuple[Any, ...]], dict[str, Any]]:
    """A function from the unpacked tuple to the message's field dict, written out.

    One dict display with constant indices instead of a loop over the fields with a
    type test and a slice per field: generated once per message type, as
    :func:`collections.namedtuple` does, because per message it halves this step.
    """
    items = []
    for name, (start, length) in zip(names, slices, strict=True):
        if not name.isidentifier():
            raise ValueError(f"unexpected field name {name!r}")
        value = f"v[{start}]" if length == 1 else f"[*v[{start}:{start + length}]]"
        items.append(f"{name!r}: {value}")
    namespace: dict[str, Any] = {}
    exec(f"def build(v):\n    return {{{', '.join(items)}}}\n", namespace)
    builder: Callable[[tuple[Any, ...]], dict[str, Any]] = namespace["build"]
    return builder


def wire_layout(msg_id: int) -> dict[str, slice | int]:
    """Where each field of message ``msg_id`` sits in :meth:`FrameDecoder.decode_values`'
    ``values``: an index for a scalar, a slice for an array.

    Raises
    ------
    KeyError
        The dialect has no message ``msg_id``.
    """
    plan = _Plan(mavlink.mavlink_map[msg_id])
    return {
        name: start if length == 1 else slice(start, start + length)
        for name, (start, length) in zip(plan.names, plan.slices, strict=True)
    }


def _constructor_args(plan: _Plan, values: tuple[Any, ...]) -> list[Any]:
    """The generated constructor's arguments (declared order, arrays as lists)."""
    if plan.simple_order is not None:
        args: list[Any] = [values[i] for i in plan.simple_order]
    else:
        args = []
        for start, length in plan.slices:
            field = values[start]
            if length == 1 or isinstance(field, bytes):
                args.append(field)
            else:
                args.append(list(values[start : start + length]))
    return [a.rstrip(b"\x00") if isinstance(a, bytes) else a for a in args]


class FrameDecoder:
    """Decode single unsigned MAVLink 2 frames into pymavlink message objects."""

    def __init__(self) -> None:
        self._plans: dict[int, _Plan] = {}
        self._crc16: Callable[[bytes, int], int] = _crc16
        self._header = mavlink.MAVLink_header

    def _new_plan(self, msg_id: int) -> _Plan | None:
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is None:
            return None
        plan = self._plans[msg_id] = _Plan(cls)
        return plan

    def check_count(self, msg_id: int, count: int) -> None:
        """Refuse a ``count`` that :meth:`values` could not serve for ``msg_id``.

        Raises
        ------
        KeyError
            The dialect has no message ``msg_id``.
        ValueError
            See :meth:`_Plan.prefix`.
        """
        plan = self._plans.get(msg_id) or self._new_plan(msg_id)
        if plan is None:
            raise KeyError(msg_id)
        plan.prefix(count)

    def _checked(
        self, data: bytes, count: int | None = None
    ) -> tuple[_Plan, int, int, tuple[Any, ...]] | None:
        """(plan, msg_id, crc, unpacked payload in wire order) of one plain frame, else None.

        ``count``: only the payload's first ``count`` values (the CRC still covers
        the whole frame)."""
        n = len(data)
        if n < _HEADER_LEN + _CRC_LEN + 1 or data[0] != _MAGIC_V2 or data[2] != 0:
            return None
        if n != _HEADER_LEN + data[1] + _CRC_LEN:
            return None
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        plan = self._plans.get(msg_id) or self._new_plan(msg_id)
        if plan is None:
            return None
        crc = data[-2] | (data[-1] << 8)
        if self._crc16(data[1:-2] + plan.crc_extra, 0xFFFF) != crc:
            return None
        if count is None:
            unpack, unpack_from, size = plan.unpack, plan.unpack_from, plan.size
        else:
            unpack, unpack_from, size = plan.prefix(count)
        if n - _HEADER_LEN - _CRC_LEN >= size:
            # Straight from the frame (no payload copy); longer payloads' extra bytes
            # (extension fields) are left unread as before.
            return plan, msg_id, crc, unpack_from(data, _HEADER_LEN)
        # MAVLink 2 drops trailing zero bytes of the payload (one copy, not two:
        # both 250 Hz streams end in zeros).
        return plan, msg_id, crc, unpack(data[_HEADER_LEN:-_CRC_LEN].ljust(size, b"\x00"))

    def decode_values(self, data: bytes) -> tuple[int, int, int, tuple[Any, ...]] | None:
        """``(msg_id, src_system, src_component, values)`` of one plain frame, else None.

        ``values`` is the payload unpacked in wire order (see :func:`wire_layout`),
        with no message object built: for a receiver that turns its few hot message
        types into its own records directly. Declines exactly what :meth:`decode`
        declines.
        """
        checked = self._checked(data)
        if checked is None:
            return None
        return checked[1], data[5], data[6], checked[3]

    def values(self, data: bytes, count: int | None = None) -> tuple[Any, ...] | None:
        """:meth:`decode_values`' ``values`` alone (the header's addresses are
        ``data[5]`` and ``data[6]``), else None: one tuple fewer per message.

        ``count``: only the first ``count`` of them (a receiver that reads a few
        leading fields of a long payload: ACTUATOR_OUTPUT_STATUS carries 32
        actuators, a quadrotor's receiver reads 4), declining what :meth:`decode`
        declines all the same.
        """
        checked = self._checked(data, count)
        return None if checked is None else checked[3]

    def decode(self, data: bytes) -> Any | None:
        """The message in ``data``, or None when ``data`` is not exactly one plain frame."""
        checked = self._checked(data)
        if checked is None:
            return None
        plan, msg_id, crc, values = checked
        build, template = plan.build, plan.template
        if build is not None and template is not None:
            msg = _new(plan.cls)
            fields = msg.__dict__
            fields.update(template)
            fields.update(build(values))
        else:  # text fields: the constructor also decodes them
            msg = plan.cls(*_constructor_args(plan, values))
            fields = msg.__dict__
            fields["_signed"] = False
        fields["_msgbuf"] = bytearray(data)
        fields["_payload"] = data[6:-_CRC_LEN]
        fields["_crc"] = crc
        fields["_header"] = self._header(msg_id, 0, data[3], data[1], data[4], data[5], data[6])
        return msg


class FrameEncoder:
    """Pack unsigned MAVLink 2 frames from field values, without message objects.

    The bytes are pymavlink's own (``msg.pack``: trailing zero bytes of the payload
    dropped, at least one kept; tested against it for every message the service
    sends this way): about 2 us instead of 8 for the offsets the service sends at
    60 Hz. Signed frames are pymavlink's job (the link falls back to it).
    """

    def __init__(self) -> None:
        self._plans: dict[int, tuple[Any, tuple[str, ...], bytes, bytes]] = {}

    def _plan(self, msg_id: int) -> tuple[Any, tuple[str, ...], bytes, bytes]:
        plan = self._plans.get(msg_id)
        if plan is None:
            cls = mavlink.mavlink_map[msg_id]
            id_bytes = bytes((msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16))
            names = tuple(cls.ordered_fieldnames)  # wire order
            plan = self._plans[msg_id] = (cls.unpacker, names, id_bytes, bytes([cls.crc_extra]))
        return plan

    def encode(
        self, msg_id: int, seq: int, src_system: int, src_component: int, fields: dict[str, Any]
    ) -> bytes:
        """The frame of message ``msg_id`` with ``fields`` (every field by name, arrays as
        sequences of their full length).

        Raises
        ------
        KeyError
            The dialect has no message ``msg_id``, or a field is missing.
        """
        packer, names, id_bytes, crc_extra = self._plan(msg_id)
        flat: list[Any] = []
        for name in names:
            value = fields[name]
            if isinstance(value, (list, tuple)):
                flat.extend(value)
            else:
                flat.append(value)
        payload: bytes = packer.pack(*flat)
        payload = payload[: max(1, len(payload.rstrip(b"\x00")))]
        body = bytes((_MAGIC_V2, len(payload), 0, 0, seq, src_system, src_component)) + id_bytes
        body += payload
        crc = _crc16(body[1:] + crc_extra, 0xFFFF)
        return body + bytes((crc & 0xFF, crc >> 8))
