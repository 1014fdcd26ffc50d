"""Real clients over real UDP: MAVSDK flies the ``px4`` personality, MAVProxy names the
``ardupilot`` personality's modes. Assertions use what the clients report, never wall time."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import pytest

from harness.mavclient import MavClient, free_udp_port
from rotorlink.dialect import COMPANION_COMPONENT_ID, MAVLINK_MSG_ID_ESC_STATUS, mavlink
from rotorlink.stacks import ArduCopterMode
from tests.sitl_sim.conftest import STARTUP_S, Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

SPEEDUP = 2.0


async def _first(gen: Any, cond: Callable[[Any], bool], timeout_s: float) -> Any:
    async def scan() -> Any:
        async for item in gen:
            if cond(item):
                return item
        raise AssertionError("subscription ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await gen.aclose()


async def _fly_px4(port: int) -> dict[str, Any]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    seen: dict[str, Any] = {}
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=STARTUP_S)
        assert system is not None, "MAVSDK saw no autopilot"
        action = ActionAsync(system)
        telemetry = TelemetryAsync(system)
        offboard = OffboardAsync(system)
        modes = telemetry.subscribe_flight_mode()
        seen["boot_mode"] = await _first(modes, lambda m: True, 20)
        await action.set_takeoff_altitude(3.0)  # PX4: the MIS_TAKEOFF_ALT parameter
        await action.arm()
        await _first(telemetry.subscribe_armed(), bool, 20)
        await action.takeoff()
        seen["takeoff_mode"] = await _first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 20
        )
        seen["hold"] = await _first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 60
        )
        seen["position"] = await _first(
            telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.8, 30
        )
        await offboard.set_position_ned(PositionNedYaw(1.0, 0.0, -3.0, 0.0))
        await offboard.start()
        seen["offboard"] = await _first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 20
        )
        seen["offboard_pos"] = await _first(
            telemetry.subscribe_position_velocity_ned(),
            lambda p: abs(p.position.north_m - 1.0) < 0.15,
            40,
        )
        await offboard.stop()
        seen["hold_again"] = await _first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 20
        )
        await action.land()
        seen["land"] = await _first(
            telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 20
        )
        seen["disarmed"] = await _first(telemetry.subscribe_armed(), lambda a: not a, 90)
    return seen


def test_mavsdk_flies_the_px4_personality(start_emulator: Callable[..., Emulator]) -> None:
    pytest.importorskip("mavsdk.asyncio", reason="mavsdk >= 4 not installed")
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    port = free_udp_port()
    emu = start_emulator("--autopilot", "px4", "--speedup", str(SPEEDUP), outs=[port])
    try:
        seen = asyncio.run(_fly_px4(port))
    except BaseException:
        print(emu.stderr())
        raise
    assert seen["boot_mode"] == FlightMode.HOLD  # PX4 boots in AUTO.LOITER
    assert seen["position"].relative_altitude_m == pytest.approx(3.0, abs=0.3)
    assert seen["offboard"] == FlightMode.OFFBOARD
    assert seen["hold_again"] == FlightMode.HOLD
    assert seen["disarmed"] is False
    assert emu.stop() == 0


def _beat_in(mode: int) -> Callable[[Any], bool]:
    def cond(msg: Any) -> bool:
        return bool(
            msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1 and msg.custom_mode == mode
        )

    return cond


def _collect(stream: IO[bytes], lines: list[str]) -> None:
    for raw in iter(stream.readline, b""):
        lines.append(raw.decode(errors="replace"))


def _mavproxy() -> str:
    here = Path(sys.executable).with_name("mavproxy.py")
    found = str(here) if here.exists() else shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("MAVProxy not installed")
    return found


def test_mavproxy_names_the_ardupilot_personalitys_modes(
    start_emulator: Callable[..., Emulator], tmp_path: Path
) -> None:
    exe = _mavproxy()
    gcs_port = free_udp_port()
    mavproxy = subprocess.Popen(
        [
            sys.executable,
            exe,
            "--daemon",
            "--non-interactive",
            f"--master=udpin:127.0.0.1:{gcs_port}",
            "--target-system=1",
            "--target-component=0",
            "--nowait",
            "--streamrate=-1",
        ],
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},  # its lines as they are printed
    )
    lines: list[str] = []
    stdout = mavproxy.stdout
    assert stdout is not None
    reader = threading.Thread(target=_collect, args=(stdout, lines), daemon=True)
    reader.start()

    def printed(text: str, timeout_s: float) -> bool:
        # MAVProxy's own output, however slowly a loaded machine lets it come.
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(text in line for line in list(lines)):
                return True
            companion.pump(0.2)
        return False

    companion = MavClient((1, COMPANION_COMPONENT_ID))
    try:
        emu = start_emulator(
            "--autopilot", "ardupilot", "--speedup", "1", outs=[gcs_port, companion.port]
        )
        emu.clients.append(companion)
        companion.wait_for(
            "HEARTBEAT", STARTUP_S, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        )
        assert printed("Detected vehicle 1:1", STARTUP_S), "".join(lines)
        assert printed("Mode STABILIZE", 30), "".join(lines)  # ArduCopter boots in STABILIZE
        for mode in (ArduCopterMode.GUIDED, ArduCopterMode.LOITER):
            assert (
                companion.command(
                    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
                )
                == mavlink.MAV_RESULT_ACCEPTED
            )
            companion.wait_for("HEARTBEAT", 10, _beat_in(int(mode)))
            assert printed(f"Mode {mode.name}", 30), "".join(lines)
        assert emu.stop() == 0
    finally:
        mavproxy.terminate()
        try:
            mavproxy.wait(15)
        except subprocess.TimeoutExpired:
            mavproxy.kill()
            mavproxy.wait()
        reader.join(5)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_pymavlink_sees_the_personality_over_udp(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]], autopilot: str
) -> None:
    emu, client = emulator_with_client("--autopilot", autopilot, "--esc-rate", "20")
    hb = client.wait_for(
        "HEARTBEAT", 10, lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    )
    assert hb.autopilot == (
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        if autopilot == "ardupilot"
        else mavlink.MAV_AUTOPILOT_PX4
    )
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_ESC_RATE", -1))
    value = client.wait_for("PARAM_VALUE", 10, lambda m: m.param_id == "SIM_ESC_RATE")
    assert value.param_value == 20.0
    if autopilot == "ardupilot":
        set_interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        assert (
            client.command(set_interval, MAVLINK_MSG_ID_ESC_STATUS, 10_000)
            == mavlink.MAV_RESULT_DENIED
        )
        client.set_rate(mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, 100.0)
        msg = client.wait_for("ESC_TELEMETRY_1_TO_4", 10)
        assert all(isinstance(v, int) for v in msg.voltage)
    else:
        client.set_rate(MAVLINK_MSG_ID_ESC_STATUS, 100.0)
        mark = len(client.log)
        client.wait_for("ESC_STATUS", 10)

        def stamps() -> list[int]:
            return [m.time_usec for m in client.log[mark:] if m.get_type() == "ESC_STATUS"]

        while stamps()[-1] - stamps()[0] < 500_000:
            client.pump(0.1)
        # Vehicle time, not wall time: each message is stamped with the newest ESC
        # refresh, and in 0.5 s 4 ESCs x 20 Hz are refreshed.
        refreshes = {t for t in stamps() if t - stamps()[0] < 500_000}
        assert 35 <= len(refreshes) <= 45  # 4 ESCs x 20 Hz x 0.5 s
    assert emu.stop() == 0
