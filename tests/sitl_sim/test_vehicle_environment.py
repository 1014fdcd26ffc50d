"""SimVehicle's environment: SIM_TEMP_C, SIM_BARO_ALT_M, SIM_PAYLOAD_KG, SIM_BATT_SOC, the baro."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.params import DEFAULT_PARAMS, Environment, air_density_kg_m3, isa_pressure_pa
from sitl_sim.vehicle import SimVehicle


def _hover_speed(v: SimVehicle, settle_s: float = 10.0) -> float:
    """Mean rotor speed [rad/s] over 2 s of steady hover at 5 m."""
    assert v.arm(True).accepted and v.takeoff(5.0).accepted
    v.advance(settle_s)
    speeds = []
    for _ in range(20):
        v.advance(0.1)
        speeds.append(sum(v.core_state.w) / 4)
    return float(np.mean(speeds))


def _vehicle(env: Environment | None = None) -> SimVehicle:
    return SimVehicle(noise="none", seed=3, manufacturing_spread=False, environment=env)


@pytest.fixture(scope="module")
def reference_speed() -> float:
    return _hover_speed(_vehicle())


@pytest.mark.parametrize(
    "env",
    [Environment(temperature_c=23.0), Environment(baro_alt_m=300.0), Environment(payload_kg=0.127)],
)
def test_live_hover_speed_follows_density_and_mass(
    reference_speed: float, env: Environment
) -> None:
    measured = _hover_speed(_vehicle(env)) / reference_speed
    predicted = math.sqrt(
        (1.0 + env.payload_kg / DEFAULT_PARAMS.airframe.mass_kg) / env.density_ratio
    )
    assert measured == pytest.approx(predicted, rel=5e-4)
    assert reference_speed == pytest.approx(DEFAULT_PARAMS.hover_omega_rad_s(), rel=5e-4)


def test_environment_parameters_have_their_defaults_and_act() -> None:
    v = _vehicle()
    assert v.get_param("SIM_TEMP_C") == 15.0
    assert v.get_param("SIM_BARO_ALT_M") == 0.0
    assert v.get_param("SIM_PAYLOAD_KG") == 0.0
    assert v.get_param("SIM_BATT_SOC") == DEFAULT_PARAMS.battery.initial_soc
    v.set_param("SIM_TEMP_C", 30.0)
    v.set_param("SIM_BARO_ALT_M", 500.0)
    assert v.environment == Environment(temperature_c=30.0, baro_alt_m=500.0)
    v.set_param("SIM_BATT_SOC", 0.9)
    assert v.battery_remaining == pytest.approx(0.9)
    with pytest.raises(ValueError, match="outside"):
        v.set_param("SIM_PAYLOAD_KG", -0.1)
    # Hot, high and heavy together is more than the altitude loop can trim.
    v.set_param("SIM_BARO_ALT_M", 1800.0)
    with pytest.raises(ValueError, match="nominal hover thrust"):
        v.set_param("SIM_PAYLOAD_KG", 0.2)
    assert v.get_param("SIM_PAYLOAD_KG") == 0.0


def test_payload_picked_up_in_flight_speeds_the_rotors_up(reference_speed: float) -> None:
    v = _vehicle()
    _hover_speed(v)
    v.set_param("SIM_PAYLOAD_KG", 0.127)
    v.advance(8.0)
    assert sum(v.core_state.w) / 4 / reference_speed == pytest.approx(math.sqrt(1.1), rel=1e-3)
    assert -v.position_ned_m[2] == pytest.approx(5.0, abs=0.05)


def test_baro_reads_the_isa_pressure_with_its_noise() -> None:
    exact = SimVehicle(noise="none", seed=1, environment=Environment(baro_alt_m=300.0))
    p, t = exact.baro_sample()
    assert p == isa_pressure_pa(300.0) and t == 15.0
    noisy = SimVehicle(noise="realistic", seed=1, environment=Environment(temperature_c=25.0))
    samples = np.array([noisy.baro_sample() for _ in range(400)])
    assert samples[:, 0].mean() == pytest.approx(101325.0, abs=0.3)
    assert samples[:, 0].std() == pytest.approx(1.2, rel=0.15)
    assert samples[:, 1].mean() == pytest.approx(25.0, abs=0.01)
    rho = air_density_kg_m3(samples[:, 0].mean(), samples[:, 1].mean())
    assert rho == pytest.approx(noisy.environment.density_kg_m3, rel=1e-4)


def test_the_baro_has_its_own_generator() -> None:
    # The ESC noise stream is the one it was before the barometer existed.
    a = SimVehicle(noise="realistic", seed=5)
    b = SimVehicle(noise="realistic", seed=5)
    for _ in range(5):
        b.baro_sample()
    assert a.esc_sample() == b.esc_sample()
