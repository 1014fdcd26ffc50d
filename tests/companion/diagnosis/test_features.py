"""Session features and scores on synthetic sessions with known ground truth."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from companion.diagnosis import (
    DiagnosisConfig,
    SessionAccumulator,
    SessionFeatures,
    analyse_session,
)
from tests.companion.diagnosis._synth import make_session

CFG = DiagnosisConfig()


def _features(**kwargs: Any) -> SessionFeatures:
    seed = int(kwargs.pop("seed", 0))
    s = make_session(np.random.default_rng(seed), **kwargs)
    return analyse_session(*s.arrays(), CFG)


def test_pair_score_recovers_a_known_sensitivity_ratio() -> None:
    ai = np.array([0.6 * 1.10, 0.6, 0.6, 0.6 * 0.95])
    f = _features(amp_current_a=ai, rpm_noise=2.0, current_noise=0.01, seed=1)
    med = f.pair_medians()
    assert med["s12"] == pytest.approx(math.log(1.10), abs=0.003)
    assert med["s34"] == pytest.approx(math.log(1 / 0.95), abs=0.003)
    iso = f.isolation_medians()
    assert iso[0] == pytest.approx(math.log(1.10), abs=0.004)
    assert int(np.argmax(iso)) == 0


def test_phases_are_relative_to_the_applied_excitation() -> None:
    f = _features(phase_speed_rad=-0.4, phase_current_rad=0.3, rpm_noise=1.0, current_noise=0.005)
    np.testing.assert_allclose(f.phase_speed_rad, -0.4, atol=0.01)
    np.testing.assert_allclose(f.phase_current_rad, 0.3, atol=0.01)


def test_scores_invariant_to_common_multiplicative_drift() -> None:
    ai = np.array([0.66, 0.6, 0.6, 0.6])
    n = 4000
    constant = np.full(n, 1.03)
    slow = 1.0 + 0.02 * np.sin(2 * np.pi * 0.01 * np.arange(n) / 200.0)
    ref = _features(amp_current_a=ai, seed=4)
    for gain in (constant, slow):
        drifted = _features(amp_current_a=ai, seed=4, gain=gain)
        for name in ("s12", "s34"):
            # Same noise draw: only the drift differs between the two sessions.
            assert drifted.pair_medians()[name] == pytest.approx(ref.pair_medians()[name], abs=1e-3)
        np.testing.assert_allclose(drifted.isolation_medians(), ref.isolation_medians(), atol=1e-3)
    # ... while the common-mode indicator does see a common gain.
    assert _features(seed=4, gain=constant).cm_rpm == pytest.approx(1.03 * ref.cm_rpm, rel=1e-3)


def test_steady_state_feature_tracks_power_per_speed_cubed() -> None:
    i0 = np.array([8.0 * 1.05, 8.0, 8.0, 8.0])
    f = _features(mean_current_a=i0, rpm_noise=2.0, current_noise=0.01)
    assert f.steady_isolation()[0] == pytest.approx(math.log(1.05), abs=1e-3)
    assert abs(f.speed_isolation()[0]) < 1e-3


def test_streaming_and_batch_give_the_same_features() -> None:
    s = make_session(np.random.default_rng(9), duration_s=8.0)
    batch = analyse_session(*s.arrays(), CFG)
    acc = SessionAccumulator(CFG)
    events = [(t, 0, k) for k, t in enumerate(s.t_s)] + [(t, 1, k) for k, t in enumerate(s.act_t_s)]
    for t, kind, k in sorted(events):
        if kind == 0:
            acc.add_esc(t, s.rpm[k], s.voltage_v[k], s.current_a[k])
        else:
            acc.add_actuator(t, s.command[k])
    acc.add_temperature(1.0, [40.0, 42.0, float("nan"), 44.0])
    stream = acc.features()
    assert stream.windows_used == batch.windows_used > 0
    for name in ("s12", "s34"):
        assert stream.pair_medians()[name] == pytest.approx(batch.pair_medians()[name], abs=1e-9)
    np.testing.assert_allclose(stream.mean_current_a, batch.mean_current_a, rtol=1e-9)
    assert stream.mean_temperature_c == pytest.approx(42.0)


def test_features_round_trip_through_strict_json() -> None:
    f = _features(seed=2)
    text = json.dumps(f.to_dict(), allow_nan=False)
    g = SessionFeatures.from_dict(json.loads(text))
    assert g.windows_used == f.windows_used
    assert g.pair_medians() == pytest.approx(f.pair_medians())
    assert g.steady_cm == pytest.approx(f.steady_cm)
    assert g.to_dict()["summary"] == f.to_dict()["summary"]


def test_window_validity_rejects_gaps_and_missing_excitation() -> None:
    s = make_session(np.random.default_rng(3), duration_s=10.0)
    hole = (s.t_s > 41.0) & (s.t_s < 42.0)
    f = analyse_session(
        s.t_s[~hole],
        s.rpm[~hole],
        s.voltage_v[~hole],
        s.current_a[~hole],
        s.act_t_s,
        s.command,
        CFG,
    )
    full = analyse_session(*s.arrays(), CFG)
    assert f.windows_used < full.windows_used
    assert any("gap" in reason for reason in f.invalid_reasons)
    flat = np.full_like(s.command, 0.5)
    g = analyse_session(s.t_s, s.rpm, s.voltage_v, s.current_a, s.act_t_s, flat, CFG)
    assert g.windows_used == 0
    assert any("excitation" in reason for reason in g.invalid_reasons)


def test_streaming_tolerates_short_rows_and_nan_like_batch() -> None:
    s = make_session(np.random.default_rng(21), duration_s=8.0)
    rpm = s.rpm.copy()
    rpm[::7, 1] = np.nan
    acc = SessionAccumulator(CFG)
    for k, t in enumerate(s.act_t_s):
        acc.add_actuator(t, tuple(s.command[k]))
    for k, t in enumerate(s.t_s):
        row = tuple(rpm[k]) if k % 11 else tuple(rpm[k, :3])  # rotor 4 missing now and then
        acc.add_esc(t, row, tuple(s.voltage_v[k]), tuple(s.current_a[k]))
    rpm_b = rpm.copy()
    rpm_b[::11, 3] = np.nan
    batch = analyse_session(s.t_s, rpm_b, s.voltage_v, s.current_a, s.act_t_s, s.command, CFG)
    stream = acc.features()
    assert stream.windows_used == batch.windows_used > 0
    np.testing.assert_allclose(stream.amp_current_a, batch.amp_current_a, rtol=1e-9)
    acc.reset()
    assert acc.features().windows_used == 0 and acc.esc_samples == 0
