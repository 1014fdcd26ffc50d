"""Null-space pattern, ramps, offsets and the vehicle clock (pure functions)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.excitation import (
    QUAD_X_ROWS,
    ExcitationConfig,
    VehicleClock,
    excitation_offsets,
    null_space_pattern,
    ramp_gain,
)

# ----------------------------------------------------------------------------- null space


def test_quad_x_null_space_is_the_yaw_pattern() -> None:
    n = null_space_pattern(QUAD_X_ROWS)
    assert n == (1.0, 1.0, -1.0, -1.0)
    assert np.allclose(np.asarray(QUAD_X_ROWS) @ np.asarray(n), 0.0)


def test_pattern_does_not_depend_on_arm_length_or_row_order() -> None:
    rows = np.asarray(QUAD_X_ROWS) * np.array([[0.23], [0.23], [1.0]])
    assert null_space_pattern(rows[::-1].tolist()) == (1.0, 1.0, -1.0, -1.0)


def test_hexa_null_space_with_a_preferred_direction() -> None:
    # Hexa-X, rotors at 30 + 60 k deg: roll, pitch, thrust rows; 3-D null space.
    ang = np.radians(30.0 + 60.0 * np.arange(6))
    rows = np.vstack([np.sin(ang), np.cos(ang), np.ones(6)])
    spin = np.array([1, -1, 1, -1, 1, -1], dtype=float)
    n = np.asarray(null_space_pattern(rows.tolist(), preferred=spin.tolist()))
    assert np.allclose(rows @ n, 0.0, atol=1e-9)
    assert np.max(np.abs(n)) == pytest.approx(1.0)
    # The alternating spin pattern is itself in this null space: it comes back.
    assert np.allclose(n, spin)


def test_no_null_space_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="no null space"):
        null_space_pattern(np.eye(3).tolist())
    with pytest.raises(ConfigError, match="orthogonal"):
        null_space_pattern(QUAD_X_ROWS, preferred=(1.0, 1.0, 1.0, 1.0))


def test_for_layout_builds_the_pattern() -> None:
    cfg = ExcitationConfig.for_layout(amplitude=0.02)
    assert cfg.pattern == (1.0, 1.0, -1.0, -1.0) and cfg.amplitude == 0.02


def test_one_null_space_pattern_for_the_service_the_diagnosis_and_the_bench() -> None:
    """The excitation, the diagnosis default and the emulator's batch bench agree."""
    from companion import diagnosis
    from sitl_sim.batch import excitation_pattern
    from sitl_sim.control.mixer import controlled_rows
    from sitl_sim.params import DEFAULT_PARAMS
    from sitl_sim.physics.core import derive

    assert null_space_pattern is diagnosis.null_space_pattern
    assert np.array_equal(np.asarray(QUAD_X_ROWS), diagnosis.quad_x_mixer())
    quad = (1.0, 1.0, -1.0, -1.0)
    assert ExcitationConfig().pattern == quad
    assert diagnosis.DiagnosisConfig().excitation_pattern == quad
    assert null_space_pattern(controlled_rows(DEFAULT_PARAMS)) == quad
    bench = excitation_pattern(derive(DEFAULT_PARAMS))
    np.testing.assert_allclose(bench, quad, atol=1e-12)
    rows = controlled_rows(DEFAULT_PARAMS)
    assert bench.tolist() == list(null_space_pattern(rows, rtol=1e-10, decimals=None))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"frequency_hz": 0.0},
        {"amplitude": 0.0},
        {"amplitude": 0.5},
        {"ramp_s": -1.0},
        {"pattern": (0.5, 0.5, -0.5, -0.5)},
    ],
)
def test_excitation_config_validation(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        ExcitationConfig(**kwargs)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- ramp and offsets


def test_raised_cosine_ramp_shape() -> None:
    T = 1.5
    t = np.linspace(0.0, T, 301)
    g = np.array([ramp_gain(x, T) for x in t])
    assert g[0] == 0.0 and g[-1] == 1.0
    assert np.all(np.diff(g) >= 0)
    assert ramp_gain(T / 2, T) == pytest.approx(0.5)
    # Zero slope at both ends: no step put into the motor commands.
    h = 1e-4
    assert ramp_gain(h, T) / h < 1e-3
    assert (1.0 - ramp_gain(T - h, T)) / h < 1e-3
    assert ramp_gain(-1.0, T) == 0.0 and ramp_gain(10.0, T) == 1.0
    assert ramp_gain(0.1, 0.0) == 1.0


def test_offsets_are_bounded_sine_of_vehicle_time_and_zero_outside() -> None:
    cfg = ExcitationConfig(amplitude=0.04, ramp_s=1.0)
    start, stop = 100.0, 112.0
    t = np.arange(95.0, 117.0, 0.001)
    u = np.array([excitation_offsets(cfg, x, start, stop) for x in t])
    assert np.max(np.abs(u)) <= 0.04 + 1e-15
    assert np.max(np.abs(u)) > 0.0399
    outside = (t < start) | (t > stop)
    assert np.all(u[outside] == 0.0)
    # Along the pattern, and a 5 Hz sine at full amplitude between the ramps.
    assert np.allclose(u[:, 0], u[:, 1]) and np.allclose(u[:, 2], -u[:, 0])
    mid = (t > start + 1.0) & (t < stop - 1.0)
    expected = 0.04 * np.sin(2 * np.pi * 5.0 * (t[mid] - start))
    assert np.allclose(u[mid, 0], expected, atol=1e-12)
    # Ramp-out mirrors ramp-in: same envelope tau after the start and before the stop.
    tau = 0.33
    w = 2 * np.pi * 5.0
    env_in = excitation_offsets(cfg, start + tau, start, stop)[0] / math.sin(w * tau)
    env_out = excitation_offsets(cfg, stop - tau, start, stop)[0] / math.sin(
        w * (stop - tau - start)
    )
    assert env_in == pytest.approx(env_out) == pytest.approx(0.04 * ramp_gain(tau, 1.0))


# ----------------------------------------------------------------------------- vehicle clock


def _feed(
    clock: VehicleClock,
    *,
    rate: float,
    t_local_end: float,
    hz: float,
    seed: int = 0,
    latency_s: float = 0.002,
    jitter_s: float = 0.004,
    v0: float = 50.0,
) -> list[tuple[float, float]]:
    """Reports every 1/hz vehicle s, delivered late by latency + exp(jitter)."""
    rng = random.Random(seed)
    deliveries = []
    k = 0
    while True:
        t_v = v0 + k / hz
        gen = (t_v - v0) / rate
        if gen > t_local_end:
            break
        d = latency_s + rng.expovariate(1.0 / jitter_s)
        if rng.random() < 0.03:
            d += 0.05  # bursts
        if rng.random() > 0.05:  # 5 % lost
            deliveries.append((gen + d, t_v))
        k += 1
    deliveries.sort()
    for rcv, t_v in deliveries:
        clock.observe(rcv, t_v)
    return deliveries


def test_clock_is_none_before_reports() -> None:
    c = VehicleClock()
    assert c.now(1.0) is None and c.latest_time_s is None


@pytest.mark.parametrize("rate", [1.0, 10.0, 0.5])
def test_clock_tracks_vehicle_time_and_rate_under_jitter(rate: float) -> None:
    c = VehicleClock()
    errs = []
    rng = random.Random(3)
    deliveries = _feed(VehicleClock(), rate=rate, t_local_end=6.0, hz=250.0)
    # Interleave reports and queries as a service would.
    i = 0
    t = 0.0
    while t < 6.0:
        while i < len(deliveries) and deliveries[i][0] <= t:
            c.observe(*deliveries[i])
            i += 1
        est = c.now(t)
        if t > 3.0 and est is not None:
            errs.append(est - (50.0 + rate * t))
        t += 0.01 * (0.5 + rng.random())
    assert c.rate == pytest.approx(rate, rel=0.01)
    e = np.array(errs)
    # Lags by about the least delay (2 ms local), never leads, stays steady:
    # a phase jitter below 1.5 ms (0.05 rad at 5 Hz) although the delays
    # themselves spread by 4 ms (exponential) plus 50 ms bursts.
    assert np.all(e <= 1e-9)
    assert -(0.002 + 0.002) * rate <= np.mean(e) <= 0.0
    assert np.std(e) < 0.0015 * max(rate, 1.0)
    assert np.all(e >= -0.015 * max(rate, 1.0))


def test_clock_never_goes_backwards() -> None:
    c = VehicleClock()
    _feed(c, rate=1.0, t_local_end=2.0, hz=100.0)
    a = c.now(2.0)
    # An out-of-order, much-delayed report and an earlier query time.
    c.observe(2.01, 50.5)
    b = c.now(1.9)
    assert a is not None and b is not None and b >= a


def test_clock_detects_a_reboot_and_restarts() -> None:
    c = VehicleClock()
    _feed(c, rate=1.0, t_local_end=3.0, hz=100.0)
    assert c.observe(3.1, 50.0 + 3.1) is False
    assert c.observe(3.2, 0.05) is False  # could be one very late packet
    assert c.observe(3.204, 0.054) is False
    assert c.observe(3.208, 0.058) is True  # a run of them: a reboot
    est = c.now(3.208)
    assert est is not None and est == pytest.approx(0.058, abs=1e-6)
    assert c.rate == 1.0  # back to nominal until refitted


def test_clock_ignores_non_finite_timestamps() -> None:
    c = VehicleClock()
    assert c.observe(1.0, math.nan) is False
    assert c.now(1.0) is None


def test_clock_follows_a_rate_change() -> None:
    # An emulator falling behind its speedup on a busy machine: 10x then 8x.
    c = VehicleClock()
    t, v = 0.0, 0.0
    while t < 8.0:
        rate = 10.0 if t < 4.0 else 8.0
        c.observe(t + 0.001, v)
        t += 0.004
        v += 0.004 * rate
    assert c.rate == pytest.approx(8.0, rel=0.02)
    est = c.now(t)
    assert est is not None and abs(est - v) < 0.05
