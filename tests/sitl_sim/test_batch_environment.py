"""The batch engine's per-vehicle environment: hover speed ~ rho^-1/2 and sqrt(m), live agrees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.params import DEFAULT_PARAMS, Environment
from sitl_sim.vehicle import SimVehicle

ENVS = (
    Environment(),
    Environment(temperature_c=23.0),
    Environment(baro_alt_m=300.0),
    Environment(payload_kg=0.127),
)


def _spec(envs: tuple[Environment, ...], **kw: object) -> BatchSpec:
    n = len(envs)
    return BatchSpec(
        kt_scale=np.ones((n, 4)),
        friction_nms_rad=np.zeros((n, 4)),
        seeds=np.zeros(n, dtype=np.int64),
        duration_s=1.0,
        settle_s=2.0,
        excitation_amplitude=0.0,
        manufacturing_spread=False,
        temperature_c=np.array([e.temperature_c for e in envs]),
        baro_alt_m=np.array([e.baro_alt_m for e in envs]),
        payload_kg=np.array([e.payload_kg for e in envs]),
        **kw,  # type: ignore[arg-type]
    )


@pytest.fixture(scope="module")
def batch_speeds() -> np.ndarray:
    rec = run_hover_batch(_spec(ENVS))
    return np.asarray(rec.omega_rad_s.mean(axis=(1, 2)))


def test_batch_hover_speed_follows_density_and_mass(batch_speeds: np.ndarray) -> None:
    ratio = batch_speeds / batch_speeds[0]
    m0 = DEFAULT_PARAMS.airframe.mass_kg
    for env, r in zip(ENVS, ratio, strict=True):
        predicted = math.sqrt((1.0 + env.payload_kg / m0) / env.density_ratio)
        assert r == pytest.approx(predicted, rel=2e-4)
        assert r * batch_speeds[0] == pytest.approx(DEFAULT_PARAMS.hover_omega_rad_s(env), rel=2e-4)


@pytest.mark.slow
def test_live_vehicle_hovers_where_the_batch_does(batch_speeds: np.ndarray) -> None:
    env = ENVS[3]
    v = SimVehicle(noise="none", seed=0, manufacturing_spread=False, environment=env)
    assert v.arm(True).accepted and v.takeoff(5.0).accepted
    v.advance(10.0)
    speeds = []
    for _ in range(10):
        v.advance(0.1)
        speeds.append(sum(v.core_state.w) / 4)
    live = float(np.mean(speeds))
    assert live == pytest.approx(batch_speeds[3], rel=5e-4)


def test_default_environment_arrays_change_nothing() -> None:
    n = 2
    plain = BatchSpec(
        np.ones((n, 4)), np.zeros((n, 4)), np.zeros(n, dtype=np.int64), duration_s=0.2, settle_s=0.2
    )
    explicit = BatchSpec(
        np.ones((n, 4)),
        np.zeros((n, 4)),
        np.zeros(n, dtype=np.int64),
        duration_s=0.2,
        settle_s=0.2,
        temperature_c=np.full(n, 15.0),
        baro_alt_m=np.zeros(n),
        payload_kg=np.zeros(n),
        soc=np.full(n, DEFAULT_PARAMS.battery.initial_soc),
    )
    a, b = run_hover_batch(plain), run_hover_batch(explicit)
    np.testing.assert_array_equal(a.omega_rad_s, b.omega_rad_s)
    np.testing.assert_array_equal(a.current_a, b.current_a)


def test_environment_arrays_are_validated() -> None:
    with pytest.raises(ValueError, match="shape"):
        BatchSpec(
            np.ones((2, 4)), np.zeros((2, 4)), np.zeros(2, dtype=np.int64), payload_kg=np.zeros(3)
        )
    with pytest.raises(ValueError, match="soc"):
        BatchSpec(
            np.ones((1, 4)), np.zeros((1, 4)), np.zeros(1, dtype=np.int64), soc=np.array([1.5])
        )
    spec = _spec((Environment(temperature_c=45.0, baro_alt_m=3500.0, payload_kg=0.6),))
    with pytest.raises(ValueError, match="nominal hover"):
        run_hover_batch(spec)


def test_a_lower_charge_lowers_the_bus_voltage() -> None:
    n = 2
    spec = BatchSpec(
        np.ones((n, 4)),
        np.zeros((n, 4)),
        np.zeros(n, dtype=np.int64),
        duration_s=0.2,
        settle_s=0.5,
        soc=np.array([0.9, 0.3]),
    )
    rec = run_hover_batch(spec)
    v = rec.voltage_v.mean(axis=(1, 2))
    assert v[0] > v[1] + 0.5
