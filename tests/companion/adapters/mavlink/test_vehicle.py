"""The vehicle proxy against a fake autopilot over real UDP, and its pure bits in memory."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import random
from collections.abc import AsyncIterator, Callable, Coroutine
from contextlib import asynccontextmanager
from typing import Any, TypeVar

import pytest

from companion.adapters.mavlink.fastpath import split_frames
from companion.adapters.mavlink.link import UdpLink, open_link
from companion.adapters.mavlink.memory import memory_link_pair
from companion.adapters.mavlink.vehicle import (
    CommandRequest,
    Vehicle,
    VehicleConfig,
    open_vehicle,
)
from companion.errors import ConfigError, VehicleError
from companion.telemetry import (
    ActuatorReport,
    AirDataReport,
    AttitudeReport,
    CommandAckReport,
    EscInfoReport,
    EscReport,
    ExtendedStateReport,
    HeartbeatReport,
    PositionReport,
    StatusTextReport,
)
from rotorlink.dialect import (
    COMPANION_COMPONENT_ID,
    MAV_CMD_USER_1,
    MODE_DIAG_HOVER,
    MODE_POSHOLD,
    mavlink,
    new_codec,
)
from rotorlink.stacks import ArduCopterMode, Px4MainMode, px4_custom_mode

from .fake_autopilot import FakeAutopilot
from .udp_peer import UdpPeer

T = TypeVar("T")
FAST = VehicleConfig(
    heartbeat_period_s=0.1,
    vehicle_timeout_s=0.5,
    stream_silence_s=0.3,
    stream_retry_max_s=1.0,
    command_timeout_s=0.2,
)


def run(coro: Coroutine[Any, Any, T], timeout_s: float = 20.0) -> T:
    async def bounded() -> T:
        async with asyncio.timeout(timeout_s):
            return await coro

    return asyncio.run(bounded())


async def until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110 - polling state of the code under test
            await asyncio.sleep(0.01)


async def next_of(sub: Any, kind: type[T], timeout_s: float = 5.0) -> T:
    async with asyncio.timeout(timeout_s):
        while True:
            report = await sub.get()
            if isinstance(report, kind):
                return report


@asynccontextmanager
async def flying(
    config: VehicleConfig = FAST, **fake_kwargs: Any
) -> AsyncIterator[tuple[Vehicle, FakeAutopilot]]:
    """A proxy on udpin:127.0.0.1:0 and a fake autopilot sending to it."""
    async with open_link("udpin:127.0.0.1:0", source_system=1) as link:
        assert isinstance(link, UdpLink)
        fake = await FakeAutopilot.open(link.local_address[1], **fake_kwargs)
        async with asyncio.TaskGroup() as tg:
            fake_task = tg.create_task(fake.run())
            try:
                async with open_vehicle(link, config) as vehicle:
                    yield vehicle, fake
            finally:
                fake_task.cancel()
                fake.close()


# -- over real UDP -----------------------------------------------------------------------------
@pytest.mark.integration
def test_detects_vehicle_adopts_sysid_and_heartbeats_as_companion() -> None:
    async def main() -> None:
        async with flying(sysid=7) as (vehicle, fake):
            assert await vehicle.wait_detected(5) == 7
            assert vehicle.link.source_system == 7
            await until(lambda: len(fake.of_type("HEARTBEAT")) >= 2)
            hb = fake.of_type("HEARTBEAT")[-1]
            assert (hb.get_srcSystem(), hb.get_srcComponent()) == (7, COMPANION_COMPONENT_ID)
            assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
            assert vehicle.heartbeat is not None and vehicle.heartbeat.armed
            assert vehicle.heartbeat.custom_mode == MODE_POSHOLD
            assert vehicle.connected

    run(main())


@pytest.mark.integration
def test_requests_streams_and_translates_them() -> None:
    async def main() -> None:
        async with flying() as (vehicle, fake):
            with vehicle.subscribe() as sub:
                esc = await next_of(sub, EscReport)
                act = await next_of(sub, ActuatorReport)
                info = await next_of(sub, EscInfoReport)
                att = await next_of(sub, AttitudeReport)
                pos = await next_of(sub, PositionReport)
                ext = await next_of(sub, ExtendedStateReport)
                air = await next_of(sub, AirDataReport)
            requested = fake.intervals_requested()
            assert requested[mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE] == pytest.approx(5e5)
            assert air.pressure_pa == pytest.approx(95461.0, rel=1e-6)
            assert air.temperature_c == pytest.approx(22.5)
            assert requested[mavlink.MAVLINK_MSG_ID_ESC_STATUS] <= 1e6 / 100
            assert requested[mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS] <= 1e6 / 100
            assert requested[mavlink.MAVLINK_MSG_ID_ESC_STATUS] == pytest.approx(5000)
            for msg_id in (
                mavlink.MAVLINK_MSG_ID_ESC_INFO,
                mavlink.MAVLINK_MSG_ID_ATTITUDE,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
            ):
                assert 1e6 / 50 <= requested[msg_id] <= 1e6 / 1
            # Generic autopilot: no ArduPilot alternatives asked for.
            assert mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4 not in requested
            assert esc.rpm == (9000.0, 9100.0, 9200.0, 9300.0)
            assert esc.voltage_v == (15.5,) * 4 and esc.current_a[3] == pytest.approx(11.5)
            assert 0 < esc.time_s < 10 and esc.source == "ESC_STATUS"
            assert act.command == pytest.approx((0.5, 0.51, 0.52, 0.53))
            assert info.temperature_c[:2] == pytest.approx((45.12, 46.0))
            assert math.isnan(info.temperature_c[2]) and info.failure_flags == (0, 0, 4, 0)
            assert (att.roll_rad, att.yaw_rad) == pytest.approx((0.01, 1.5))
            assert (pos.z_m, pos.vx_m_s) == pytest.approx((-5.0, 0.1))
            assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

    run(main())


@pytest.mark.integration
def test_rerequests_after_reboot_and_after_silence() -> None:
    async def main() -> None:
        async with flying() as (vehicle, fake):
            esc_id = mavlink.MAVLINK_MSG_ID_ESC_STATUS
            await until(lambda: esc_id in fake.intervals_s)
            with vehicle.subscribe(kinds=(EscReport,)) as sub:
                while (await next_of(sub, EscReport)).time_s < 2.0:
                    pass  # let the vehicle's boot time grow first
                before = len(fake.seen(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL))
                fake.reboot()  # boot time restarts, every stream forgotten
                await until(lambda: esc_id in fake.intervals_s)
                await until(lambda: vehicle.reboots >= 1)
                await until(lambda: len(fake.intervals_s) == 7)  # every stream is back
                assert len(fake.seen(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)) >= before + 7
                while (report := await next_of(sub, EscReport)).time_s > 1.5:
                    pass  # reports queued before the reboot
                assert report.time_s < 1.5

    run(main())


@pytest.mark.integration
def test_rerequests_only_the_silent_stream() -> None:
    async def main() -> None:
        async with flying() as (_vehicle, fake):
            esc_id = mavlink.MAVLINK_MSG_ID_ESC_STATUS
            await until(lambda: len(fake.intervals_s) >= 6)
            await asyncio.sleep(0.5)
            att_id = mavlink.MAVLINK_MSG_ID_ATTITUDE
            await until(lambda: att_id in fake.intervals_s)
            set_interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            n_att = sum(1 for c in fake.seen(set_interval) if int(c.params[0]) == att_id)
            n_esc = sum(1 for c in fake.seen(set_interval) if int(c.params[0]) == esc_id)
            del fake.intervals_s[att_id]
            await until(lambda: att_id in fake.intervals_s)
            assert (
                sum(1 for c in fake.seen(set_interval) if int(c.params[0]) == att_id) == n_att + 1
            )
            assert sum(1 for c in fake.seen(set_interval) if int(c.params[0]) == esc_id) == n_esc

    run(main())


@pytest.mark.integration
def test_heartbeat_gap_counts_as_reboot() -> None:
    async def main() -> None:
        async with flying() as (vehicle, fake):
            await vehicle.wait_detected(5)
            await until(lambda: len(fake.intervals_s) >= 6)
            fake.silent = True
            await until(lambda: not vehicle.connected)
            fake.silent = False
            await until(lambda: vehicle.reboots >= 1)
            assert vehicle.connected

    run(main())


@pytest.mark.integration
def test_command_long_retries_with_confirmation_and_returns_result() -> None:
    async def main() -> None:
        async with flying(config=dataclasses.replace(FAST, request_streams=False)) as (
            vehicle,
            fake,
        ):
            await vehicle.wait_detected(5)
            fake.drop_copies[mavlink.MAV_CMD_DO_SET_MODE] = 2
            assert await vehicle.set_mode(MODE_DIAG_HOVER) == mavlink.MAV_RESULT_ACCEPTED
            copies = fake.seen(mavlink.MAV_CMD_DO_SET_MODE)
            assert [c.confirmation for c in copies] == [0, 1, 2]
            assert copies[0].params[:2] == (1.0, float(MODE_DIAG_HOVER))
            assert copies[0].target == (1, 1)
            await until(lambda: fake.custom_mode == MODE_DIAG_HOVER)

            fake.results[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert await vehicle.set_mode(MODE_POSHOLD) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED

            fake.drop_copies[mavlink.MAV_CMD_NAV_LAND] = 99
            with pytest.raises(VehicleError):
                await vehicle.command_long(mavlink.MAV_CMD_NAV_LAND, retries=2, timeout_s=0.05)
            assert len(fake.seen(mavlink.MAV_CMD_NAV_LAND)) == 3

            # IN_PROGRESS: no retransmission, the final ACK is awaited past timeout_s.
            fake.in_progress_s[mavlink.MAV_CMD_NAV_TAKEOFF] = 0.3
            result = await vehicle.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
            assert result == mavlink.MAV_RESULT_ACCEPTED
            assert len(fake.seen(mavlink.MAV_CMD_NAV_TAKEOFF)) == 1

    run(main())


@pytest.mark.integration
def test_px4_set_mode_takes_the_verdict_after_the_provisional_accept() -> None:
    # PX4 answers DO_SET_MODE with ACCEPTED and then its verdict (measured on the SIH
    # SITL: "0 then 1" for OFFBOARD without setpoints); the verdict is the result.
    async def main() -> None:
        cfg = dataclasses.replace(FAST, request_streams=False)
        async with flying(config=cfg, autopilot=mavlink.MAV_AUTOPILOT_PX4) as (vehicle, fake):
            await vehicle.wait_detected(5)
            await until(lambda: vehicle.stack.name == "px4")
            fake.provisional.add(mavlink.MAV_CMD_DO_SET_MODE)
            offboard = px4_custom_mode(Px4MainMode.OFFBOARD)
            fake.results[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert await vehicle.set_mode(offboard) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            fake.results[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_ACCEPTED
            assert await vehicle.set_mode(offboard) == mavlink.MAV_RESULT_ACCEPTED
            # One ACK only (the emulator): its result, after the verdict window.
            fake.provisional.clear()
            fake.results[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_DENIED
            assert await vehicle.set_mode(offboard) == mavlink.MAV_RESULT_DENIED
            assert len(fake.seen(mavlink.MAV_CMD_DO_SET_MODE)) == 3

    run(main())


@pytest.mark.integration
def test_incoming_command_and_senders() -> None:
    async def main() -> None:
        async with flying(sysid=3) as (vehicle, _fake):
            await vehicle.wait_detected(5)
            gcs = await UdpPeer.open(system=255, component=190)
            gcs.target = ("127.0.0.1", vehicle.link.local_address[1])  # type: ignore[attr-defined]
            with vehicle.subscribe(kinds=(CommandRequest,)) as sub:
                gcs.send(
                    gcs.codec.command_long_encode(
                        3, COMPANION_COMPONENT_ID, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0
                    )
                )
                gcs.send(
                    gcs.codec.command_long_encode(3, 1, MAV_CMD_USER_1, 0, 1, 0, 0, 0, 0, 0, 0)
                )
                req = await sub.get()
                assert isinstance(req, CommandRequest)
                assert (req.command, req.params[0]) == (MAV_CMD_USER_1, 1.0)
                assert (req.source_system, req.source_component) == (255, 190)
                await asyncio.sleep(0.05)
                assert sub.get_nowait() is None  # the copy for the autopilot is not ours
            # The proxy replies to the last valid sender on its udpin link (the GCS here).
            vehicle.send_command_ack(
                MAV_CMD_USER_1, mavlink.MAV_RESULT_ACCEPTED, target_system=255, target_component=190
            )
            ack = await gcs.expect("COMMAND_ACK")
            assert (ack.command, ack.result, ack.target_system, ack.target_component) == (
                MAV_CMD_USER_1,
                0,
                255,
                190,
            )
            vehicle.send_offsets([0.01, -0.02, 0.03, -0.04])
            off = await gcs.expect("SET_ACTUATOR_CONTROL_TARGET")
            assert off.group_mlx == 3 and (off.target_system, off.target_component) == (3, 1)
            assert off.controls[:4] == pytest.approx([0.01, -0.02, 0.03, -0.04])
            assert off.controls[4:] == [0.0] * 4
            vehicle.send_named_float("RH_VERDICT", 1.0)
            nvf = await gcs.expect("NAMED_VALUE_FLOAT")
            assert (nvf.name, nvf.value) == ("RH_VERDICT", 1.0)
            gcs.close()

    run(main())


@pytest.mark.integration
def test_ardupilot_alternative_sources() -> None:
    async def main() -> None:
        async with flying(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) as (vehicle, fake):
            with vehicle.subscribe() as sub:

                async def from_source(kind: type[T], source: str) -> T:
                    while True:
                        r = await next_of(sub, kind)
                        if getattr(r, "source", None) == source:
                            return r

                esc = await from_source(EscReport, "ESC_TELEMETRY_1_TO_4")
                act = await from_source(ActuatorReport, "SERVO_OUTPUT_RAW")
            requested = fake.intervals_requested()
            assert requested[mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4] <= 1e6 / 100
            assert requested[mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW] <= 1e6 / 100
            assert esc.rpm == (9000.0, 9100.0, 9200.0, 9300.0)
            assert esc.voltage_v == pytest.approx((15.5,) * 4)
            assert esc.current_a == pytest.approx((10.0, 10.5, 11.0, 11.5))
            assert 0 < esc.time_s < 10  # estimated from the timestamped streams
            assert act.command == pytest.approx((0.5, 0.51, 0.52, 1.0))  # 2100 us clipped

    run(main())


def _beat(autopilot: Any) -> None:
    """One generic autopilot HEARTBEAT in POSHOLD from the in-memory autopilot end."""
    autopilot.send_nowait(
        autopilot.codec.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_GENERIC,
            0,
            MODE_POSHOLD,
            mavlink.MAV_STATE_ACTIVE,
        )
    )


# -- in memory --------------------------------------------------------------------------------
def test_statustext_chunking_round_trip_and_reassembly() -> None:
    async def main() -> None:
        autopilot, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            _beat(autopilot)
            await vehicle.wait_detected(2)
            for text, frames in (("RH: short", 1), ("x" * 100, 3), ("RH: " + "y" * 116, 3)):
                n0 = autopilot._queue.qsize()
                assert vehicle.send_statustext(mavlink.MAV_SEVERITY_WARNING, text) == frames
                got = []
                while (m := autopilot.recv_nowait()) is not None:
                    if m.get_type() == "STATUSTEXT":
                        got.append(m)
                del n0
                assert len(got) == frames
                assert "".join(m.text for m in got) == text
                assert len({m.id for m in got}) == 1 and (got[0].id == 0) == (frames == 1)
                assert [m.chunk_seq for m in got] == list(range(frames))
            # The vehicle's chunked text arrives as one report.
            with vehicle.subscribe(kinds=(StatusTextReport,)) as sub:
                long = "Diag refused: vehicle not in steady POSHOLD (speed 0.8 m/s > 0.3 m/s)"
                for seq in range(2):
                    part = long[seq * 50 : seq * 50 + 50].encode()
                    autopilot.send_nowait(
                        autopilot.codec.statustext_encode(
                            mavlink.MAV_SEVERITY_WARNING, part, 77, seq
                        )
                    )
                report = await asyncio.wait_for(sub.get(), 2)
                assert isinstance(report, StatusTextReport)
                assert (report.text, report.severity) == (long, mavlink.MAV_SEVERITY_WARNING)

    run(main())


def test_slow_consumer_drops_old_telemetry_never_acks() -> None:
    async def main() -> None:
        autopilot, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            _beat(autopilot)
            await vehicle.wait_detected(2)
            with vehicle.subscribe(maxsize=50) as sub:
                c = autopilot.codec
                for i in range(500):
                    autopilot.send_nowait(
                        c.esc_status_encode(0, i * 5000, [i] * 4, [15.0] * 4, [9.0] * 4)
                    )
                    if i == 10:
                        autopilot.send_nowait(
                            c.command_ack_encode(
                                mavlink.MAV_CMD_DO_SET_MODE,
                                mavlink.MAV_RESULT_ACCEPTED,
                                0,
                                0,
                                1,
                                COMPANION_COMPONENT_ID,
                            )
                        )
                    if i % 100 == 0:
                        await asyncio.sleep(0)
                await until(
                    lambda: (e := vehicle.latest(EscReport)) is not None and e.rpm[0] == 499.0
                )
                items = []
                while (r := sub.get_nowait()) is not None:
                    items.append(r)
                assert len(items) <= 50 and sub.dropped > 0
                assert any(
                    isinstance(r, CommandAckReport) and r.command == mavlink.MAV_CMD_DO_SET_MODE
                    for r in items
                )
                escs = [r for r in items if isinstance(r, EscReport)]
                assert escs[-1].rpm[0] == 499.0  # the newest survived
                assert [r.rpm[0] for r in escs] == sorted(r.rpm[0] for r in escs)

    run(main())


def test_ignores_other_systems_and_components() -> None:
    async def main() -> None:
        autopilot, us = memory_link_pair()
        gimbal, _ = memory_link_pair(a_system=1, a_component=154)
        other, _ = memory_link_pair(a_system=9)
        async with open_vehicle(us, FAST) as vehicle:
            _beat(autopilot)
            await vehicle.wait_detected(2)
            with vehicle.subscribe(kinds=(AttitudeReport, HeartbeatReport)) as sub:
                for src in (gimbal, other):
                    us.feed(src.encode(src.codec.attitude_encode(1, 0.9, 0, 0, 0, 0, 0)))
                    us.feed(
                        src.encode(
                            src.codec.heartbeat_encode(
                                mavlink.MAV_TYPE_QUADROTOR,
                                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                0,
                                ArduCopterMode.LAND,
                                mavlink.MAV_STATE_ACTIVE,
                            )
                        )
                    )
                autopilot.send_nowait(autopilot.codec.attitude_encode(2, 0.1, 0, 0, 0, 0, 0))
                report = await asyncio.wait_for(sub.get(), 2)
                assert isinstance(report, AttitudeReport) and report.roll_rad == pytest.approx(0.1)
                assert sub.get_nowait() is None
            assert vehicle.system_id == 1

    run(main())


def test_command_before_detection_is_vehicle_error() -> None:
    async def main() -> None:
        _, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            with pytest.raises(VehicleError):
                await vehicle.set_mode(MODE_POSHOLD)
            with pytest.raises(VehicleError):
                await vehicle.wait_detected(0.05)
            assert not vehicle.send_offsets([0.0] * 4)

    run(main())


def test_subscription_ends_when_link_closes() -> None:
    async def main() -> int:
        autopilot, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            sub = vehicle.subscribe()
            _beat(autopilot)
            await vehicle.wait_detected(2)
            us.close()
            return len([r async for r in sub])

    assert run(main()) >= 1


def test_statustext_said_while_the_vehicle_is_gone_is_sent_when_it_is_back() -> None:
    # A session's report made while the vehicle reboots would go into a dead link:
    # the ground station hears the companion only through the vehicle.
    now = [100.0]

    async def main() -> None:
        autopilot, us = memory_link_pair()

        def texts() -> list[str]:
            out = []
            while (m := autopilot.recv_nowait()) is not None:
                if m.get_type() == "STATUSTEXT":
                    out.append(str(m.text))
            return out

        async with open_vehicle(us, FAST, clock=lambda: now[0]) as vehicle:
            _beat(autopilot)
            await vehicle.wait_detected(2)
            assert vehicle.send_statustext(mavlink.MAV_SEVERITY_INFO, "RH: before") == 1
            assert texts() == ["RH: before"]
            now[0] += FAST.vehicle_timeout_s + 0.1  # no heartbeat since: gone
            assert not vehicle.connected
            assert vehicle.send_statustext(mavlink.MAV_SEVERITY_WARNING, "RH: aborted") == 0
            long = "RH: inconclusive: " + "z" * 60  # chunked when sent
            assert vehicle.send_statustext(mavlink.MAV_SEVERITY_WARNING, long) == 0
            await asyncio.sleep(0.05)
            assert texts() == []
            _beat(autopilot)  # back
            await until(lambda: vehicle.reboots >= 1)
            await asyncio.sleep(0.05)
            got = texts()
            assert got[0] == "RH: aborted"
            assert "".join(got[1:]) == long
            assert vehicle.send_statustext(mavlink.MAV_SEVERITY_INFO, "RH: after") == 1
            assert texts() == ["RH: after"]

    run(main())


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        VehicleConfig(fast_rate_hz=0)
    with pytest.raises(ConfigError):
        VehicleConfig(rotor_count=0)


def test_senders_after_link_closed_do_not_raise() -> None:
    async def main() -> None:
        autopilot, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            _beat(autopilot)
            await vehicle.wait_detected(2)
            assert vehicle.send_offsets([0.0] * 4)
            us.close()
            assert not vehicle.send_offsets([0.0] * 4)
            assert vehicle.send_statustext(mavlink.MAV_SEVERITY_INFO, "RH: bye") == 0
            assert not vehicle.send_named_float("RH_VERDICT", 4.0)
            with pytest.raises(VehicleError):
                await vehicle.set_mode(MODE_POSHOLD)

    run(main())


def test_heartbeat_takes_the_detected_system_id() -> None:
    async def main() -> None:
        autopilot, us = memory_link_pair(a_system=5, b_system=1)
        async with open_vehicle(us, FAST) as vehicle:
            # Announced before detection (routers wait to hear from us) ...
            first = await asyncio.wait_for(autopilot.recv(), 2)
            assert (
                first.get_type() == "HEARTBEAT"
                and first.get_srcComponent() == COMPANION_COMPONENT_ID
            )
            _beat(autopilot)
            await vehicle.wait_detected(2)
            # ... and with the vehicle's system id from detection on.
            async with asyncio.timeout(2):
                while (msg := await autopilot.recv()).get_srcSystem() != 5:
                    pass
            assert (
                msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == COMPANION_COMPONENT_ID
            )

    run(main())


def test_bare_payload_path_gives_the_same_reports_as_message_objects() -> None:
    # ESC_STATUS and ACTUATOR_OUTPUT_STATUS in whole-frame datagrams skip pymavlink's
    # objects (Link.set_values_receiver); the same frames as a byte stream take the
    # object path. Both must produce identical reports, filter the same senders and
    # mark the same streams as seen.
    rng = random.Random(7)
    senders = [(1, 1)] * 6 + [(1, 154), (9, 1)]
    frames: list[bytes] = []
    codecs = {s: new_codec(*s) for s in set(senders)}
    for k in range(400):
        codec = codecs[rng.choice(senders)]
        if k % 2:
            msg = codec.esc_status_encode(
                rng.choice([0, 0, 0, 1]),
                1_000_000 + 4000 * k,
                [rng.randrange(-10, 12000) for _ in range(4)],
                [rng.choice([15.1, math.nan, 0.0, 14.9]) for _ in range(4)],
                [rng.uniform(0, 30) for _ in range(4)],
            )
        else:
            actuators = [rng.uniform(-1, 1) for _ in range(4)] + [0.0] * 28
            msg = codec.actuator_output_status_encode(1_000_000 + 4000 * k, 0xF, actuators)
        frames.append(msg.pack(codec))
        codec.seq = (codec.seq + 1) % 256

    # Several whole frames per datagram (the emulator's batched links): 1 to 7 each.
    batches: list[bytes] = []
    k = 0
    while k < len(frames):
        n = rng.randint(1, 7)
        batches.append(b"".join(frames[k : k + n]))
        k += n

    async def reports(mode: str) -> tuple[list[Any], dict[int, float]]:
        autopilot, us = memory_link_pair()
        tick = itertools.count()
        async with open_vehicle(us, FAST, clock=lambda: float(next(tick))) as vehicle:
            _beat(autopilot)
            await vehicle.wait_detected(2)
            parsed = 0
            parse_buffer = us.codec.parse_buffer

            def counting(data: bytes) -> Any:
                nonlocal parsed
                parsed += 1
                return parse_buffer(data)

            us.codec.parse_buffer = counting
            with vehicle.subscribe(kinds=(EscReport, ActuatorReport)) as sub:
                if mode == "datagrams":
                    for f in frames:
                        us.feed(f, datagram=True)
                elif mode == "batched":
                    for b in batches:
                        us.feed(b, datagram=True)
                else:
                    for f in frames:
                        us.feed(f)  # a byte stream: pymavlink's parser and objects
                got = sub.take_all()
            us.codec.parse_buffer = parse_buffer
            seen = {k: v for k, v in vehicle._last_seen_s.items() if k in (291, 375)}
        assert us.stats.received >= len(frames)
        # Whole frames, one or several per datagram, never reach pymavlink's parser.
        assert (parsed == 0) == (mode != "stream")
        return got, seen

    bare, bare_seen = run(reports("datagrams"))
    batched, batched_seen = run(reports("batched"))
    objects, objects_seen = run(reports("stream"))
    assert len(bare) > 200 and max(len(split_frames(b) or []) for b in batches) > 1
    assert repr(bare) == repr(objects)  # repr: NaN == NaN, and field types shown
    assert repr(batched) == repr(objects) and batched_seen == objects_seen
    assert [type(x) for r in bare if isinstance(r, EscReport) for x in r.rpm] == [
        float for r in objects if isinstance(r, EscReport) for _ in r.rpm
    ]
    assert bare_seen == objects_seen and len(bare_seen) == 2


def test_slot_builders_build_what_the_dataclass_constructors_build() -> None:
    # The receive path builds its two 250 Hz reports through the slots' setters;
    # what it builds must be the same frozen report, defaults and all.
    from companion.adapters.mavlink.vehicle.decode import (
        _actuator_report,
        _esc_report,
        _slot_builder,
    )

    t = (1.0, 2.0, math.nan, 4.0)
    esc = _esc_report(0.5, 1.5, t, (15.0,) * 4, (2.0,) * 4)
    ref = EscReport(received_s=0.5, time_s=1.5, rpm=t, voltage_v=(15.0,) * 4, current_a=(2.0,) * 4)
    assert type(esc) is EscReport
    assert dataclasses.astuple(esc) == dataclasses.astuple(ref)
    assert esc.source == "ESC_STATUS" and esc.sample_count == ()
    act = _actuator_report(0.5, 1.5, t, "SERVO_OUTPUT_RAW")
    assert dataclasses.astuple(act) == dataclasses.astuple(
        ActuatorReport(received_s=0.5, time_s=1.5, command=t, source="SERVO_OUTPUT_RAW")
    )
    assert _actuator_report(0.0, 0.0, ()) == ActuatorReport(received_s=0.0, time_s=0.0, command=())
    with pytest.raises(dataclasses.FrozenInstanceError):
        esc.time_s = 2.0  # type: ignore[misc]
    assert hash(_actuator_report(0.0, 1.0, (0.5,))) == hash(ActuatorReport(0.0, 1.0, (0.5,)))

    @dataclasses.dataclass(frozen=True, slots=True)
    class Factory:
        xs: list[int] = dataclasses.field(default_factory=list)

    with pytest.raises(TypeError):
        _slot_builder(Factory)
