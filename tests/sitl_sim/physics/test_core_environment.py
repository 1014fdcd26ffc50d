"""The one model in an environment: density and payload on both back-ends, trimmed start."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.hover import hover_inputs
from sitl_sim.params import DEFAULT_PARAMS, Environment
from sitl_sim.physics.core import CoreInputs, CoreState, derive, initial_state, step
from tests.sitl_sim.physics.test_core import _stack

ENVS = (
    Environment(),
    Environment(temperature_c=23.0),
    Environment(baro_alt_m=300.0),
    Environment(payload_kg=0.127),
    Environment(temperature_c=-5.0, baro_alt_m=1200.0, payload_kg=0.2),
)


def _inputs(env: Environment) -> CoreInputs:
    return hover_inputs(
        density_ratio=env.density_ratio,
        payload_kg=env.payload_kg,
        ambient_offset_k=env.ambient_offset_k,
    )


def _start(env: Environment) -> CoreState:
    d = derive(DEFAULT_PARAMS)
    return initial_state(
        d,
        zeros=0.0,
        hover=True,
        altitude_m=5.0,
        soc=0.55,
        density_ratio=env.density_ratio,
        payload_kg=env.payload_kg,
        ambient_offset_k=env.ambient_offset_k,
    )


def test_scalar_and_array_paths_agree_in_an_environment() -> None:
    d = derive(DEFAULT_PARAMS)
    scalars = [_start(env) for env in ENVS]
    inputs = [_inputs(env) for env in ENVS]
    arr = np.array
    batch = initial_state(
        d,
        zeros=np.zeros(len(ENVS)),
        hover=True,
        altitude_m=5.0,
        soc=0.55,
        density_ratio=arr([e.density_ratio for e in ENVS]),
        payload_kg=arr([e.payload_kg for e in ENVS]),
        ambient_offset_k=arr([e.ambient_offset_k for e in ENVS]),
    )
    stacked = _stack([s.copy() for s in scalars])
    for name in ("w", "i_ph", "v_bus", "int_vz", "temp_c", "esc_int"):
        np.testing.assert_allclose(getattr(batch, name), getattr(stacked, name), rtol=1e-14)
    binp = hover_inputs(
        density_ratio=arr([e.density_ratio for e in ENVS]),
        payload_kg=arr([e.payload_kg for e in ENVS]),
        ambient_offset_k=arr([e.ambient_offset_k for e in ENVS]),
    )
    pattern = [1.0, 1.0, -1.0, -1.0]
    for _ in range(600):
        e = 0.012 * math.sin(2 * math.pi * 5.0 * scalars[0].t_s)
        for inp in inputs:
            inp.offsets = [e * p for p in pattern]
        binp.offsets = [e * p for p in pattern]
        for s, inp in zip(scalars, inputs, strict=True):
            step(s, inp, d, 1)
        step(batch, binp, d, 1)
    for j, s in enumerate(scalars):
        for name in ("pz", "vz", "v_bus", "soc", "int_vz"):
            assert math.isclose(
                getattr(s, name), float(getattr(batch, name)[j]), rel_tol=1e-9, abs_tol=1e-12
            ), name
        for i in range(4):
            assert math.isclose(s.w[i], float(batch.w[i][j]), rel_tol=1e-12)
            assert math.isclose(s.temp_c[i], float(batch.temp_c[i][j]), rel_tol=1e-12)
    assert abs(scalars[3].w[0] - scalars[0].w[0]) > 10.0


@pytest.mark.parametrize("env", ENVS[1:])
def test_a_vehicle_starts_trimmed_in_its_environment(env: Environment) -> None:
    d = derive(DEFAULT_PARAMS)
    s = _start(env)
    w0 = DEFAULT_PARAMS.hover_omega_rad_s(env)
    assert s.w[0] == pytest.approx(w0, rel=1e-12)
    inp = _inputs(env)
    step(s, inp, d, 2000)
    # Neither a drop nor a climb: the altitude loop's integrator started where it settles.
    assert s.pz == pytest.approx(-5.0, abs=2e-3)
    assert sum(s.w) / 4 == pytest.approx(w0, rel=1e-4)
    # The thermal ambient follows the air.
    assert min(s.temp_c) > DEFAULT_PARAMS.ambient_temperature_c + env.ambient_offset_k
