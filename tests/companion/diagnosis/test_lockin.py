"""The lock-in estimator against ground truth on non-uniform, lossy samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.diagnosis.config import DiagnosisConfig
from companion.diagnosis.lockin import (
    WindowSums,
    accumulate_batch,
    lockin_fit,
    reference_signal,
    solve_windows,
    stack_windows,
    window_indices,
)

CFG = DiagnosisConfig()
F_E = CFG.excitation_freq_hz


def _window_samples(
    rng: np.random.Generator, *, rate_hz: float = 200.0, loss: float = 0.2, jitter_s: float = 0.002
) -> np.ndarray:
    """Sample times of one 2 s window: 200 Hz nominal, 20 % lost, +-2 ms jitter."""
    n = int(CFG.window_s * rate_hz)
    t = np.arange(n) / rate_hz + 0.5 / rate_hz + rng.uniform(-jitter_s, jitter_s, n)
    return np.sort(t[rng.random(n) >= loss])


def _monte_carlo(
    seed: int, runs: int, sigma: float, amp: float, phase: float, **extra: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a_hat, p_hat, crb = [], [], []
    for _ in range(runs):
        t = _window_samples(rng)
        x = amp * np.sin(2 * np.pi * F_E * (t - 1.0) + phase) + 7.0 + rng.normal(0, sigma, t.size)
        x += extra.get("slope", 0.0) * t
        for f_hz, a_hz in ((2.0, extra.get("a2", 0.0)), (8.0, extra.get("a8", 0.0))):
            x += a_hz * np.sin(2 * np.pi * f_hz * t + 0.7)
        fit = lockin_fit(t, x, CFG, centre_s=1.0)
        a_hat.append(fit.amplitude)
        p_hat.append(fit.phase_rad)
        crb.append(2 * sigma**2 / t.size)
    return np.array(a_hat), np.array(p_hat), np.array(crb)


def test_amplitude_and_phase_unbiased_on_lossy_jittered_samples() -> None:
    amp, phase, sigma = 1.0, 0.6, 0.5
    a_hat, p_hat, crb = _monte_carlo(11, 600, sigma, amp, phase)
    se_mean = math.sqrt(float(np.mean(crb)) / a_hat.size)
    # At SNR ~ 16 the amplitude's Rician bias (sigma_A^2 / 2A) is < 1e-4: below 4 se.
    assert abs(float(np.mean(a_hat)) - amp) < 4 * se_mean
    assert abs(float(np.mean(p_hat)) - phase) < 4 * se_mean / amp


def test_variance_within_cramer_rao_bound() -> None:
    a_hat, _, crb = _monte_carlo(12, 800, 0.3, 1.0, -1.1)
    ratio = float(np.var(a_hat, ddof=1) / np.mean(crb))
    # var(A) >= 2 sigma^2 / N; the estimator must stay within 1.2x of it.
    # The lower limit only guards against a test that cannot fail (sampling
    # error of an 800-run variance is ~5 %).
    assert 0.8 < ratio < 1.2, ratio


def test_uncertainty_estimate_matches_scatter() -> None:
    rng = np.random.default_rng(5)
    ses, amps = [], []
    for _ in range(300):
        t = _window_samples(rng)
        x = 2.0 * np.sin(2 * np.pi * F_E * t) + rng.normal(0, 0.4, t.size)
        fit = lockin_fit(t, x, CFG, centre_s=1.0)
        ses.append(fit.amplitude_se)
        amps.append(fit.amplitude)
    assert float(np.std(amps)) == pytest.approx(float(np.mean(ses)), rel=0.15)


def test_interferers_and_linear_drift_rejected() -> None:
    amp = 1.0
    clean, _, _ = _monte_carlo(13, 300, 0.05, amp, 0.3)
    drift, _, _ = _monte_carlo(13, 300, 0.05, amp, 0.3, slope=3.0)
    inter, _, _ = _monte_carlo(13, 300, 0.05, amp, 0.3, a2=1.0, a8=1.0)
    # Same noise draws: the differences are what drift and interferers leak.
    # A linear drift lies in the model: removed exactly.
    assert float(np.max(np.abs(drift - clean))) < 1e-9
    # Interferers as large as the response itself, 2 Hz and 8 Hz: on 20 %
    # random loss part of them aliases like noise, which no linear estimator
    # avoids (~31 dB each, measured); both together at least 26 dB below the
    # interferer amplitude, and no bias beyond 1.5 %.
    leak = inter - clean
    assert float(np.sqrt(np.mean(leak**2))) < 10 ** (-26 / 20) * amp
    assert abs(float(np.mean(leak))) < 0.015 * amp
    # The textbook product lock-in on the same lossy samples is not immune:
    # it must be the least-squares fit doing the work, not an easy test.
    rng = np.random.default_rng(13)
    t = _window_samples(rng)
    x = amp * np.sin(2 * np.pi * F_E * t) + 1.0 * np.sin(2 * np.pi * 2.0 * t) + 3.0 * t + 7.0
    xs = 2 * np.mean(x * np.sin(2 * np.pi * F_E * t))
    yc = 2 * np.mean(x * np.cos(2 * np.pi * F_E * t))
    assert abs(math.hypot(xs, yc) - amp) > 0.1 * amp


def test_window_grid_is_fixed_in_vehicle_time() -> None:
    cfg = DiagnosisConfig(window_periods=10, window_step_periods=5)
    assert list(window_indices(0.0, cfg)) == [-1, 0]
    assert list(window_indices(2.5, cfg)) == [1, 2]
    assert list(window_indices(2.0, cfg)) == [1, 2]
    assert list(window_indices(1.999, cfg)) == [0, 1]


def test_reference_projection_recovers_excitation_amplitude() -> None:
    t = np.linspace(0, 2, 400, endpoint=False)
    pattern = np.array(CFG.excitation_pattern)
    cmd = 0.47 + 0.012 * np.sin(2 * np.pi * F_E * t)[:, None] * pattern + [0.01, -0.01, 0.0, 0.0]
    r = reference_signal(cmd, CFG)
    fit = lockin_fit(t, r, CFG, centre_s=1.0)
    assert fit.amplitude == pytest.approx(0.012, rel=1e-9)


def test_streaming_sums_equal_batch_sums() -> None:
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(10.0, 16.0, 900))
    x = rng.normal(5.0, 1.0, (t.size, CFG.n_rotors, 4))
    valid = rng.random((t.size, CFG.n_rotors)) > 0.1
    ta = np.arange(9.5, 16.5, 0.01)
    ref = np.sin(2 * np.pi * F_E * ta)
    batch = accumulate_batch(
        t, x[None], valid[None], ta, ref[None], np.ones((1, ta.size), dtype=bool), CFG
    )
    stream: dict[int, WindowSums] = {}
    for k in range(t.size):
        for w in window_indices(float(t[k]), CFG):
            stream.setdefault(w, WindowSums.empty(w, CFG)).add_esc(float(t[k]), x[k], valid[k], CFG)
    for k in range(ta.size):
        for w in window_indices(float(ta[k]), CFG):
            stream.setdefault(w, WindowSums.empty(w, CFG)).add_reference(
                float(ta[k]), float(ref[k]), CFG
            )
    s = stack_windows(list(stream.values()), CFG)
    np.testing.assert_array_equal(batch.index, s.index)
    for name in ("gram", "xty", "xtx", "ref_gram", "ref_xty", "ref_xtx"):
        np.testing.assert_allclose(getattr(batch, name), getattr(s, name), rtol=1e-10, atol=1e-9)
    for name in ("count", "ref_count", "first_s", "last_s", "max_gap_s", "ref_max_gap_s"):
        np.testing.assert_allclose(getattr(batch, name), getattr(s, name), rtol=1e-12)
    e_b, e_s = solve_windows(batch, CFG), solve_windows(s, CFG)
    np.testing.assert_allclose(e_b.amplitude, e_s.amplitude, rtol=1e-9)
    assert e_b.reasons == e_s.reasons


def test_span_and_gaps_fast_path_matches_general() -> None:
    from companion.diagnosis.lockin import _span_and_gaps

    rng = np.random.default_rng(8)
    t = np.sort(rng.uniform(0.0, 2.0, 300))
    full = np.ones((2, t.size, 4), dtype=bool)
    almost = full.copy()
    almost[1, 0, 3] = False  # forces the general path
    f_fast, l_fast, g_fast = _span_and_gaps(t, full)
    f_gen, l_gen, g_gen = _span_and_gaps(t, almost)
    np.testing.assert_array_equal(f_fast[0], f_gen[0])
    np.testing.assert_array_equal(l_fast, l_gen)
    np.testing.assert_allclose(g_fast[0], g_gen[0])
    assert f_gen[1, 3] == t[1] and g_fast[0, 0] == pytest.approx(np.max(np.diff(t)))


def _arrival_stamped(
    rng: np.random.Generator, jitter_std_s: float, window_s: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Irregular 10-50 Hz sampling; (true sample times, receiver-side stamps)."""
    t = np.cumsum(1.0 / rng.uniform(10.0, 50.0, int(60 * window_s)))
    t = t[t < window_s]
    return t, t + rng.normal(0.0, jitter_std_s, t.size)


@pytest.mark.slow
def test_arrival_stamp_jitter_attenuates_amplitude_as_predicted_and_ratios_cancel_it() -> None:
    # Samples taken at t, stamped on arrival at t + e, e ~ N(0, 3 ms): the fit
    # sees x(t_stamp - e), whose expectation is exp(-(w sigma)^2 / 2) times the
    # sinusoid (the characteristic function of e). That is the only bias: the
    # least-squares fit itself is unbiased on the irregular times. Speed and
    # current of one ESC travel in one message and share its stamp, so their
    # ratio (every score) is unbiased.
    rng = np.random.default_rng(21)
    jitter, sigma, amp, phase, ratio = 0.003, 0.05, 1.0, 0.6, 0.3
    w = 2 * np.pi * F_E
    a_hat, r_hat, p_hat = [], [], []
    for _ in range(2000):
        t, stamp = _arrival_stamped(rng, jitter)
        x = amp * np.sin(w * (t - 1.0) + phase) + 7.0 + rng.normal(0, sigma, t.size)
        y = ratio * amp * np.sin(w * (t - 1.0) + phase - 0.2) + 2.0
        y = y + rng.normal(0, ratio * sigma, t.size)
        fx = lockin_fit(stamp, x, CFG, centre_s=1.0)
        fy = lockin_fit(stamp, y, CFG, centre_s=1.0)
        a_hat.append(fx.amplitude)
        r_hat.append(fy.amplitude / fx.amplitude)
        p_hat.append(fx.phase_rad)
    a, r, p = np.array(a_hat), np.array(r_hat), np.array(p_hat)
    se_a = float(np.std(a)) / math.sqrt(a.size)
    attenuation = math.exp(-((w * jitter) ** 2) / 2)  # 0.99557 at 5 Hz, 3 ms
    bias = float(np.mean(a)) / amp - 1.0
    # Stated bound: |bias| <= (w sigma_t)^2 / 2 + 4 se = 0.44 % + 0.13 %.
    assert abs(bias) < (1.0 - attenuation) + 4 * se_a, bias
    # ... and it is that attenuation, not something else (4 se).
    assert abs(float(np.mean(a)) - attenuation * amp) < 4 * se_a, (bias, attenuation)
    # Phase unbiased (zero-mean jitter; a constant latency cancels against
    # the reference, which is fitted the same way).
    assert abs(float(np.mean(p)) - phase) < 4 * float(np.std(p)) / math.sqrt(p.size)
    # Ratio of two channels sharing the stamps: no attenuation left; the
    # residual second-order bias of a ratio of noisy amplitudes is ~(se/A)^2
    # ~ 3e-4 here.
    se_r = float(np.std(r)) / math.sqrt(r.size)
    assert abs(float(np.mean(r)) / ratio - 1.0) < 4 * se_r / ratio + 1e-3


def test_jittered_irregular_slow_telemetry_through_the_windows() -> None:
    # The same receiver-stamped 10-50 Hz telemetry through the window logic,
    # with the excitation its measured rate supports (plan_excitation): the
    # windows are valid and the pair score (a ratio) is unbiased.
    from companion.diagnosis import analyse_session, plan_excitation
    from companion.diagnosis.plan import ExcitationPlan

    rng = np.random.default_rng(22)
    duration = 120.0
    t_true = np.cumsum(1.0 / rng.uniform(10.0, 50.0, int(60 * duration)))
    t_true = t_true[t_true < duration]
    stamp = t_true + rng.normal(0.0, 0.003, t_true.size)
    rate = (t_true.size - 1) / (t_true[-1] - t_true[0])
    plan = plan_excitation([rate] * 4, 0.5, 5.0)
    assert isinstance(plan, ExcitationPlan)
    cfg = plan.apply(CFG)
    w = 2 * np.pi * cfg.excitation_freq_hz
    pattern = np.array([1.0, 1.0, -1.0, -1.0])
    s_true = np.sin(w * t_true)[:, None] * pattern
    gain = np.array([1.1, 1.0, 1.0, 1.0])  # rotor 1's current response 10 % larger
    rpm = 6000 + 150 * s_true + rng.normal(0, 20, (t_true.size, 4))
    cur = 8 + 0.6 * gain * np.sin(w * t_true - 0.2)[:, None] * pattern
    cur = cur + rng.normal(0, 0.05, (t_true.size, 4))
    volt = np.full((t_true.size, 4), 15.2)
    ta = np.arange(-0.5, duration + 0.5, 0.02)
    cmd = 0.5 + 0.015 * np.sin(w * ta)[:, None] * pattern
    f = analyse_session(stamp, rpm, volt, cur, ta, cmd, cfg)
    assert f.windows_used >= (f.windows_total - 4) / 2 >= 5, f.invalid_reasons
    assert f.s12 == pytest.approx(math.log(1.1), abs=0.02)
    assert f.s34 == pytest.approx(0.0, abs=0.02)


def test_windows_past_the_session_ends_say_so_and_a_real_reference_hole_still_counts() -> None:
    # Windows overlap by half: the two at each end of a session reach past its data.
    # They used to fail as "actuator reference has gaps" (the reference is checked
    # first), which read as lost SERVO_OUTPUT_RAW on ArduPilot; a hole in the
    # middle of the reference is still one.
    from companion.diagnosis.lockin import WINDOW_PAST_DATA

    rng = np.random.default_rng(5)
    w = 2 * np.pi * F_E
    pattern = np.array([1.0, 1.0, -1.0, -1.0])
    t = np.arange(10.0, 30.0, 0.005)
    rpm = 6000 + 150 * np.sin(w * t)[:, None] * pattern + rng.normal(0, 20, (t.size, 4))
    x = np.stack([rpm, np.full_like(rpm, 8.0), np.full_like(rpm, 120.0), np.full_like(rpm, 15.0)])
    x = np.moveaxis(x, 0, -1)
    hole = (t > 20.0) & (t < 20.3)  # 300 ms of SERVO_OUTPUT_RAW lost mid-session
    ta = t[~hole]
    ref = reference_signal(0.5 + 0.015 * np.sin(w * ta)[:, None] * pattern, CFG)
    batch = accumulate_batch(
        t, x[None], np.ones((1, t.size, 4), bool), ta, ref[None], np.ones((1, ta.size), bool), CFG
    )
    est = solve_windows(batch, CFG)
    reasons = dict(zip(est.start_s.round(3), est.reasons[0], strict=True))
    inside = {s: r for s, r in reasons.items() if s >= 10.0 and s + CFG.window_s <= 30.0}
    edges = {s: r for s, r in reasons.items() if s not in inside}
    assert sorted(edges) == [9.0, 29.0]  # 2 s windows every 1 s on 10-30 s of data
    assert set(edges.values()) == {WINDOW_PAST_DATA}
    across_hole = {s for s in inside if s < 20.3 and s + CFG.window_s > 20.0}
    assert {inside[s] for s in across_hole} == {"actuator reference has gaps"}
    assert all(inside[s] is None for s in inside if s not in across_hole)
