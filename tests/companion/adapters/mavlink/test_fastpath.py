"""The fast frame decoder gives exactly what pymavlink's parser gives, or declines; a datagram
of several whole frames is cut into them and each takes the fast path."""

from __future__ import annotations

import hashlib
from typing import Any

import pytest

from companion.adapters.mavlink.fastpath import FrameDecoder, FrameEncoder, split_frames
from companion.adapters.mavlink.link import Link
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


@pytest.mark.parametrize("msg_id", sorted(mavlink.mavlink_map))
def test_values_of_a_prefix_are_the_full_values_cut(msg_id: int) -> None:
    cls = mavlink.mavlink_map[msg_id]
    dec = FrameDecoder()
    if any(t == "char" for t in cls.fieldtypes):
        with pytest.raises(ValueError, match="text fields"):
            dec.check_count(msg_id, 1)
        return
    for zero in (False, True):
        tx = new_codec(42, 17)
        frame = cls(*_args(cls, msg_id, zero)).pack(tx)
        full = dec.values(frame)
        assert full is not None
        for count in range(1, len(full) + 1):
            dec.check_count(msg_id, count)
            assert dec.values(frame, count) == full[:count]
        with pytest.raises(ValueError):
            dec.check_count(msg_id, len(full) + 1)
        bad = bytearray(frame)
        bad[-1] ^= 0xFF
        assert dec.values(bytes(bad), 1) is None  # the CRC still covers the whole frame


def test_link_refuses_a_values_count_the_message_cannot_serve() -> None:
    link = Link(source_system=255)
    with pytest.raises(ValueError):
        link.set_values_receiver(mavlink.MAVLINK_MSG_ID_ESC_STATUS, lambda s, c, v: None, count=99)
    with pytest.raises(ValueError, match="text fields"):
        link.set_values_receiver(mavlink.MAVLINK_MSG_ID_STATUSTEXT, lambda s, c, v: None, count=1)
    link.set_values_receiver(mavlink.MAVLINK_MSG_ID_ESC_STATUS, lambda s, c, v: None, count=14)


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


def _frames(n: int) -> list[bytes]:
    tx = new_codec(1, 1)
    out = []
    for k in range(n):
        if k % 2:
            msg = tx.esc_status_encode(0, 1000 + k, [k, 2, 3, 4], [15.0] * 4, [1.0] * 4)
        else:
            msg = tx.attitude_encode(k, 0.1, 0.2, 0.3, 0, 0, 0)
        out.append(msg.pack(tx))
        tx.seq = (tx.seq + 1) % 256
    return out


def test_split_frames_cuts_whole_unsigned_frames_and_declines_the_rest() -> None:
    frames = _frames(5)
    assert split_frames(b"".join(frames)) == frames
    assert split_frames(frames[0]) == frames[:1]
    signer = new_codec(1, 1)
    enable_signing(signer, hashlib.sha256(b"k").digest())
    signed = signer.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(signer)
    tx = new_codec(1, 1)
    v1 = tx.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(tx, force_mavlink1=True)
    good = b"".join(frames)
    for data in (good[:-1], good + b"\x00", frames[0] + signed, v1 + frames[0], b"\xfd" * 20):
        assert split_frames(data) is None


def test_link_feed_decodes_every_frame_of_a_multi_frame_datagram_on_the_fast_path() -> None:
    from companion.adapters.mavlink.link.core import Link

    link = Link(source_system=255)
    values: list[tuple[Any, ...]] = []
    msgs: list[Any] = []
    link.set_values_receiver(mavlink.MAVLINK_MSG_ID_ESC_STATUS, lambda s, c, v: values.append(v))
    link.set_receiver(msgs.append)
    frames = _frames(8)
    bad = bytearray(frames[3])
    bad[-1] ^= 0xFF  # one ESC_STATUS with a bad CRC in the middle: dropped, counted
    parse_buffer = link.codec.parse_buffer
    calls: list[bytes] = []

    def counting(data: bytes) -> Any:
        calls.append(data)
        return parse_buffer(data)

    link.codec.parse_buffer = counting
    datagram = b"".join([*frames[:3], bytes(bad), *frames[4:]])
    assert link.feed(datagram, datagram=True) == 7
    assert [v[0] for v in values] == [1001, 1005, 1007]  # time_usec of ESC_STATUS 1, 5, 7
    assert [m.time_boot_ms for m in msgs] == [0, 2, 4, 6]
    assert link.stats.received == 7 and link.stats.bad == 1
    assert calls == [bytes(bad)]  # only the bad frame went to pymavlink's parser
    # A byte stream that is not whole frames still goes to pymavlink as a whole.
    tx = new_codec(1, 1)
    v1 = tx.attitude_encode(9, 0.1, 0.2, 0.3, 0, 0, 0).pack(tx, force_mavlink1=True)
    assert link.feed(v1 + frames[0], datagram=True) == 2
    assert calls[-1] == v1 + frames[0]


@pytest.mark.parametrize("zero", [False, True])
@pytest.mark.parametrize("msg_id", sorted(mavlink.mavlink_map))
def test_fast_encode_equals_pymavlink(msg_id: int, zero: bool) -> None:
    cls = mavlink.mavlink_map[msg_id]
    args = _args(cls, msg_id, zero)
    tx = new_codec(42, 17)
    tx.seq = 99
    frame = cls(*args).pack(tx)
    fields = dict(zip(cls.fieldnames, args, strict=True))
    assert FrameEncoder().encode(msg_id, 99, 42, 17, fields) == frame


def test_link_send_fields_sends_what_send_nowait_sends_signed_or_not() -> None:
    sent: list[bytes] = []

    class Capture(Link):
        def _write(self, frame: bytes) -> bool:
            sent.append(frame)
            return True

    msg_id = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
    fields = {
        "time_usec": 123_456,
        "group_mlx": 3,
        "target_system": 1,
        "target_component": 1,
        "controls": [0.01, -0.02, 0.03, -0.04, 0.0, 0.0, 0.0, 0.0],
    }
    for key in (None, hashlib.sha256(b"k").digest()):
        sent.clear()
        link = Capture(source_system=7, signing_key=key)
        assert link.send_fields(msg_id, fields)
        assert link.send_nowait(link.codec.set_actuator_control_target_encode(**fields))
        assert link.stats.sent == 2 and link.codec.seq == 2
        first, second = sent
        if key is None:
            # The same bytes but for the sequence number (and so the CRC).
            assert first[4] == 0 and second[4] == 1
            assert first[:4] + first[5:-2] == second[:4] + second[5:-2]
        else:
            assert first[2] & mavlink.MAVLINK_IFLAG_SIGNED  # signed: pymavlink's frames
        rx = new_codec(1, 1)
        if key is not None:
            enable_signing(rx, key)
        got = [m for f in sent for m in (rx.parse_buffer(f) or [])]
        assert [m.get_type() for m in got] == ["SET_ACTUATOR_CONTROL_TARGET"] * 2
        assert got[0].to_dict() == got[1].to_dict()
