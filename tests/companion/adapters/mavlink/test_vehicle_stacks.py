"""The vehicle proxy speaks each stack: mode encoding, setpoints, parameters, PWM outputs.

In memory (the proxy's own code, no sockets): a peer plays ArduCopter or PX4
with the heartbeat and message units those stacks use.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Coroutine
from typing import Any, TypeVar

import pytest

from companion.adapters.mavlink.memory import memory_link_pair
from companion.adapters.mavlink.vehicle import (
    POSITION_YAW_RATE_TYPE_MASK,
    VehicleConfig,
    open_vehicle,
)
from companion.telemetry import ActuatorReport, EscReport
from rotorlink.dialect import COMPANION_COMPONENT_ID, mavlink, new_codec
from rotorlink.stacks import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    ArduCopterMode,
    Px4MainMode,
    Px4SubModeAuto,
    px4_custom_mode,
)

T = TypeVar("T")
FAST = VehicleConfig(heartbeat_period_s=0.1, command_timeout_s=0.1, command_retries=1)


def run(coro: Coroutine[Any, Any, T], timeout_s: float = 10.0) -> T:
    async def bounded() -> T:
        async with asyncio.timeout(timeout_s):
            return await coro

    return asyncio.run(bounded())


async def _recv(peer: Any, msg_type: str, timeout_s: float = 2.0) -> Any:
    async with asyncio.timeout(timeout_s):
        while True:
            m = peer.recv_nowait()
            if m is None:
                await asyncio.sleep(0.005)
            elif m.get_type() == msg_type:
                return m


def test_px4_set_mode_splits_main_and_sub_mode() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await vehicle.wait_detected(2)
            assert vehicle.stack.name == "px4"
            task = asyncio.create_task(
                vehicle.set_mode(px4_custom_mode(Px4MainMode.AUTO, Px4SubModeAuto.LOITER))
            )
            cmd = await _recv(peer, "COMMAND_LONG")
            while cmd.command != mavlink.MAV_CMD_DO_SET_MODE:
                cmd = await _recv(peer, "COMMAND_LONG")
            assert (cmd.param1, cmd.param2, cmd.param3) == (1.0, 4.0, 3.0)
            peer.send_nowait(
                peer.codec.command_ack_encode(
                    cmd.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, COMPANION_COMPONENT_ID
                )
            )
            assert await task == 0

    run(main())


def test_ardupilot_set_mode_sends_the_mode_number_and_streams_its_messages() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
                    ArduCopterMode.LOITER,
                    mavlink.MAV_STATE_STANDBY,
                )
            )
            await vehicle.wait_detected(2)
            asked: set[int] = set()
            async with asyncio.timeout(3.0):
                while mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW not in asked:
                    m = await _recv(peer, "COMMAND_LONG")
                    if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                        asked.add(int(m.param1))
                        peer.send_nowait(
                            peer.codec.command_ack_encode(
                                m.command,
                                mavlink.MAV_RESULT_ACCEPTED,
                                0,
                                0,
                                1,
                                COMPANION_COMPONENT_ID,
                            )
                        )
            assert mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4 in asked
            # ArduPilot DENIES these: never asked for.
            assert mavlink.MAVLINK_MSG_ID_ESC_STATUS not in asked
            assert mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS not in asked
            task = asyncio.create_task(vehicle.set_mode(int(ArduCopterMode.GUIDED)))
            cmd = await _recv(peer, "COMMAND_LONG")
            while cmd.command != mavlink.MAV_CMD_DO_SET_MODE:
                cmd = await _recv(peer, "COMMAND_LONG")
            assert (cmd.param1, cmd.param2) == (1.0, 4.0)
            peer.send_nowait(
                peer.codec.command_ack_encode(
                    cmd.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 1, COMPANION_COMPONENT_ID
                )
            )
            assert await task == 0

    run(main())


def test_position_target_holds_the_point_with_a_yaw_rate() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await vehicle.wait_detected(2)
            assert vehicle.send_position_target(1.5, -2.0, -10.0, 0.25)
            m = await _recv(peer, "SET_POSITION_TARGET_LOCAL_NED")
            assert m.type_mask == POSITION_YAW_RATE_TYPE_MASK == 1528
            assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
            assert (m.target_system, m.target_component) == (1, 1)
            assert (m.x, m.y, m.z) == pytest.approx((1.5, -2.0, -10.0))
            assert m.yaw_rate == pytest.approx(0.25)

    run(main())


def test_read_param_returns_the_value_or_none_when_absent() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
                    ArduCopterMode.LOITER,
                    mavlink.MAV_STATE_STANDBY,
                )
            )
            await vehicle.wait_detected(2)

            async def answer() -> None:
                while True:
                    m = await _recv(peer, "PARAM_REQUEST_READ", timeout_s=5.0)
                    name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                    if name == "ATC_ACCEL_Y_MAX":  # an unknown name gets no answer at all
                        peer.send_nowait(
                            peer.codec.param_value_encode(name.encode(), 27000.0, 9, 1354, 65535)
                        )

            responder = asyncio.create_task(answer())
            try:
                got = await vehicle.read_params(
                    ["ATC_ACCEL_Y_MAX", "SERVO_BLH_TRATE"], timeout_s=0.2
                )
            finally:
                responder.cancel()
            assert got == {"ATC_ACCEL_Y_MAX": 27000.0}

    run(main())


def test_px4_actuator_outputs_in_pwm_are_normalised_with_the_vehicle_range() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await vehicle.wait_detected(2)
            vehicle.set_pwm_range(1000.0, 2000.0)
            with vehicle.subscribe(kinds=(ActuatorReport,)) as sub:
                pwm = [1439.0, 1553.0, 1516.0, 1473.0] + [0.0] * 28
                peer.send_nowait(peer.codec.actuator_output_status_encode(5_000_000, 4, pwm))
                rep = await asyncio.wait_for(sub.get(), 2)
            assert isinstance(rep, ActuatorReport)
            assert rep.command == pytest.approx((0.439, 0.553, 0.516, 0.473))
            assert rep.time_s == pytest.approx(5.0)

    run(main())


def test_servo_output_raw_uses_the_configured_pwm_range() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        async with open_vehicle(us, FAST) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                    | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                    ArduCopterMode.LOITER,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await vehicle.wait_detected(2)
            vehicle.set_pwm_range(1100.0, 1900.0)
            with vehicle.subscribe(kinds=(ActuatorReport,)) as sub:
                peer.send_nowait(
                    peer.codec.servo_output_raw_encode(
                        2_000_000, 0, 1500, 1100, 1900, 0, 0, 0, 0, 0
                    )
                )
                rep = await asyncio.wait_for(sub.get(), 2)
            assert isinstance(rep, ActuatorReport)
            assert rep.command[:3] == pytest.approx((0.5, 0.0, 1.0))
            assert math.isnan(rep.command[3])  # servo 4 unused: no value

    run(main())


def test_configured_autopilot_overrides_the_heartbeat() -> None:
    async def main() -> None:
        peer, us = memory_link_pair()
        cfg = VehicleConfig(heartbeat_period_s=0.1, autopilot="generic")
        async with open_vehicle(us, cfg) as vehicle:
            peer.send_nowait(
                peer.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await vehicle.wait_detected(2)
            assert vehicle.stack.name == "generic"

    run(main())


def test_esc_telemetry_after_a_read_stall_takes_its_stream_neighbours_time() -> None:
    # ArduPilot's ESC_TELEMETRY_1_TO_4 has no timestamp: it takes the time of the
    # SERVO_OUTPUT_RAW just before it in the stream. Reads are batched: after the
    # companion stalls (a loaded machine), the whole queued batch arrives at one
    # instant, long after the previous batch. The ESC sample at the head of that
    # batch was still sent right after the previous batch's last SERVO_OUTPUT_RAW
    # (consecutive sequence numbers), and must carry its time, not that time plus
    # the stall (which it did: stamps 60-250 ms late, measured on the live path).

    async def main() -> None:
        peer, us = memory_link_pair()
        now = [0.0]
        async with open_vehicle(us, FAST, clock=lambda: now[0]) as vehicle:
            vehicle_codec = new_codec(1, 1)
            us.feed(
                vehicle_codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR,
                    MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                ).pack(vehicle_codec),
                datagram=True,
            )
            await vehicle.wait_detected(2)
            with vehicle.subscribe(kinds=(EscReport, ActuatorReport)) as sub:

                def frame(m: Any) -> bytes:
                    out = bytes(m.pack(vehicle_codec))
                    vehicle_codec.seq = (vehicle_codec.seq + 1) % 256  # as send() does
                    return out

                def servo(time_us: int) -> bytes:
                    return frame(vehicle_codec.servo_output_raw_encode(time_us, 0, *([1500] * 8)))

                def esc(count: int) -> bytes:
                    return frame(
                        vehicle_codec.esc_telemetry_1_to_4_encode(
                            [30] * 4, [1500] * 4, [1000] * 4, [0] * 4, [9000] * 4, [count] * 4
                        )
                    )

                # Batch 1 at local 10.0 s: SERVO 20.000 s, ESC, SERVO 20.005 s.
                now[0] = 10.0
                for f in (servo(20_000_000), esc(1), servo(20_005_000)):
                    us.feed(f, datagram=True)
                # Stall: batch 2 is read 0.3 s later, its ESC sample first.
                now[0] = 10.3
                for f in (esc(2), servo(20_010_000), esc(3)):
                    us.feed(f, datagram=True)
                stamps = [r.time_s for r in sub.take_all() if isinstance(r, EscReport)]
            assert stamps == pytest.approx([20.000, 20.005, 20.010], abs=1e-9)
            # A long outage (frames lost, counter far off): no neighbour any more,
            # the sample is placed by our clock from the last timestamped message.
            vehicle_codec.seq = (vehicle_codec.seq + 100) % 256
            now[0] = 12.3
            with vehicle.subscribe(kinds=(EscReport,)) as sub:
                us.feed(esc(4), datagram=True)
                (late,) = sub.take_all()
            assert isinstance(late, EscReport)
            assert late.time_s == pytest.approx(20.010 + 2.0)
        del peer

    run(main())
