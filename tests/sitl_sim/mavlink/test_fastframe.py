"""The emulator's fast framing gives exactly pymavlink's ``msg.pack(mav)`` bytes.

For every message of the dialect, signed and unsigned, at several sequence numbers
and signing timestamps; and for the whole face: a vehicle streaming on two links
emits the same bytes with fast framing as with every frame packed by pymavlink.
"""

from __future__ import annotations

import inspect
from typing import Any, cast

import pytest

from companion.adapters.mavlink.fastpath import split_frames
from rotorlink.dialect import mavlink, new_codec
from sitl_sim.mavlink import MavlinkVehicle, VehicleLike
from sitl_sim.mavlink.fastframe import FAST_FRAMING, body_of, frame, prepack
from tests.sitl_sim.fake_vehicle import FakeVehicle

pytestmark = pytest.mark.skipif(not FAST_FRAMING, reason="pymavlink's fastcrc is missing")

ML: Any = mavlink
KEY = bytes(range(7, 39))


def _args(cls: Any, salt: int, zero: bool) -> list[Any]:
    """Constructor arguments of ``cls``: varied values, or all zero (maximal trimming)."""
    wire_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[Any] = []
    for k, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        n = wire_len[name]
        if ftype == "char":
            args.append(b"" if zero else b"abcdefgh"[: max(n, 1)])
        elif ftype in ("float", "double"):
            v = 0.0 if zero else -0.75 + salt + k
            args.append([v + i for i in range(n)] if n else v)
        else:
            v = 0 if zero else (salt * 7 + k * 3 + 1) % 120
            args.append([(v + i) % 120 for i in range(n)] if n else v)
    return args


def _codec(signed: bool, link_id: int, timestamp: int) -> Any:
    mav = new_codec(42, 1)
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp
    return mav


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize("zero", [False, True], ids=["values", "zeros"])
@pytest.mark.parametrize("msg_id", sorted(ML.mavlink_map))
def test_fast_frame_equals_pymavlink_pack(msg_id: int, zero: bool, signed: bool) -> None:
    cls = ML.mavlink_map[msg_id]
    args = _args(cls, msg_id, zero)
    packed = prepack(cls, *args)
    # 2**48 + 5: pymavlink keeps the timestamp's low 48 bits on the wire.
    for seq, link_id, timestamp in ((0, 0, 1), (1, 3, 10**12), (255, 255, 2**48 + 5)):
        ref_mav = _codec(signed, link_id, timestamp)
        fast_mav = _codec(signed, link_id, timestamp)
        ref_mav.seq = seq
        want = cls(*args).pack(ref_mav)
        got = packed.frame(seq, 42, 1, fast_mav.signing if signed else None)
        assert got == want
        assert fast_mav.signing.timestamp == ref_mav.signing.timestamp
        # Re-framing another frame's body (the per-instant cache) gives the same too.
        again = _codec(signed, link_id, timestamp)
        reframed = frame(msg_id, cls.crc_extra, body_of(want), seq, 42, 1, again.signing)
        assert reframed == want


@pytest.mark.parametrize("msg_id", sorted(ML.mavlink_map))
def test_prepack_takes_the_constructor_defaults(msg_id: int) -> None:
    cls = ML.mavlink_map[msg_id]
    required = [
        p
        for p in inspect.signature(cls.__init__).parameters.values()
        if p.name != "self" and p.default is inspect.Parameter.empty
    ]
    args = _args(cls, msg_id, False)[: len(required)]
    mav = new_codec(42, 1)
    assert prepack(cls, *args).frame(0, 42, 1) == cls(*args).pack(mav)


def test_prepack_refuses_a_short_array() -> None:
    with pytest.raises(ValueError, match="ESC_STATUS"):
        prepack(ML.MAVLink_esc_status_message, 0, 1, [1, 2, 3], [1.0] * 4, [1.0] * 4)


def _set_rate(core: MavlinkVehicle, link: int, msg_id: int, hz: float, mav: Any) -> None:
    cmd = ML.MAVLink_command_long_message(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
    core.receive(link, cmd.pack(mav))


def _run(fast: bool, key: bytes | None) -> list[tuple[int, bytes]]:
    vehicle = FakeVehicle()
    core = MavlinkVehicle(
        cast(VehicleLike, vehicle), n_links=2, signing_key=key, signing_timestamp=10**12
    )
    core.set_fast_framing(fast)
    gcs = new_codec(255, 190)
    if key is not None:
        gcs.signing.secret_key = key
        gcs.signing.sign_outgoing = True
        gcs.signing.timestamp = 10**12 + 1000
    for link in range(2):
        for msg_id in (291, 375, 30):  # ESC_STATUS, ACTUATOR_OUTPUT_STATUS, ATTITUDE
            _set_rate(core, link, msg_id, 250.0, gcs)
    vehicle.arm(True)
    core.send_statustext(6, "a broadcast on every link " * 4)  # chunked: 3 frames per link
    out: list[tuple[int, bytes]] = []
    while core.time_s < 2.0:
        core.advance_to(core.time_s + 0.02)
        out += core.drain()
    return out


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_face_fast_framing_emits_pymavlink_bytes(key: bytes | None) -> None:
    fast = _run(True, key)
    ref = _run(False, key)
    assert len(fast) > 2 * 2 * 250 * 3  # two links, two seconds, three 250 Hz streams
    assert fast == ref
    # And pymavlink reads every frame back (signature checked on the signed run).
    rx = new_codec(255, 190)
    if key is not None:
        rx.signing.secret_key = key
        rx.signing.timestamp = 10**12
    ids = set()
    for link, data in fast:
        if link != 0:
            continue
        msgs = rx.parse_buffer(data)
        assert msgs is not None and len(msgs) == 1 and msgs[0].get_msgId() >= 0
        ids.add(msgs[0].get_msgId())
    assert {291, 375, 30, ML.MAVLINK_MSG_ID_STATUSTEXT} <= ids


def test_split_frames_of_the_face_output() -> None:
    frames = [data for link, data in _run(True, None) if link == 1][:50]
    assert split_frames(b"".join(frames)) == frames


@pytest.mark.parametrize("autopilot", ["generic", "ardupilot", "px4"])
def test_personalities_fast_framing_emits_pymavlink_bytes(autopilot: str) -> None:
    from sitl_sim.mavlink import HomePosition
    from sitl_sim.personality.select import build_face
    from sitl_sim.vehicle import SimVehicle

    def run(fast: bool) -> list[tuple[int, bytes]]:
        face = build_face(
            autopilot,
            SimVehicle(seed=3, noise="realistic"),
            n_links=2,
            signing_key=KEY,
            signing_timestamp=10**12,
            home=HomePosition(47.0, 8.0, 400.0),
        )
        face.set_fast_framing(fast)
        gcs = new_codec(255, 190)
        gcs.signing.secret_key = KEY
        gcs.signing.sign_outgoing = True
        gcs.signing.timestamp = 10**12 + 1000
        for msg_id in (291, 375, 36, 32, 2):  # + SERVO_OUTPUT_RAW, LOCAL_POSITION_NED, SYSTEM_TIME
            _set_rate(face, 1, msg_id, 50.0, gcs)
        out: list[tuple[int, bytes]] = []
        while face.time_s < 1.0:
            face.advance_to(face.time_s + 0.02)
            out += face.drain()
        return out

    fast = run(True)
    assert len(fast) > 200 and fast == run(False)
