"""The harness itself: the relay does what its profile says, the fuzzer what it claims.

Real UDP sockets on localhost, no processes; fast.
"""

from __future__ import annotations

import itertools
import math
import socket
import time

import pytest

from harness.fuzz import KINDS, MavFuzzer
from harness.relay import CLEAN, LinkProfile, LossyRelay, split_frames
from harness.rewrite import EscDropout
from rotorlink.dialect import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    mavlink,
    new_codec,
)

pytestmark = pytest.mark.integration  # real sockets

N = 2000


class _Ends:
    """A 'vehicle' socket sending to the relay and a 'companion' socket behind it."""

    def __init__(self, profile: LinkProfile, seed: int = 1) -> None:
        self.comp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.comp.bind(("127.0.0.1", 0))
        self.comp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.veh.bind(("127.0.0.1", 0))
        self.relay = LossyRelay(self.comp.getsockname()[1], profile, seed=seed)

    def send_up(self, n: int, spacing_s: float = 0.0) -> None:
        for i in range(n):
            self.veh.sendto(i.to_bytes(4, "big"), ("127.0.0.1", self.relay.vehicle_port))
            if spacing_s:
                time.sleep(spacing_s)

    def recv(self, sock: socket.socket, quiet_s: float = 0.3) -> list[tuple[float, int]]:
        got: list[tuple[float, int]] = []
        sock.settimeout(quiet_s)
        while True:
            try:
                data, _ = sock.recvfrom(100)
            except TimeoutError:
                return got
            got.append((time.monotonic(), int.from_bytes(data[:4], "big")))

    def close(self) -> None:
        self.relay.close()
        self.comp.close()
        self.veh.close()


@pytest.fixture
def ends() -> object:
    made: list[_Ends] = []

    def make(profile: LinkProfile, seed: int = 1) -> _Ends:
        made.append(_Ends(profile, seed))
        return made[-1]

    yield make
    for e in made:
        e.close()


def test_clean_relay_carries_both_ways_and_follows_a_new_vehicle_port(ends: object) -> None:
    e: _Ends = ends(CLEAN)  # type: ignore[operator]
    e.send_up(50)
    got = e.recv(e.comp)
    assert [s for _, s in got] == list(range(50))
    # The companion answers the relay, which knows the vehicle by now.
    peer = ("127.0.0.1", e.relay.companion_side_port)
    e.comp.sendto(b"\0\0\0\7", peer)
    assert [s for _, s in e.recv(e.veh)] == [7]
    # A rebooted vehicle (new source port) is followed.
    old = e.veh
    e.veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    e.veh.bind(("127.0.0.1", 0))
    old.close()
    e.send_up(1)
    e.recv(e.comp)
    e.comp.sendto(b"\0\0\0\x09", peer)
    assert [s for _, s in e.recv(e.veh)] == [9]


def _frames(n: int, *, signed: bool = False) -> list[bytes]:
    """``n`` NAMED_VALUE_FLOAT frames (value = index), MAVLink 2 (signed if asked)."""
    codec = new_codec(1, AUTOPILOT_COMPONENT_ID)
    if signed:
        codec.signing.secret_key = bytes(range(32))
        codec.signing.sign_outgoing = True
        codec.signing.timestamp = 1
    return [
        mavlink.MAVLink_named_value_float_message(0, b"N", float(i)).pack(codec) for i in range(n)
    ]


def _values(data: bytes) -> list[int]:
    codec = new_codec(255, 0)
    return [int(m.value) for m in codec.parse_buffer(data) or []]


def test_split_frames_finds_each_frame_and_keeps_what_is_not_one() -> None:
    plain, signed = _frames(3), _frames(2, signed=True)
    # A MAVLink 1 HEARTBEAT's shape (0xFE, 9-byte payload): only the lengths matter here.
    one = b"\xfe\x09" + bytes(4) + bytes(9) + b"\x00\x00"
    assert one[0] == 0xFE
    data = b"".join(plain + signed) + one + b"\x01\x02junk"
    assert split_frames(data) == [*plain, *signed, one, b"\x01\x02junk"]
    assert split_frames(plain[0][:7]) == [plain[0][:7]]  # a cut frame is one unit
    assert split_frames(b"") == []


def test_a_batched_datagram_is_judged_frame_by_frame_and_survivors_go_on_together(
    ends: object,
) -> None:
    # Clean: the datagram arrives as it was sent.
    e: _Ends = ends(CLEAN)  # type: ignore[operator]
    batch = b"".join(_frames(12))
    e.veh.sendto(batch, ("127.0.0.1", e.relay.vehicle_port))
    e.comp.settimeout(2.0)
    assert e.comp.recvfrom(65536)[0] == batch
    assert e.relay.stats("up").received == 12

    # Lossy: each frame has its own fate; what is left of one datagram is one datagram.
    lossy: _Ends = ends(LinkProfile(loss=0.5), 7)  # type: ignore[operator]
    kept: list[list[int]] = []
    for _ in range(40):
        lossy.veh.sendto(batch, ("127.0.0.1", lossy.relay.vehicle_port))
        lossy.comp.settimeout(0.3)
        try:
            kept.append(_values(lossy.comp.recvfrom(65536)[0]))
        except TimeoutError:
            kept.append([])  # all twelve lost: nothing to send
    st = lossy.relay.stats("up")
    assert st.received == 40 * 12
    assert sum(map(len, kept)) == 40 * 12 - st.lost
    assert all(k == sorted(k) for k in kept)  # in their order
    sizes = {len(k) for k in kept}
    assert len(sizes) > 3 and max(sizes) < 12  # partial datagrams, not all or nothing


def test_loss_and_duplication_rates_match_the_profile(ends: object) -> None:
    e: _Ends = ends(LinkProfile(loss=0.2, duplicate=0.05))  # type: ignore[operator]
    e.send_up(N)
    got = [s for _, s in e.recv(e.comp)]
    st = e.relay.stats("up")
    assert st.received == N
    # Binomial: 5 sigma bands around the configured probabilities.
    for count, p, n in ((st.lost, 0.2, N), (st.duplicated, 0.05, N - st.lost)):
        assert abs(count - p * n) < 5 * math.sqrt(n * p * (1 - p)), (count, p, n)
    assert len(got) == N - st.lost + st.duplicated
    assert len(set(got)) == N - st.lost


def test_bursty_loss_comes_in_runs(ends: object) -> None:
    # Same mean loss (1/6) as independent loss would give, but in runs of mean 1/exit = 5.
    prof = LinkProfile(burst_enter=0.04, burst_exit=0.2, burst_loss=1.0)
    e: _Ends = ends(prof)  # type: ignore[operator]
    e.send_up(N)
    seen = {s for _, s in e.recv(e.comp)}
    lost = [i not in seen for i in range(N)]
    runs = [k for k in _run_lengths(lost)]
    assert e.relay.stats("up").burst_lost == sum(lost) > 0
    assert sum(runs) / len(runs) > 2.5  # independent loss at 1/6 gives about 1.2


def _run_lengths(flags: list[bool]) -> list[int]:
    out, n = [], 0
    for f in flags:
        if f:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out + ([n] if n else [])


def test_latency_and_jitter_delay_and_reorder(ends: object) -> None:
    e: _Ends = ends(LinkProfile(latency_s=0.03, jitter_s=0.02))  # type: ignore[operator]
    sent_at = time.monotonic()
    e.send_up(200, spacing_s=0.002)
    got = e.recv(e.comp)
    assert len(got) == 200
    assert got[0][0] - sent_at >= 0.009  # never earlier than latency - jitter
    order = [s for _, s in got]
    assert order != sorted(order)  # 40 ms of jitter over 2 ms spacing reorders
    assert e.relay.stats("up").late > 0


def test_cut_drops_everything_until_restore(ends: object) -> None:
    e: _Ends = ends(CLEAN)  # type: ignore[operator]
    e.relay.cut()
    e.send_up(20)
    assert e.recv(e.comp) == []
    assert e.relay.stats("up").cut == 20
    e.relay.restore()
    e.send_up(5)
    assert len(e.recv(e.comp)) == 5


def test_same_seed_same_fate(ends: object) -> None:
    prof = LinkProfile(loss=0.3)
    fates = []
    for _ in range(2):
        e: _Ends = ends(prof, 42)  # type: ignore[operator]
        e.send_up(300)
        fates.append(sorted(s for _, s in e.recv(e.comp)))
    assert fates[0] == fates[1]


def _parse_all(frames: list[bytes]) -> list[object]:
    codec = new_codec(255, 0)
    out: list[object] = []
    for data in frames:
        codec.buf, codec.buf_index = bytearray(), 0
        codec.expected_length = mavlink.HEADER_LEN_V1 + 2
        out += [m for m in codec.parse_buffer(data) or [] if m.get_msgId() >= 0]
    return out


@pytest.mark.parametrize("target", ["companion", "vehicle"])
def test_fuzzer_is_seeded_and_its_kinds_are_what_they_claim(target: str) -> None:
    a = list(MavFuzzer(5, target).frames(600))  # type: ignore[arg-type]
    assert a == list(MavFuzzer(5, target).frames(600))  # type: ignore[arg-type]
    assert a != list(MavFuzzer(6, target).frames(600))  # type: ignore[arg-type]
    for kind in KINDS:
        only = MavFuzzer(9, target, weights={k: float(k == kind) for k in KINDS})  # type: ignore[arg-type]
        frames = list(only.frames(200))
        valid = _parse_all(frames)
        if kind == "absurd":
            # Correct CRC: every one decodes, and carries the impersonated source.
            assert len(valid) == 200
            comp = AUTOPILOT_COMPONENT_ID if target == "companion" else COMPANION_COMPONENT_ID
            assert all(m.get_srcComponent() == comp for m in valid)  # type: ignore[attr-defined]
        elif kind in ("bitflip", "bad_crc", "truncated"):
            assert valid == [], kind


def test_absurd_companion_frames_carry_absurd_values() -> None:
    fuzz = MavFuzzer(3, "companion", weights={k: float(k == "absurd") for k in KINDS})
    msgs = _parse_all(list(fuzz.frames(400)))
    esc = [m for m in msgs if m.get_type() == "ESC_STATUS"]  # type: ignore[attr-defined]
    assert any(any(not math.isfinite(c) for c in m.current) for m in esc)  # type: ignore[attr-defined]
    assert any(any(r < 0 for r in m.rpm) for m in esc)  # type: ignore[attr-defined]
    times = [m.time_usec for m in esc]  # type: ignore[attr-defined]
    assert any(b < a for a, b in itertools.pairwise(times))  # jumps back
    assert max(times) > 10**12  # and far forward


def test_esc_dropout_zeroes_one_esc_and_keeps_the_header() -> None:
    codec = new_codec(1, 1)
    codec.seq = 77
    msg = mavlink.MAVLink_esc_status_message(
        0, 123456, [6000, 6100, 6200, 6300], [15.0] * 4, [5.0, 5.1, 5.2, 5.3]
    )
    frame = msg.pack(codec)
    drop = EscDropout(2)
    assert drop(frame) == frame  # inactive: untouched
    drop.active = True
    (out,) = _parse_all([drop(frame) or b""])
    assert out.rpm == [6000, 0, 6200, 6300]  # type: ignore[attr-defined]
    assert out.current[1] == 0.0 and out.current[2] == pytest.approx(5.2)  # type: ignore[attr-defined]
    assert out.get_seq() == 77 and out.time_usec == 123456  # type: ignore[attr-defined]
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    ).pack(codec)
    assert drop(hb) == hb
