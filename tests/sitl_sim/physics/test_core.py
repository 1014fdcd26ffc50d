"""The one model: scalar (live) and array (batch) back-ends agree; physics sanity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.hover import hover_inputs
from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction
from sitl_sim.physics.core import (
    CoreInputs,
    CoreState,
    derive,
    electrical,
    initial_state,
    step,
)


def _inputs(n: int, kt: list[float], fr: list[float], release: float) -> CoreInputs:
    return hover_inputs(n, yaw_release=release, kt_scale=kt, friction_nms_rad=fr)


def _stack(states: list[CoreState]) -> CoreState:
    """Stack the states of several vehicles into one batch state."""
    return CoreState.stack(states)


@pytest.mark.slow
def test_scalar_and_array_paths_agree() -> None:
    d = derive(DEFAULT_PARAMS)
    b = friction_for_fraction(0.05)
    cases = [
        ([1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0], 1.0),
        ([1.0, 1.0, 0.9, 1.0], [0.0, 0.0, 0.0, 0.0], 1.0),
        ([1.01, 0.99, 1.0, 1.0], [0.0, b, 0.0, 0.0], 0.0),
    ]
    scalars = []
    inputs = []
    for kt, fr, rel in cases:
        s = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
        scalars.append(s)
        inputs.append(_inputs(4, kt, fr, rel))
    batch = _stack([s.copy() for s in scalars])
    binp = hover_inputs(
        yaw_release=np.array([c[2] for c in cases]),
        kt_scale=[np.array([c[0][i] for c in cases]) for i in range(4)],
        friction_nms_rad=[np.array([c[1][i] for c in cases]) for i in range(4)],
    )
    pattern = [1.0, 1.0, -1.0, -1.0]
    a = 0.013
    for _ in range(1500):
        e = a * math.sin(2 * math.pi * 5.0 * scalars[0].t_s)
        for inp in inputs:
            inp.offsets = [e * p for p in pattern]
        binp.offsets = [e * p for p in pattern]
        for s, inp in zip(scalars, inputs, strict=True):
            step(s, inp, d, 1)
        step(batch, binp, d, 1)
    for j, s in enumerate(scalars):
        for name in ("px", "pz", "vz", "qw", "qz", "p", "r", "v_bus", "soc"):
            assert math.isclose(
                getattr(s, name), float(getattr(batch, name)[j]), rel_tol=1e-9, abs_tol=1e-12
            ), name
        for i in range(4):
            assert math.isclose(s.w[i], float(batch.w[i][j]), rel_tol=1e-12)
            assert math.isclose(s.temp_c[i], float(batch.temp_c[i][j]), rel_tol=1e-12)
        cur_s = electrical(s, d)
        cur_b = electrical(batch, d)
        for i in range(4):
            assert math.isclose(cur_s[i], float(cur_b[i][j]), rel_tol=1e-9)
    # The cases differ, so agreement is not trivial.
    assert abs(scalars[1].w[2] - scalars[0].w[2]) > 5.0


def test_electrical_power_exceeds_shaft_power_on_every_rotor() -> None:
    d = derive(DEFAULT_PARAMS)
    s = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
    inp = _inputs(4, [1.0, 1.0, 0.9, 1.0], [0.0, friction_for_fraction(0.05), 0.0, 0.0], 1.0)
    for k in range(3000):
        e = 0.013 * math.sin(2 * math.pi * 5.0 * s.t_s)
        inp.offsets = [e, e, -e, -e]
        step(s, inp, d, 1)
        if k % 7 == 0:
            cur = electrical(s, d)
            for i in range(4):
                p_el = s.v_bus * cur[i]
                p_shaft = d.ke * s.i_ph[i] * s.w[i]
                assert p_el >= p_shaft


def test_ground_contact_holds_a_disarmed_vehicle() -> None:
    d = derive(DEFAULT_PARAMS)
    s = initial_state(d, zeros=0.0, hover=False, soc=0.55)
    inp = _inputs(4, [1.0] * 4, [0.0] * 4, 0.0)
    inp.armed = 0.0
    inp.flying = 0.0
    step(s, inp, d, 2000)
    assert s.pz == 0.0 and s.vz == 0.0
    assert all(w == 0.0 for w in s.w)
    assert all(abs(c) < 1e-12 for c in s.i_ph)
