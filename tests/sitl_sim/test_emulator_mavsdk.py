"""MAVSDK (the native binding, ``mavsdk`` 4.x, API in ``mavsdk.asyncio``) flies the emulator."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

import pytest

from harness.mavclient import free_udp_port
from tests.sitl_sim.conftest import STARTUP_S, Emulator

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio", reason="mavsdk >= 4 not installed")
pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SPEEDUP = 4.0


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


async def _fly(port: int) -> dict[str, Any]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    seen: dict[str, Any] = {}
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=STARTUP_S)
        assert system is not None, "MAVSDK saw no autopilot"
        assert await system.has_autopilot()
        seen["sysid"] = await system.get_system_id()
        action = ActionAsync(system)
        telemetry = TelemetryAsync(system)
        await action.arm()
        await _first(telemetry.subscribe_armed(), bool, 10)
        await action.set_takeoff_altitude(4.0)
        await action.takeoff()
        pos = await _first(
            telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 3.5, 60
        )
        seen["position"] = pos
        seen["attitude"] = await _first(telemetry.subscribe_attitude_euler(), lambda a: True, 10)
        seen["in_air"] = await _first(telemetry.subscribe_in_air(), bool, 10)
        await action.land()
        seen["landed"] = await _first(telemetry.subscribe_armed(), lambda a: not a, 90)
    return seen


def test_mavsdk_connects_arms_takes_off_reads_state_and_lands(
    start_emulator: Callable[..., Emulator],
) -> None:
    port = free_udp_port()
    emu = start_emulator("--speedup", str(SPEEDUP), outs=[port])
    try:
        seen = asyncio.run(_fly(port))
    except BaseException:
        print(emu.stderr())
        raise
    assert seen["sysid"] == 1
    pos = seen["position"]
    assert pos.relative_altitude_m == pytest.approx(4.0, abs=0.5)
    assert pos.absolute_altitude_m == pytest.approx(488.0 + pos.relative_altitude_m, abs=0.1)
    assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-4)
    assert pos.longitude_deg == pytest.approx(8.545594, abs=1e-4)
    att = seen["attitude"]
    assert abs(att.roll_deg) < 10 and abs(att.pitch_deg) < 10 and math.isfinite(att.yaw_deg)
    assert seen["in_air"] is True
    assert emu.stop() == 0
