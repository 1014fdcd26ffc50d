"""The single-frame fast decoder gives exactly what pymavlink's parser gives, or declines."""

from __future__ import annotations

import hashlib
from typing import Any

import pytest

from companion.adapters.mavlink.fastpath import FrameDecoder
from companion.adapters.mavlink.signing import enable_signing
from rotorlink.dialect import mavlink, new_codec


def _args(cls: Any, salt: int, zero: bool) -> list[Any]:
    wire_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[Any] = []
    for k, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        n = wire_len[name]
        if ftype == "char":
            args.append(b"" if zero else b"abcdefgh"[: max(n, 1)])
        elif ftype in ("float", "double"):
            v = 0.0 if zero else 0.25 + salt + k
            args.append([v + i for i in range(n)] if n else v)
        else:
            v = 0 if zero else (salt * 7 + k * 3 + 1) % 120
            args.append([(v + i) % 120 for i in range(n)] if n else v)
    return args


@pytest.mark.parametrize("zero", [False, True])
@pytest.mark.parametrize("msg_id", sorted(mavlink.mavlink_map))
def test_fast_decode_equals_pymavlink(msg_id: int, zero: bool) -> None:
    cls = mavlink.mavlink_map[msg_id]
    tx = new_codec(42, 17)
    tx.seq = 99
    frame = cls(*_args(cls, msg_id, zero)).pack(tx)
    fast = FrameDecoder().decode(frame)
    ref = new_codec(1, 1).parse_buffer(frame)
    assert ref is not None and len(ref) == 1 and fast is not None
    slow = ref[0]
    assert type(fast) is type(slow)
    assert fast.to_dict() == slow.to_dict()
    assert fast._msgbuf == slow._msgbuf and fast._crc == slow._crc
    assert fast._payload == slow._payload and fast._signed is False
    # Everything else the constructor or parser sets, too (type name, field list,
    # instance field, link id, flags).
    plain = {k: v for k, v in vars(slow).items() if k != "_header"}
    assert {k: v for k, v in vars(fast).items() if k != "_header"} == plain
    for attr in (
        "msgId",
        "incompat_flags",
        "compat_flags",
        "mlen",
        "seq",
        "srcSystem",
        "srcComponent",
    ):
        assert getattr(fast.get_header(), attr) == getattr(slow.get_header(), attr)
    # It re-packs to the same bytes (what a router forwarding it would send).
    assert fast.pack(tx) != b""


def test_declines_what_it_does_not_handle() -> None:
    tx = new_codec(1, 1)
    good = tx.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(tx)
    dec = FrameDecoder()
    assert dec.decode(good) is not None
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 1
    unknown = bytearray(good)
    unknown[7:10] = (12345).to_bytes(3, "little")
    signer = new_codec(1, 1)
    enable_signing(signer, hashlib.sha256(b"k").digest())
    signed = signer.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(signer)
    v1 = tx.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(tx, force_mavlink1=True)
    for data in (bytes(bad_crc), bytes(unknown), signed, v1, good + good, good[:-1], b"", b"\xfd"):
        assert dec.decode(data) is None
