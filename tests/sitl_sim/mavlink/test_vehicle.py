"""Unit tests of the emulator's sans-I/O MAVLink core against an in-memory vehicle."""

from __future__ import annotations

import itertools
import random
import struct
from typing import Any

import pytest

from rotorlink.dialect import (
    ACTUATOR_GROUP_DIAG,
    COMPANION_COMPONENT_ID,
    MAVLINK_MSG_ID_ESC_STATUS,
    MODE_DIAG_HOVER,
    MODE_POSHOLD,
    mavlink,
    new_codec,
)
from sitl_sim.mavlink import MavlinkVehicle
from sitl_sim.mavlink.streams import StreamSchedule
from tests.sitl_sim.fake_vehicle import FakeVehicle

GCS = (255, 190)
COMPANION = (1, COMPANION_COMPONENT_ID)
KEY = bytes(range(32))


class Peer:
    """A MAVLink endpoint on one link of the core: encodes what it sends, decodes what it gets."""

    def __init__(
        self, core: MavlinkVehicle, link: int, ident: tuple[int, int], key: bytes | None = None
    ):
        self.core, self.link = core, link
        self.enc = new_codec(*ident)
        self.dec = new_codec(*ident)
        if key is not None:
            for mav in (self.enc, self.dec):
                mav.signing.secret_key = key
                mav.signing.timestamp = 10**12
            self.enc.signing.sign_outgoing = True
        self.received: list[Any] = []

    def send(self, msg: Any) -> None:
        frame = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) % 256
        self.core.receive(self.link, frame)

    def take(self, frames: list[tuple[int, bytes]]) -> None:
        for link, frame in frames:
            if link == self.link:
                self.received.extend(self.dec.parse_buffer(frame) or [])

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]


def deliver(core: MavlinkVehicle, *peers: Peer) -> None:
    frames = core.drain()
    for peer in peers:
        peer.take(frames)


def command(peer: Peer, cmd: int, *params: float, target: tuple[int, int] = (1, 1)) -> None:
    p = [*params, *([0.0] * (7 - len(params)))]
    peer.send(mavlink.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p))


def set_interval(peer: Peer, msg_id: int, interval_us: float) -> None:
    command(peer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)


@pytest.fixture
def setup() -> tuple[MavlinkVehicle, FakeVehicle, Peer, Peer]:
    vehicle = FakeVehicle()
    core = MavlinkVehicle(vehicle, n_links=2)
    gcs = Peer(core, 0, GCS)
    companion = Peer(core, 1, COMPANION)
    return core, vehicle, gcs, companion


def test_heartbeat_at_1hz_in_simulated_time_on_every_link(setup: Any) -> None:
    core, vehicle, gcs, companion = setup
    core.advance_to(10.0)
    deliver(core, gcs, companion)
    for peer in (gcs, companion):
        beats = peer.of_type("HEARTBEAT")
        assert len(beats) == 11  # t = 0, 1, ..., 10
        assert {(b.type, b.autopilot) for b in beats} == {(2, 0)}
        assert all(
            b.get_srcSystem() == 1 and b.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            for b in beats
        )
    assert vehicle.time_s == pytest.approx(10.0)


def test_message_interval_sets_a_per_link_rate_with_exact_timestamps(setup: Any) -> None:
    core, vehicle, gcs, companion = setup
    set_interval(companion, MAVLINK_MSG_ID_ESC_STATUS, 4000)  # 250 Hz on the companion's link only
    set_interval(companion, mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 4000)
    core.advance_to(2.0)
    deliver(core, gcs, companion)
    esc = companion.of_type("ESC_STATUS")
    assert 499 <= len(esc) <= 502
    steps = {b.time_usec - a.time_usec for a, b in itertools.pairwise(esc)}
    assert steps == {4000}
    assert len(companion.of_type("ACTUATOR_OUTPUT_STATUS")) == len(esc)
    assert len(gcs.of_type("ESC_STATUS")) <= 21  # default 10 Hz left alone there
    info = gcs.of_type("ESC_INFO")[-1]  # 1 Hz by default: temperatures in cdegC
    assert (info.count, list(info.temperature)) == (4, [4000, 4100, 4200, 4300])
    assert esc[-1].rpm == [5000, 5001, 5002, 5003] and esc[-1].current == [3.0] * 4
    # one noise draw per instant even with two streams due at once
    assert vehicle.esc_draws <= len(esc) + len(gcs.of_type("ESC_STATUS"))


def test_every_command_copy_is_acked_and_the_vehicle_sees_each(setup: Any) -> None:
    core, vehicle, gcs, _ = setup
    for _ in range(3):  # MAVSDK retries with the same confirmation
        command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    deliver(core, gcs)
    acks = gcs.of_type("COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)] * 3
    assert {(a.target_system, a.target_component) for a in acks} == {GCS}
    assert vehicle.calls == ["arm:True"] * 3


def test_refused_command_is_acked_with_reason_in_statustext(setup: Any) -> None:
    core, vehicle, gcs, companion = setup
    command(
        companion,
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        MODE_DIAG_HOVER,
    )  # DIAG_HOVER on the ground
    deliver(core, gcs, companion)
    (ack,) = companion.of_type("COMMAND_ACK")
    assert (ack.command, ack.result) == (
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
    )
    assert not gcs.of_type("COMMAND_ACK")  # the ACK goes back where the command came from
    texts = [t.text for t in gcs.of_type("STATUSTEXT")]
    assert any("not airborne" in t for t in texts)
    assert vehicle.mode == MODE_POSHOLD


def test_unknown_command_is_unsupported(setup: Any) -> None:
    core, _, gcs, _ = setup
    command(gcs, 31999)
    deliver(core, gcs)
    assert [(a.command, a.result) for a in gcs.of_type("COMMAND_ACK")] == [(31999, 3)]


def test_request_message_answers_on_the_requesting_link(setup: Any) -> None:
    core, _, gcs, companion = setup
    command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    deliver(core, gcs, companion)
    assert len(gcs.of_type("AUTOPILOT_VERSION")) == 1
    assert len(gcs.of_type("HOME_POSITION")) == 1
    assert not companion.of_type("AUTOPILOT_VERSION")


def test_companion_statustext_is_routed_to_the_ground_station_verbatim(setup: Any) -> None:
    core, _, gcs, companion = setup
    companion.send(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )
    )
    companion.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"RH: healthy"))
    deliver(core, gcs, companion)
    (text,) = gcs.of_type("STATUSTEXT")
    assert text.text == "RH: healthy"
    assert (text.get_srcSystem(), text.get_srcComponent()) == COMPANION
    (beat,) = gcs.of_type("HEARTBEAT")
    assert (beat.get_srcSystem(), beat.get_srcComponent(), beat.type) == (*COMPANION, 18)
    assert not companion.of_type("STATUSTEXT")  # not echoed back


def test_message_for_the_companion_is_forwarded_not_acted_on(setup: Any) -> None:
    core, vehicle, gcs, companion = setup
    companion.send(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )
    )
    assert vehicle.companion_beats == 1
    command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=COMPANION)
    deliver(core, gcs, companion)
    (fwd,) = companion.of_type("COMMAND_LONG")
    assert (fwd.get_srcSystem(), fwd.get_srcComponent()) == GCS
    assert vehicle.calls == []
    assert not gcs.of_type("COMMAND_ACK")


def test_message_for_another_system_is_not_acted_on(setup: Any) -> None:
    core, vehicle, gcs, _ = setup
    command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(7, 1))
    deliver(core, gcs)
    assert vehicle.calls == [] and not gcs.of_type("COMMAND_ACK")


def test_offsets_reach_the_vehicle_only_for_group_3_and_finite(setup: Any) -> None:
    _core, vehicle, _, companion = setup
    ctl = [0.01, 0.01, -0.01, -0.01, 0, 0, 0, 0]
    companion.send(
        mavlink.MAVLink_set_actuator_control_target_message(0, ACTUATOR_GROUP_DIAG, 1, 1, ctl)
    )
    companion.send(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, ctl))
    companion.send(
        mavlink.MAVLink_set_actuator_control_target_message(
            0, ACTUATOR_GROUP_DIAG, 1, 1, [float("nan")] * 8
        )
    )
    assert vehicle.offsets == [pytest.approx((0.01, 0.01, -0.01, -0.01))]


def test_parameter_protocol(setup: Any) -> None:
    core, vehicle, gcs, companion = setup
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
    deliver(core, gcs, companion)
    values = gcs.of_type("PARAM_VALUE")
    assert {v.param_id for v in values} == set(vehicle.params)
    assert {v.param_count for v in values} == {len(vehicle.params)}
    assert sorted(v.param_index for v in values) == list(range(len(vehicle.params)))

    gcs.received.clear()
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_M3_KT", 0.9, 9))
    deliver(core, gcs, companion)
    assert vehicle.params["SIM_M3_KT"] == pytest.approx(0.9)
    for peer in (gcs, companion):  # everyone learns the new value
        (value,) = peer.of_type("PARAM_VALUE")
        assert (value.param_id, value.param_value) == ("SIM_M3_KT", pytest.approx(0.9))

    gcs.received.clear()
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_M3_KT", -5.0, 9))
    deliver(core, gcs)
    (value,) = gcs.of_type("PARAM_VALUE")
    assert value.param_value == pytest.approx(0.9)  # refused: the unchanged value echoes
    assert gcs.of_type("STATUSTEXT")

    gcs.received.clear()
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"DIAG_TIMEOUT", -1))
    deliver(core, gcs)
    (value,) = gcs.of_type("PARAM_VALUE")
    assert value.param_value == pytest.approx(0.3)


def test_long_statustext_is_chunked() -> None:
    core = MavlinkVehicle(FakeVehicle(), n_links=1)
    gcs = Peer(core, 0, GCS)
    text = "x" * 120
    core.send_statustext(mavlink.MAV_SEVERITY_INFO, text)
    deliver(core, gcs)
    chunks = gcs.of_type("STATUSTEXT")
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert "".join(c.text for c in chunks) == text


def test_garbage_is_counted_and_a_valid_frame_after_it_still_works(setup: Any) -> None:
    core, vehicle, gcs, _ = setup
    rng = random.Random(3)
    good = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    ).pack(gcs.enc)
    core.receive(0, bytes(rng.randrange(256) for _ in range(300)))
    core.receive(0, good[:-5])  # truncated
    corrupted = bytearray(good)
    corrupted[12] ^= 0xFF
    core.receive(0, bytes(corrupted))  # CRC error
    core.receive(0, b"\x00\x01\x02" + good)  # garbage before a good frame, same datagram
    deliver(core, gcs)
    assert vehicle.calls == ["arm:True"]
    assert core.counters(0).rx_bad >= 2


def test_signing_rejects_unsigned_commands_and_signs_everything_out() -> None:
    vehicle = FakeVehicle()
    core = MavlinkVehicle(vehicle, n_links=1, signing_key=KEY, signing_timestamp=10**12)
    keyed = Peer(core, 0, GCS, key=KEY)
    unkeyed = Peer(core, 0, (250, 190))
    wrong = Peer(core, 0, (251, 190), key=bytes(32))
    command(unkeyed, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command(wrong, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    unkeyed.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_M1_KT", 0.5, 9))
    unkeyed.send(
        mavlink.MAVLink_set_actuator_control_target_message(
            0, ACTUATOR_GROUP_DIAG, 1, 1, [0.01] * 8
        )
    )
    assert vehicle.calls == [] and vehicle.offsets == []
    assert vehicle.params["SIM_M1_KT"] == 1.0
    assert core.counters(0).rx_rejected_signature == 4
    unkeyed.send(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )
    )  # heartbeats may pass
    assert core.counters(0).rx_rejected_signature == 4
    fake_companion = Peer(core, 0, COMPANION)  # ... but do not count as companion liveness
    fake_companion.send(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )
    )
    assert vehicle.companion_beats == 0
    Peer(core, 0, COMPANION, key=KEY).send(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )
    )
    assert vehicle.companion_beats == 1
    command(keyed, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert vehicle.calls == ["arm:True"]
    core.advance_to(1.0)
    frames = core.drain()
    assert frames and all(frame[2] & 0x01 for _, frame in frames)  # MAVLINK_IFLAG_SIGNED
    keyed.take(frames)
    assert [a.result for a in keyed.of_type("COMMAND_ACK")] == [mavlink.MAV_RESULT_ACCEPTED]


def test_stream_schedule_rate_is_exact_over_a_long_run() -> None:
    schedule = StreamSchedule()
    schedule.set_interval(0, 291, 1 / 300, 0.0)  # not a multiple of the 1 ms grid
    sent = 0
    for tick in range(1, 60_001):  # one minute on the 1 ms physics grid
        sent += len(schedule.pop_due(tick * 0.001))
    assert sent == 300 * 60 + 1
    schedule.set_interval(0, 291, 1 / 300, 60.0)  # a repeated request keeps the phase
    assert schedule.next_due_s() == pytest.approx(60.0 + 1 / 300, abs=1e-6)
    schedule.set_interval(0, 291, None, 60.0)
    assert schedule.next_due_s() == float("inf")


def test_frames_shared_between_links_carry_each_links_own_sequence_and_crc() -> None:
    core = MavlinkVehicle(FakeVehicle(), n_links=3)
    peers = [Peer(core, link, GCS) for link in range(3)]
    for peer in peers[:2]:
        set_interval(peer, MAVLINK_MSG_ID_ESC_STATUS, 4000)
    core.advance_to(0.5)
    frames = core.drain()
    for peer in peers:
        peer.dec.robust_parsing = False  # a CRC error would raise here
        peer.take(frames)
        seqs = [m.get_seq() for m in peer.received]
        assert seqs == [i % 256 for i in range(len(seqs))]
    assert len(peers[0].of_type("ESC_STATUS")) == len(peers[1].of_type("ESC_STATUS")) > 100
    a, b = peers[0].of_type("ESC_STATUS"), peers[1].of_type("ESC_STATUS")
    assert [m.time_usec for m in a] == [m.time_usec for m in b]


@pytest.mark.parametrize("signed", [False, True])
def test_fast_framed_streams_equal_pymavlink_frames(signed: bool) -> None:
    key = KEY if signed else None
    core = MavlinkVehicle(FakeVehicle(), n_links=2, signing_key=key, signing_timestamp=10**12)
    peers = [Peer(core, link, GCS, key=key) for link in range(2)]
    for peer in peers:
        set_interval(peer, MAVLINK_MSG_ID_ESC_STATUS, 4000)
        set_interval(peer, mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 4000)
    core.advance_to(0.2)
    frames = core.drain()
    checked = 0
    for link, frame in frames:
        (msg,) = peers[link].dec.parse_buffer(frame)
        if msg.get_type() not in ("ESC_STATUS", "ACTUATOR_OUTPUT_STATUS"):
            continue
        assert bool(frame[2] & 1) == signed
        if not signed:  # byte-for-byte what pymavlink would send
            ref = new_codec(1, 1)
            ref.seq = msg.get_seq()
            assert msg.pack(ref) == frame
        checked += 1
    assert checked > 150


def test_signing_clock_follows_the_wall_clock_and_rejects_old_new_streams() -> None:
    vehicle = FakeVehicle()
    core = MavlinkVehicle(vehicle, n_links=1, signing_key=KEY, signing_timestamp=10**12)
    hour = 360_000_000  # 10 us units
    core.set_signing_time(10**12 + hour)
    core.set_signing_time(10**12)  # never backwards
    stale = Peer(core, 0, (240, 190), key=KEY)  # a frame signed an hour before "now"
    command(stale, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert vehicle.calls == [] and core.counters(0).rx_rejected_signature == 1
    core.advance_to(0.01)
    (_, frame), *_ = core.drain()
    (stamp,) = struct.unpack("<Q", frame[-12:-6] + b"\x00\x00")
    assert stamp >= 10**12 + hour
