"""The default vehicle matches the anchors in sitl_sim/params.py and its own analytic hover."""

import math

import pytest

from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction, hover_equilibrium


def test_default_vehicle_is_the_reference_quad() -> None:
    eq = hover_equilibrium(DEFAULT_PARAMS)
    assert 4300 < eq.rpm < 4700
    assert 5.0 < eq.phase_current_a < 6.0
    assert 2.5 < eq.esc_current_a < 3.0
    assert 14.0 < eq.bus_voltage_v < 15.5
    assert 0.0 < eq.duty < 1.0


def test_equilibrium_balances_forces_and_power() -> None:
    p = DEFAULT_PARAMS
    eq = hover_equilibrium(p)
    thrust = 4 * p.propulsion.k_thrust_n_per_rad2_s2 * eq.omega_rad_s**2
    assert thrust == pytest.approx(p.airframe.mass_kg * 9.80665, rel=1e-12)
    # Electrical input exceeds shaft output by the copper and ESC losses, not more.
    assert eq.shaft_power_w < eq.electrical_power_w < 1.2 * eq.shaft_power_w


def test_friction_fraction_is_torque_fraction() -> None:
    p = DEFAULT_PARAMS
    b = friction_for_fraction(0.05, p)
    assert b * p.hover_omega_rad_s() == pytest.approx(0.05 * p.hover_torque_nm())
    assert math.isclose(friction_for_fraction(0.0), 0.0)
