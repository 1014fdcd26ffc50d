"""The yaw-rate feed-forward input: both back-ends agree on it, and it turns the vehicle
with the null-space motor pattern while position and thrust are held."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.hover import hover_inputs
from sitl_sim.params import DEFAULT_PARAMS
from sitl_sim.physics.core import CoreInputs, derive, initial_state, step


def _inputs(ff: float | np.ndarray, yaw: float | np.ndarray) -> CoreInputs:
    return hover_inputs(yaw_sp_rad=yaw, yaw_release=0.0, yaw_rate_ff_rad_s=ff)


@pytest.mark.slow
def test_scalar_and_array_paths_agree_with_a_yaw_rate_feed_forward() -> None:
    d = derive(DEFAULT_PARAMS)
    amps = [0.0, math.radians(8.0), math.radians(30.0)]
    scalars = [initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55) for _ in amps]
    batch = initial_state(d, zeros=np.zeros(3), hover=True, altitude_m=5.0, soc=0.55)
    yaw = [0.0] * 3
    for _ in range(2000):
        t = scalars[0].t_s
        ff = [a * math.sin(2 * math.pi * 5.0 * t) for a in amps]
        yaw = [y + f * d.dt_s for y, f in zip(yaw, ff, strict=True)]
        for s, f, y in zip(scalars, ff, yaw, strict=True):
            step(s, _inputs(f, y), d, 1)
        step(batch, _inputs(np.array(ff), np.array(yaw)), d, 1)
    for j, s in enumerate(scalars):
        for name in ("r", "qz", "pz", "px"):
            assert math.isclose(
                getattr(s, name), float(getattr(batch, name)[j]), rel_tol=1e-9, abs_tol=1e-12
            ), name
        for i in range(4):
            assert math.isclose(s.u[i], float(batch.u[i][j]), rel_tol=1e-9)
    # Not trivial: the excited vehicles turn, the reference one does not.
    assert abs(scalars[0].r) < 1e-9 < abs(scalars[2].r)


def test_feed_forward_moves_the_motors_in_the_null_space_pattern() -> None:
    d = derive(DEFAULT_PARAMS)
    s = initial_state(d, zeros=0.0, hover=True, altitude_m=5.0, soc=0.55)
    yaw = 0.0
    t_log, u_log = [], []
    for _ in range(3000):
        ff = math.radians(20.0) * math.sin(2 * math.pi * 5.0 * s.t_s)
        yaw += ff * d.dt_s
        step(s, _inputs(ff, yaw), d, 1)
        if s.t_s > 1.0:
            t_log.append(s.t_s)
            u_log.append(list(s.u))
    t = np.array(t_log)
    w = 2 * math.pi * 5.0
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, np.array(u_log), rcond=None)
    signed = coef[0] / coef[0][0]  # in-phase parts, relative to motor 1
    np.testing.assert_allclose(signed, [1.0, 1.0, -1.0, -1.0], atol=0.05)
    assert abs(s.pz + 5.0) < 0.05 and math.hypot(s.px, s.py) < 0.05
