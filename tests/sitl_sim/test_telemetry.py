"""Noise presets and the common-mode drift (docs/METHOD.md, "Test campaign" and "Noise presets")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.batch import BatchRecord
from sitl_sim.telemetry import DriftSpec, LiveEscNoise, apply_noise, drift_series


def _record(n_veh: int = 64, n_samp: int = 4000, fs: float = 200.0) -> BatchRecord:
    t = np.arange(1, n_samp + 1) / fs
    s = np.sin(2 * np.pi * 5 * t)
    w = (474.0 + 15.0 * s)[None, :, None] * np.ones((n_veh, 1, 4))
    i = (2.6 + 0.9 * s)[None, :, None] * np.ones((n_veh, 1, 4))
    v = np.full((n_veh, n_samp, 4), 15.1)
    return BatchRecord(
        t_s=t,
        omega_rad_s=w,
        current_a=i,
        voltage_v=v,
        command=np.zeros_like(w),
        temperature_c=np.zeros_like(w),
    )


def test_drift_is_stationary_unit_std_and_slow() -> None:
    rng = np.random.default_rng(0)
    d = drift_series((400, 20000), 200.0, rng, 0.01)
    assert d[:, 0].std() == pytest.approx(1.0, rel=0.15)
    assert d[:, -1].std() == pytest.approx(1.0, rel=0.15)
    # An Ornstein-Uhlenbeck process: the change over 400 samples (2 s) has the
    # std sqrt(2 (1 - alpha^400)); at 0.01 Hz that is about half the stationary std.
    alpha = math.exp(-2 * math.pi * 0.01 / 200.0)
    assert np.std(d[:, 400] - d[:, 0]) == pytest.approx(math.sqrt(2 * (1 - alpha**400)), rel=0.15)


def test_none_is_exact() -> None:
    rec = _record()
    assert apply_noise(rec, "none", np.random.default_rng(0)) is rec


def test_realistic_levels() -> None:
    rec = _record()
    drift = DriftSpec(voltage_frac=0.0, speed_frac=0.0, current_frac=0.0)
    out = apply_noise(rec, "realistic", np.random.default_rng(1), drift=drift)
    rpm = out.omega_rad_s * 60 / (2 * math.pi)
    assert np.allclose(rpm, np.round(rpm), rtol=0, atol=1e-9)
    rpm_err = rpm - rec.omega_rad_s * 60 / (2 * math.pi)
    assert rpm_err.std() == pytest.approx(20.0, rel=0.05)
    assert (out.current_a - rec.current_a).std() == pytest.approx(0.25, rel=0.05)
    assert (out.voltage_v - rec.voltage_v).std() == pytest.approx(0.05, rel=0.05)


def test_paper_white_noise_is_two_percent_of_signal_std() -> None:
    rec = _record()
    drift = DriftSpec(voltage_frac=0.0, speed_frac=0.0, current_frac=0.0)
    out = apply_noise(rec, "paper", np.random.default_rng(2), drift=drift)
    err = out.current_a - rec.current_a
    assert err.std() == pytest.approx(0.02 * rec.current_a[0, :, 0].std(), rel=0.05)


def test_drift_is_common_to_all_rotors_and_scaled() -> None:
    rec = _record(n_veh=256, n_samp=400)
    out = apply_noise(rec, "paper", np.random.default_rng(3))
    ratio = out.voltage_v / rec.voltage_v
    # Common mode: the four ESCs move together (white part is zero for a constant signal).
    assert np.allclose(ratio[..., 0], ratio[..., 3])
    assert np.std(ratio[:, 0, 0] - 1.0) == pytest.approx(0.02, rel=0.25)


def test_live_noise_matches_presets_and_is_seeded() -> None:
    rpm = np.full(4, 4500.0)
    v = np.full(4, 15.0)
    i = np.full(4, 2.6)
    a = LiveEscNoise("realistic", 4, np.random.default_rng(5))
    b = LiveEscNoise("realistic", 4, np.random.default_rng(5))
    ra = [a.apply(k * 0.004, rpm, v, i) for k in range(2000)]
    rb = [b.apply(k * 0.004, rpm, v, i) for k in range(2000)]
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(ra, rb, strict=True))
    cur = np.array([x[2] for x in ra])
    assert np.std(cur[:, 0] - cur[:, 1]) / math.sqrt(2) == pytest.approx(0.25, rel=0.1)
    with pytest.raises(ValueError):
        LiveEscNoise("loud", 4, np.random.default_rng(0))
