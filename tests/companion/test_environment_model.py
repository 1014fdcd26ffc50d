"""The history test: environment model + CUSUM on synthetic histories.

The histories (tests/companion/history_synth.py) are made with the model's own
physics: temperature spread 8 K, pressure-altitude spread 300 m, the bus
voltage over a 4S pack's range, no payload change unless asked. Statistical
assertions use fixed seeds and margins that the expected counts leave room for.
"""

from __future__ import annotations

import math
from statistics import median

import numpy as np
import pytest

from companion.environment_model import (
    INDICATORS,
    HistoryConfig,
    HistorySession,
    HistoryStatus,
    assess_history,
    cusum,
    siegmund_arl,
    standardised_residuals,
    threshold_for_arl,
)
from tests.companion.history_synth import DAY_S, T0_S, history

CFG = HistoryConfig()


def _session_index(time_s: float) -> int:
    return round((time_s - T0_S) / DAY_S)


def test_threshold_from_siegmunds_arl() -> None:
    # Tabulated one-sided ARL of k = 0.5, h = 5 is 930 (Siegmund's approximation: 938).
    assert siegmund_arl(0.5, 5.0) == pytest.approx(930.0, rel=0.02)
    assert siegmund_arl(0.5, 5.0, shift=1.0) == pytest.approx(10.4, rel=0.05)
    assert CFG.one_sided_arl == pytest.approx(12000.0)
    assert CFG.threshold_h == pytest.approx(7.54, abs=0.01)
    assert siegmund_arl(0.5, threshold_for_arl(3000.0, 0.5)) == pytest.approx(3000.0)


def test_cusum_false_alarm_rate_on_standard_normal_residuals_is_the_stated_one() -> None:
    # 3 indicators x 2,000 vehicles x 40 sessions of in-control residuals.
    rng = np.random.default_rng(1)
    z = rng.standard_normal((len(INDICATORS), 2000, 40))
    run = cusum(z, CFG.k_sigma, CFG.threshold_h)
    flagged = int(np.sum(np.any(run.alarm >= 0, axis=0)))
    rate = flagged / (2000 * 40)
    stated = CFG.false_alarms_per_session
    assert stated / 2 <= rate <= 2 * stated


def test_cusum_skips_nan_and_finds_a_one_sigma_shift() -> None:
    z = np.r_[np.zeros(10), np.full(30, 1.5)]
    z[12] = math.nan
    run = cusum(z, 0.5, CFG.threshold_h)
    assert int(run.alarm) == 18  # 8 of 1.0 above k past 10 (12 skipped)
    assert run.upper[12] == run.upper[11]
    assert float(np.max(run.lower)) == 0.0


def test_healthy_histories_with_environment_keep_the_stated_rate() -> None:
    rng = np.random.default_rng(2)
    n_vehicles, n_sessions = 100, 40
    flagged = sum(assess_history(history(rng, n_sessions)).flagged for _ in range(n_vehicles))
    # Stated 0.5 per 1,000 sessions: 2 expected at most; 4 would be twice the rate.
    assert flagged <= 2 * CFG.false_alarms_per_session * n_vehicles * n_sessions


def test_hover_speed_step_on_all_rotors_is_flagged_within_5_sessions() -> None:
    rng = np.random.default_rng(3)
    delays, sizes = [], []
    n_vehicles = 60
    for _ in range(n_vehicles):
        a = assess_history(history(rng, step_at=20, speed_step=0.025))
        if a.flagged and 20 <= _session_index(a.alarm_time_s) < 25:
            assert a.indicator == "hover speed"
            delays.append(_session_index(a.alarm_time_s) - 20 + 1)
            sizes.append(a.change)
    assert len(delays) >= 0.95 * n_vehicles
    assert median(delays) <= 3
    assert 0.015 <= median(sizes) <= 0.035


def test_declared_payload_does_not_alarm_an_undeclared_one_does() -> None:
    rng = np.random.default_rng(4)
    n_vehicles = 30
    declared = undeclared = 0
    for _ in range(n_vehicles):
        at = int(rng.integers(12, 30))
        declared += assess_history(history(rng, payload_at=at, declared=True)).flagged
        a = assess_history(history(rng, payload_at=at, declared=False))
        if a.flagged and at <= _session_index(a.alarm_time_s) < at + 5:
            undeclared += 1
            assert a.indicator == "hover speed" and a.change > 0.03
    # +10 % payload: +4.9 % hover speed when undeclared (docs/METHOD.md, "Environment").
    assert declared <= 1
    assert undeclared >= 0.95 * n_vehicles


def test_the_vehicle_mass_sets_what_a_declared_payload_explains() -> None:
    # The synthetic vehicles weigh 1.27 kg and take a +10 % payload, declared.
    # Told the right mass, the test expects the +4.9 % hover-speed step; told a
    # vehicle ten times heavier, it expects +0.5 % and the step is a change.
    rng = np.random.default_rng(6)
    right = wrong = 0
    for _ in range(10):
        sessions = history(rng, payload_at=15, declared=True)
        right += assess_history(sessions, HistoryConfig(vehicle_mass_kg=1.27)).flagged
        wrong += assess_history(sessions, HistoryConfig(vehicle_mass_kg=12.7)).flagged
    assert right == 0
    assert wrong >= 9


def test_physics_only_until_enough_sessions_then_the_free_slopes() -> None:
    rng = np.random.default_rng(5)
    sessions = history(rng, 40)
    speed = INDICATORS[0]
    early = standardised_residuals(sessions[: CFG.min_fit_sessions], speed, CFG)
    assert early.free == ()
    late = standardised_residuals(sessions, speed, CFG)
    assert set(late.free) == {"ln_voltage", "temperature_c"}
    assert np.all(np.isnan(late.z[: CFG.min_reference]))
    assert np.all(np.isfinite(late.z[CFG.min_reference :]))
    # The density exponent is fixed, never fitted.
    assert "ln_density" not in late.free


def test_too_few_sessions_is_insufficient_and_sessions_without_density_are_skipped() -> None:
    rng = np.random.default_rng(6)
    a = assess_history(history(rng, 5))
    assert a.status is HistoryStatus.INSUFFICIENT and not a.flagged
    no_air = [
        HistorySession(time_s=s.time_s, ln_speed=s.ln_speed, ln_p_w3=s.ln_p_w3)
        for s in history(rng, 20)
    ]
    b = assess_history(no_air)
    assert b.status is HistoryStatus.INSUFFICIENT
    assert "air density" in b.explanation


def test_in_control_assessment_and_its_json() -> None:
    rng = np.random.default_rng(7)
    shuffled = history(rng, 30)
    rng.shuffle(shuffled)  # type: ignore[arg-type]
    a = assess_history(shuffled)
    assert a.status is HistoryStatus.IN_CONTROL
    d = a.to_dict()
    assert d["status"] == "in_control" and d["indicator"] is None and d["change"] is None
    assert d["threshold_h"] == pytest.approx(7.54, abs=0.01)
    assert [s["name"] for s in d["indicators"]] == ["ln_speed", "ln_p_w3", "ln_cm"]
    assert all(s["n_monitored"] == 30 - CFG.min_reference for s in d["indicators"])


def test_from_features_reads_what_session_features_store() -> None:
    feats = {
        "mean_speed_rpm": [4500.0, 4600.0, None, 4550.0],
        "summary": {"steady_cm": -20.1, "cm_rpm": 310.0},
    }
    s = HistorySession.from_features(
        1.0, feats, air_density_kg_m3=1.2, payload_kg=math.nan, bus_voltage_v=15.5
    )
    assert s.ln_speed == pytest.approx(math.log(4550.0))
    assert s.ln_p_w3 == -20.1 and s.ln_cm == pytest.approx(math.log(310.0))
    assert math.isnan(s.temperature_c) and math.isnan(s.payload_kg)
    empty = HistorySession.from_features(2.0, None)
    assert math.isnan(empty.ln_speed) and math.isnan(empty.ln_cm)
