"""companion.environment: density from the barometer or the standard atmosphere."""

from __future__ import annotations

import math

import pytest

from companion.environment import (
    ISA_SEA_LEVEL_DENSITY_KG_M3,
    air_density_kg_m3,
    density_from_altitude_kg_m3,
    isa_pressure_pa,
    session_air_density_kg_m3,
)
from sitl_sim.params import Environment


@pytest.mark.parametrize(
    ("altitude_m", "density_kg_m3"),
    # ICAO standard atmosphere table (Doc 7488).
    [(0.0, 1.2250), (1000.0, 1.1117), (2000.0, 1.0066), (3000.0, 0.9091)],
)
def test_isa_table(altitude_m: float, density_kg_m3: float) -> None:
    assert density_from_altitude_kg_m3(altitude_m) == pytest.approx(density_kg_m3, rel=2e-4)


def test_sea_level_at_15_c() -> None:
    assert air_density_kg_m3(101325.0, 15.0) == pytest.approx(1.225, rel=2e-5)
    assert abs(ISA_SEA_LEVEL_DENSITY_KG_M3 / 1.225 - 1.0) < 2e-5
    assert isa_pressure_pa(1000.0) == pytest.approx(89875.0, rel=2e-5)


def test_agrees_with_the_emulator() -> None:
    env = Environment(temperature_c=31.0, baro_alt_m=640.0)
    assert air_density_kg_m3(env.pressure_pa, 31.0) == pytest.approx(env.density_kg_m3, rel=1e-12)


def test_unusable_inputs_are_nan() -> None:
    assert math.isnan(air_density_kg_m3(0.0, 15.0))
    assert math.isnan(air_density_kg_m3(101325.0, -300.0))
    assert math.isnan(air_density_kg_m3(math.nan, 15.0))
    assert math.isnan(isa_pressure_pa(20000.0))
    assert math.isnan(density_from_altitude_kg_m3(math.inf))


def test_session_density_prefers_the_barometer_then_altitude() -> None:
    rho, src = session_air_density_kg_m3(95000.0, 20.0, 488.0) or (0.0, "")
    assert src == "baro" and rho == pytest.approx(air_density_kg_m3(95000.0, 20.0))
    rho, src = session_air_density_kg_m3(89875.0, math.nan) or (0.0, "")
    assert src == "baro_isa_temperature" and rho == pytest.approx(1.1117, rel=2e-4)
    rho, src = session_air_density_kg_m3(None, None, 1000.0) or (0.0, "")
    assert src == "altitude" and rho == pytest.approx(1.1117, rel=2e-4)
    rho, src = session_air_density_kg_m3(math.nan, 25.0, 0.0) or (0.0, "")
    assert src == "altitude" and rho == pytest.approx(air_density_kg_m3(101325.0, 25.0))
    assert session_air_density_kg_m3(None, None) is None
