"""SCALED_PRESSURE over a real UDP link: the emulator's environment reaches the companion."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from companion.adapters.mavlink.vehicle import scaled_pressure_report
from companion.environment import air_density_kg_m3
from rotorlink.dialect import mavlink
from sitl_sim.params import Environment


def _set_param(client: Any, name: str, value: float) -> None:
    client.send(
        mavlink.MAVLink_param_set_message(
            1, 1, name.encode("ascii"), value, mavlink.MAV_PARAM_TYPE_REAL32
        )
    )
    client.wait_for(
        "PARAM_VALUE", 5.0, lambda m: m.param_id == name and abs(m.param_value - value) < 1e-3
    )


@pytest.mark.integration
def test_scaled_pressure_round_trip(emulator_with_client: Callable[..., Any]) -> None:
    _, client = emulator_with_client("--seed", "4", "--speedup", "4")
    _set_param(client, "SIM_TEMP_C", 31.0)
    _set_param(client, "SIM_BARO_ALT_M", 820.0)
    client.set_rate(29, 10.0)
    env = Environment(temperature_c=31.0, baro_alt_m=820.0)
    msg = client.wait_for(
        "SCALED_PRESSURE", 10.0, lambda m: abs(m.press_abs - env.pressure_pa / 100.0) < 0.2
    )
    report = scaled_pressure_report(msg, 0.0)
    assert report.pressure_pa == pytest.approx(env.pressure_pa, rel=1e-4)
    assert report.temperature_c == pytest.approx(31.0, abs=0.05)
    rho = air_density_kg_m3(report.pressure_pa, report.temperature_c)
    assert rho == pytest.approx(env.density_kg_m3, rel=5e-3)
