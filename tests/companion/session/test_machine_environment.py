"""The session records the air it flew in: barometer means and the density (metadata)."""

from __future__ import annotations

import math

import pytest

from companion.environment import air_density_kg_m3, density_from_altitude_kg_m3
from companion.session import SessionState
from companion.telemetry import AirDataReport, GlobalPositionReport
from tests.companion.session.test_machine import SimVehicle, started

S = SessionState


def _air(sim: SimVehicle, pressure_pa: float, temperature_c: float) -> None:
    now = sim.now_s
    report = AirDataReport(now, sim.vehicle_time(now), pressure_pa, temperature_c)
    sim.execute(sim.session.handle(report))


def test_session_metadata_has_the_mean_air_and_its_density() -> None:
    sim, _ = started()
    sim.run_to_state(S.MEASURING)
    for k in range(10):
        _air(sim, 95000.0 + 10.0 * k, 20.0 + 0.1 * k)
    _air(sim, math.nan, math.nan)  # a vehicle without a reading: skipped
    sim.run_to_state(S.FINISHED)
    meta = sim.reports()[0].metadata
    assert meta.air_pressure_mean_pa == pytest.approx(95045.0)
    assert meta.air_temperature_mean_c == pytest.approx(20.45)
    assert meta.air_density_mean_kg_m3 == pytest.approx(air_density_kg_m3(95045.0, 20.45))
    assert meta.air_density_source == "baro"


def test_without_a_barometer_the_altitude_gives_the_standard_atmosphere() -> None:
    sim, _ = started()
    sim.run_to_state(S.MEASURING)
    for alt in (480.0, 490.0):
        now = sim.now_s
        report = GlobalPositionReport(now, sim.vehicle_time(now), alt, alt - 478.0)
        sim.execute(sim.session.handle(report))
    sim.run_to_state(S.FINISHED)
    meta = sim.reports()[0].metadata
    assert meta.air_density_source == "altitude"
    assert meta.air_density_mean_kg_m3 == pytest.approx(density_from_altitude_kg_m3(485.0))


def test_without_a_barometer_or_altitude_the_density_is_unknown() -> None:
    sim, _ = started()
    sim.run_to_state(S.FINISHED)
    meta = sim.reports()[0].metadata
    assert math.isnan(meta.air_density_mean_kg_m3) and meta.air_density_source == ""
    assert math.isnan(meta.air_pressure_mean_pa)
