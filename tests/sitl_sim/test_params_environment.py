"""The environment of a flight: ISA density, and the hover it implies (sitl_sim.params)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.params import (
    DEFAULT_ENVIRONMENT,
    DEFAULT_PARAMS,
    REFERENCE_DENSITY_KG_M3,
    Environment,
    air_density_kg_m3,
    hover_equilibrium,
    isa_pressure_pa,
)


@pytest.mark.parametrize(
    ("altitude_m", "temperature_c", "pressure_pa", "density_kg_m3"),
    [
        # ICAO standard atmosphere table (Doc 7488): pressure and density at the
        # ISA temperature of each altitude (15 - 6.5 K/km).
        (0.0, 15.0, 101325.0, 1.2250),
        (1000.0, 8.5, 89875.0, 1.1117),
        (2000.0, 2.0, 79495.0, 1.0066),
        (3000.0, -4.5, 70108.0, 0.9091),
    ],
)
def test_density_matches_the_isa_table(
    altitude_m: float, temperature_c: float, pressure_pa: float, density_kg_m3: float
) -> None:
    p = isa_pressure_pa(altitude_m)
    assert p == pytest.approx(pressure_pa, rel=2e-5)
    assert air_density_kg_m3(p, temperature_c) == pytest.approx(density_kg_m3, rel=2e-4)


def test_density_works_on_arrays_and_warm_air_is_thinner() -> None:
    rho = air_density_kg_m3(isa_pressure_pa(np.array([0.0, 0.0])), np.array([15.0, 23.0]))
    assert rho[0] == pytest.approx(1.225, rel=1e-4)
    # Ideal gas at constant pressure: rho ~ 1 / T.
    assert rho[1] / rho[0] == pytest.approx(288.15 / 296.15, rel=1e-12)


def test_the_default_environment_is_the_reference_exactly() -> None:
    assert DEFAULT_ENVIRONMENT.density_ratio == 1.0
    assert DEFAULT_ENVIRONMENT.ambient_offset_k == 0.0
    assert abs(REFERENCE_DENSITY_KG_M3 / 1.225 - 1.0) < 2e-5
    p = DEFAULT_PARAMS
    assert p.hover_omega_rad_s(DEFAULT_ENVIRONMENT) == p.hover_omega_rad_s()
    assert hover_equilibrium(p, env=DEFAULT_ENVIRONMENT) == hover_equilibrium(p)


def test_hover_speed_scales_as_inverse_root_density_and_root_mass() -> None:
    p = DEFAULT_PARAMS
    w0 = p.hover_omega_rad_s()
    warm = Environment(temperature_c=23.0)
    high = Environment(baro_alt_m=300.0)
    heavy = Environment(payload_kg=0.1 * p.airframe.mass_kg)
    for env in (warm, high):
        assert p.hover_omega_rad_s(env) / w0 == pytest.approx(env.density_ratio**-0.5, rel=1e-12)
    assert p.hover_omega_rad_s(heavy) / w0 == pytest.approx(math.sqrt(1.1), rel=1e-12)
    # Rotor drag torque scales with density too: the hover torque ~ m g kQ / kT, whatever rho.
    assert p.hover_torque_nm(high) == pytest.approx(p.hover_torque_nm(), rel=1e-12)
    assert p.hover_torque_nm(heavy) == pytest.approx(1.1 * p.hover_torque_nm(), rel=1e-12)


def test_equilibrium_in_an_environment_balances_the_weight() -> None:
    p = DEFAULT_PARAMS
    env = Environment(temperature_c=30.0, baro_alt_m=800.0, payload_kg=0.2)
    eq = hover_equilibrium(p, env=env)
    thrust = 4 * p.propulsion.k_thrust_n_per_rad2_s2 * env.density_ratio * eq.omega_rad_s**2
    assert thrust == pytest.approx((p.airframe.mass_kg + 0.2) * 9.80665, rel=1e-12)
    assert eq.electrical_power_w > hover_equilibrium(p).electrical_power_w


def test_untrimmable_environments_are_refused() -> None:
    p = DEFAULT_PARAMS
    p.check_environment(Environment(temperature_c=30.0, baro_alt_m=1000.0, payload_kg=0.1))
    with pytest.raises(ValueError, match="nominal hover thrust"):
        p.check_environment(Environment(temperature_c=45.0, baro_alt_m=3500.0, payload_kg=0.5))
