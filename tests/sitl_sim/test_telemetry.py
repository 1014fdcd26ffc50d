"""Noise presets and the common-mode drift (docs/METHOD.md, "Test campaign" and "Noise presets")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_sim.batch import BatchRecord
from sitl_sim.telemetry import (
    DRAW_BLOCK_REPORTS,
    DriftSpec,
    LiveEscNoise,
    RealisticNoise,
    _ou_rows_numpy,
    apply_noise,
    drift_series,
    time_std,
)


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


def _per_report_reference(
    preset: str, n: int, rng: np.random.Generator, reports: list[tuple[float, list[float]]]
) -> list[tuple[list[float], list[float], list[float]]]:
    """The live noise as it was written before its draws came in blocks: one draw of
    ``3 + 3 n`` values per report (the drift's decay computed at each report)."""
    drift, real = DriftSpec(), RealisticNoise()
    d = rng.standard_normal(3).tolist()
    t_last: float | None = None
    mean = var = np.zeros((3, n))
    out = []
    for t_s, x in reports:
        rpm, volt, cur = x[:n], x[n : 2 * n], x[2 * n :]
        z = rng.standard_normal(3 + 3 * n).tolist()
        dt = 0.0 if t_last is None else max(0.0, t_s - t_last)
        if t_last is not None:
            alpha = math.exp(-2.0 * math.pi * drift.cutoff_hz * dt)
            g = math.sqrt(1.0 - alpha * alpha)
            d = [alpha * d[j] + g * z[j] for j in range(3)]
        fw, fi, fv = (1.0 + f * dj for f, dj in zip((0.01, 0.015, 0.02), d, strict=True))
        w = z[3:]
        if preset == "realistic":
            out.append(
                (
                    [round((rpm[i] * fw + 20.0 * w[i]) / 1.0) * 1.0 for i in range(n)],
                    [volt[i] * fv + real.voltage_std_v * w[2 * n + i] for i in range(n)],
                    [cur[i] * fi + real.current_std_a * w[n + i] for i in range(n)],
                )
            )
        else:
            arr = np.array([rpm, cur, volt])
            if t_last is None:
                mean = arr.copy()
            else:
                k = 1.0 - math.exp(-dt / 2.0) if dt > 0 else 0.0
                delta = arr - mean
                mean = mean + k * delta
                var = (1.0 - k) * (var + k * delta * delta)
            sd = (np.sqrt(var) * 0.02).tolist()
            out.append(
                (
                    [rpm[i] * fw + sd[0][i] * w[i] for i in range(n)],
                    [volt[i] * fv + sd[2][i] * w[2 * n + i] for i in range(n)],
                    [cur[i] * fi + sd[1][i] * w[n + i] for i in range(n)],
                )
            )
        t_last = t_s
    return out


@pytest.mark.parametrize("preset", ["realistic", "paper"])
def test_live_noise_drawn_in_blocks_is_the_per_report_stream(preset: str) -> None:
    # Block draws reproduce one-draw-per-report exactly (the same values in the same
    # order from the generator), across block boundaries and at uneven intervals.
    gen = np.random.default_rng(11)
    n_reports = 3 * DRAW_BLOCK_REPORTS + 17
    stamps = np.cumsum(gen.choice([0.0, 0.001, 0.004, 0.0043, 0.1], n_reports))
    values = gen.random((n_reports, 12)) * np.repeat([4500.0, 15.0, 2.6], 4)
    reports = [(float(t), v.tolist()) for t, v in zip(stamps, values, strict=True)]
    live = LiveEscNoise(preset, 4, np.random.default_rng(7))
    got = [live.apply_floats(t, x[:4], x[4:8], x[8:]) for t, x in reports]
    want = _per_report_reference(preset, 4, np.random.default_rng(7), reports)
    assert got == want


@pytest.mark.parametrize("shape", [(25, 4000, 4), (7, 401, 4), (1, 10, 1), (3, 2, 6)])
def test_time_std_is_numpys_std_over_samples_bit_for_bit(shape: tuple[int, int, int]) -> None:
    # Compiled (where numba is) it must still be numpy's figure: the paper preset's
    # noise level, and so every campaign draw, rides on it.
    x = np.random.default_rng(5).standard_normal(shape) * 37.0 + 500.0
    assert np.array_equal(time_std(x), x.std(axis=1, keepdims=True))
    assert np.array_equal(time_std(x[:, ::2]), x[:, ::2].std(axis=1, keepdims=True))


@pytest.mark.parametrize("shape", [(3, 20, 4000), (3, 1, 5), (2, 7, 1)])
def test_compiled_drift_is_the_vector_recursion_bit_for_bit(shape: tuple[int, ...]) -> None:
    fs_hz, cutoff_hz = 200.0, 0.01
    got = drift_series(shape, fs_hz, np.random.default_rng(1), cutoff_hz)
    alpha = math.exp(-2.0 * math.pi * cutoff_hz / fs_hz)
    e = np.random.default_rng(1).standard_normal(shape)
    want = _ou_rows_numpy(e, math.sqrt(1.0 - alpha * alpha), alpha)
    assert np.array_equal(got, want)
    assert np.array_equal(got[..., 0], e[..., 0])  # starts stationary
