"""MAVLink 2 framing for the emulator's high-rate streams, signed or not.

pymavlink builds a message object and frames it in pure Python (about 10-25 us a
frame); at 250 Hz on two links that was a third of the emulator's budget. This
module frames a payload that the *dialect's own* ``struct`` layout packed, with
the dialect's CRC_EXTRA, pymavlink's C CRC (``x25crc``'s ``mcrf4xx``), the
link's sequence number and, on a signed link, pymavlink's signature (SHA-256 of
key + frame + link id + timestamp, the link's timestamp then bumped) in a few
microseconds, and produces the same bytes as ``msg.pack(mav)`` (tests hold it to
that, byte for byte, signed and unsigned). Nothing here defines a message:
layouts and CRC extras come from the generated dialect module.

A message that several links get at one instant is packed once
(:class:`Prepacked`, or the body of the first link's frame); each link then pays
only for its header, CRC and signature (:func:`frame`).
"""

from __future__ import annotations

import hashlib
import inspect
import struct
from collections.abc import Callable
from typing import Any, Final

from rotorlink.dialect import mavlink

__all__ = [
    "FAST_FRAMING",
    "Prepacked",
    "body_of",
    "frame",
    "frame_v2",
    "lead_packer",
    "prepack",
]

_ML: Any = mavlink
_CRC: Callable[[bytes, int], int] | None = getattr(_ML, "mcrf4xx", None)
#: False when pymavlink's C CRC (fastcrc) is missing: then every frame goes through
#: pymavlink, slower but identical.
FAST_FRAMING: Final = _CRC is not None

_HEADER_LEN: Final = 10
_IFLAG_SIGNED: Final = 0x01  # MAVLINK_IFLAG_SIGNED
_TIMESTAMP_MASK: Final = (1 << 48) - 1
_sha256: Final = hashlib.sha256
_pack_crc: Final = struct.Struct("<H").pack


def frame(
    msg_id: int,
    crc_extra: int,
    body: bytes,
    seq: int,
    system_id: int,
    component_id: int,
    signing: Any = None,
) -> bytes:
    """One MAVLink 2 frame of ``body`` (the payload with trailing zeros trimmed).

    ``signing``: pymavlink's ``MAVLink.signing`` state of the sending link, or None.
    When it signs outgoing frames, the frame is signed with its key, link id and
    timestamp, and the timestamp advances by one, as ``msg.pack(mav)`` does.
    """
    assert _CRC is not None, "fast framing needs fastcrc"
    signed = signing is not None and signing.sign_outgoing
    header = bytes(
        (
            0xFD,
            len(body),
            _IFLAG_SIGNED if signed else 0,
            0,
            seq,
            system_id,
            component_id,
            msg_id & 0xFF,
            (msg_id >> 8) & 0xFF,
            msg_id >> 16,
        )
    )
    crc = _CRC(body + bytes((crc_extra,)), _CRC(header[1:], 0xFFFF))
    out = header + body + crc.to_bytes(2, "little")
    if not signed:
        return out
    timestamp: int = signing.timestamp
    key: bytes = signing.secret_key
    out += bytes((signing.link_id,)) + (timestamp & _TIMESTAMP_MASK).to_bytes(6, "little")
    signing.timestamp = timestamp + 1
    return out + _sha256(key + out).digest()[:6]


def frame_v2(
    msg_id: int, crc_extra: int, payload: bytes, seq: int, system_id: int, component_id: int
) -> bytes:
    """One unsigned MAVLink 2 frame around ``payload`` (trailing zeros trimmed, as pymavlink)."""
    return frame(msg_id, crc_extra, _trim(payload), seq, system_id, component_id)


def body_of(packed_frame: bytes) -> bytes:
    """The (trimmed) payload of a MAVLink 2 frame, signed or not."""
    return packed_frame[_HEADER_LEN : _HEADER_LEN + packed_frame[1]]


def _trim(payload: bytes) -> bytes:
    # MAVLink 2 drops trailing zero bytes, but keeps at least one (pymavlink's _pack).
    return payload.rstrip(b"\x00") or payload[:1]


class Prepacked:
    """A message as its dialect class, packed payload and constructor arguments.

    ``args`` (in the class's constructor order) rebuild the pymavlink message when
    a link needs what only pymavlink does (no fastcrc, or the reference path).
    ``payload`` is the packed payload, or its start when the rest is zeros
    (:func:`lead_packer`); ``body`` is the payload as it goes on the wire (trailing
    zeros trimmed).
    """

    __slots__ = (
        "_crc0",
        "_head",
        "_ids",
        "_tail",
        "args",
        "body",
        "cls",
        "crc_extra",
        "msg_id",
        "payload",
    )

    def __init__(self, cls: Any, payload: bytes, args: tuple[Any, ...]) -> None:
        self.cls = cls
        self.payload = payload
        self.args = args
        body = self.body = payload.rstrip(b"\x00") or payload[:1]
        parts = _CLASS_PARTS.get(cls)
        if parts is None:
            parts = _CLASS_PARTS[cls] = _class_parts(cls)
        self.msg_id, self.crc_extra, self._ids, extra = parts
        # What every link's unsigned frame shares, made once per message: the
        # header bytes before (seq, sysid, compid) and their CRC, and the body with
        # CRC_EXTRA (the CRC's last input).
        self._head = _HEADS[len(body)]
        self._crc0 = _HEAD_CRCS[len(body)]
        self._tail = body + extra

    def message(self) -> Any:
        """The equivalent pymavlink message object."""
        return self.cls(*self.args)

    def frame(self, seq: int, system_id: int, component_id: int, signing: Any = None) -> bytes:
        """The frame of this message (signed when ``signing`` says so): :func:`frame`'s bytes."""
        if signing is not None and signing.sign_outgoing:
            return frame(
                self.msg_id, self.crc_extra, self.body, seq, system_id, component_id, signing
            )
        # The unsigned frame of :func:`frame`, from the parts made once: one frame per
        # link and stream instant is the emulator's commonest call.
        # The CRC runs on from the header's constant start (_crc0), over the rest of
        # the header and the body in one call.
        assert _CRC is not None, "fast framing needs fastcrc"
        rest = bytes((seq, system_id, component_id)) + self._ids
        return self._head + rest + self.body + _pack_crc(_CRC(rest + self._tail, self._crc0))


#: (magic, len, incompat_flags, compat_flags) of an unsigned MAVLink 2 header, by
#: payload length.
_HEADS: Final = tuple(bytes((0xFD, n, 0, 0)) for n in range(256))
#: The CRC of (len, incompat_flags, compat_flags), by payload length (the magic is not
#: in the CRC).
_HEAD_CRCS: Final = tuple(0 if _CRC is None else _CRC(h[1:], 0xFFFF) for h in _HEADS)
#: cls -> (msg_id, crc_extra, the header's three msgid bytes, CRC_EXTRA as a byte).
_CLASS_PARTS: dict[Any, tuple[int, int, bytes, bytes]] = {}


def _class_parts(cls: Any) -> tuple[int, int, bytes, bytes]:
    msg_id: int = cls.id
    crc_extra: int = cls.crc_extra
    ids = bytes((msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16))
    return msg_id, crc_extra, ids, bytes((crc_extra,))


def prepack(cls: Any, *args: Any) -> Prepacked:
    """Pack ``cls(*args)``'s payload with the dialect's layout, without building the object.

    ``args`` follow the class's ``fieldnames`` (constructor order); array fields are
    sequences of the declared length.

    Raises
    ------
    ValueError
        An array field of the wrong length.
    """
    packer = _PACKERS.get(cls)
    if packer is None:
        packer = _PACKERS[cls] = _compile_packer(cls)
    return Prepacked(cls, packer(*args), args)


_PACKERS: dict[Any, Callable[..., bytes]] = {}


def lead_packer(cls: Any, n_last: int) -> Callable[..., bytes]:
    """``pack(*wire_values) -> payload start``: ``cls``'s wire layout up to the first
    ``n_last`` values of its last field on the wire (an array), the rest left out.

    For a message whose last array is mostly zeros (ACTUATOR_OUTPUT_STATUS: 32 outputs,
    4 in use): the zeros are the tail MAVLink 2 trims, so ``Prepacked(cls, start, args)``
    makes the same body as the whole payload, for a fraction of the packing (the
    unused outputs were two thirds of that message's cost). The layout is the
    dialect's own format with the last count changed.

    Raises
    ------
    ValueError
        The last field on the wire is not an array of at least ``n_last`` values.
    """
    key = (cls, n_last)
    packer = _LEAD_PACKERS.get(key)
    if packer is None:
        fmt: str = cls.unpacker.format
        length = int(cls.array_lengths[-1])
        head, sep, tail = fmt.rpartition(str(length))
        if not (sep and 0 <= n_last <= length and len(tail) == 1 and tail.isalpha()):
            raise ValueError(f"{cls.msgname}: the last field on the wire is not a long array")
        packer = _LEAD_PACKERS[key] = struct.Struct(f"{head}{n_last}{tail}").pack
    return packer


_LEAD_PACKERS: dict[tuple[Any, int], Callable[..., bytes]] = {}


def _compile_packer(cls: Any) -> Callable[..., bytes]:
    """``pack(*constructor_args) -> payload`` for ``cls``, written out once per class.

    The dialect's ``unpacker`` takes the fields in wire order with arrays flattened;
    a generated function with constant positions does that reordering several times
    faster than a loop over the fields (as :func:`collections.namedtuple` does).
    """
    position = {name: i for i, name in enumerate(cls.fieldnames)}
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    # The constructor's defaults (the extension fields') are the packer's too.
    signature = inspect.signature(cls.__init__)
    namespace: dict[str, Any] = {"_pack": cls.unpacker.pack}
    params: list[str] = []
    for i, name in enumerate(cls.fieldnames):
        default = signature.parameters[name].default
        if default is inspect.Parameter.empty:
            params.append(f"a{i}")
        else:
            namespace[f"_d{i}"] = default
            params.append(f"a{i}=_d{i}")
    items: list[str] = []
    checks: list[str] = []
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        arg = f"a{position[name]}"
        if length and types[name] != "char":  # char[n] packs as one bytes value
            items.append(f"*{arg}")
            checks.append(f"len({arg}) != {int(length)}")
        else:
            items.append(arg)
    lines = [f"def pack({', '.join(params)}):"]
    if checks:
        lines += [
            f"    if {' or '.join(checks)}:",
            f"        raise ValueError({cls.msgname + ': an array field has the wrong length'!r})",
        ]
    lines.append(f"    return _pack({', '.join(items)})")
    exec("\n".join(lines) + "\n", namespace)
    packer: Callable[..., bytes] = namespace["pack"]
    return packer
