"""The history test: environment model + CUSUM on synthetic histories.

The histories (sitl_sim/campaign/synthetic_history.py) are made with the
model's own physics: temperature spread 8 K, pressure-altitude spread 300 m,
the bus voltage over a 4S pack's range, no payload change unless asked. Statistical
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
from sitl_sim.campaign.synthetic_history import DAY_S, T0_S, history

CFG = HistoryConfig()


def _session_index(time_s: float) -> int:
    return round((time_s - T0_S) / DAY_S)


def test_threshold_from_siegmunds_arl() -> None:
    # Tabulated one-sided ARL of k = 0.5, h = 5 is 930 (Siegmund's approximation: 938).
    assert siegmund_arl(0.5, 5.0) == pytest.approx(930.0, rel=0.02)
    assert siegmund_arl(0.5, 5.0, shift=1.0) == pytest.approx(10.4, rel=0.05)
    # 0.5 false alarms per 1,000 sessions over 4 indicators x 2 sides.
    assert CFG.one_sided_arl == pytest.approx(16000.0)
    assert CFG.threshold_h == pytest.approx(7.82, abs=0.01)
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
    # Four indicators share 0.5 false alarms per 1,000 sessions: ARL 16,000 per side.
    assert d["threshold_h"] == pytest.approx(7.82, abs=0.01)
    names = [s["name"] for s in d["indicators"]]
    assert names == ["ln_speed", "ln_p_w3", "ln_cm", "ln_current_ac_dc"]
    assert all(s["n_monitored"] == 30 - CFG.min_reference for s in d["indicators"][:3])
    # These synthetic sessions carry no current AC/DC ratio: never monitored.
    assert d["indicators"][3]["n_monitored"] == 0


def test_from_features_reads_what_session_features_store() -> None:
    feats = {
        "mean_speed_rpm": [4500.0, 4600.0, None, 4550.0],
        "summary": {"steady_cm": -20.1, "cm_rpm": 310.0},
        "ref_amplitude": 0.02,
    }
    s = HistorySession.from_features(
        1.0, feats, air_density_kg_m3=1.2, payload_kg=math.nan, bus_voltage_v=15.5
    )
    assert s.ln_speed == pytest.approx(math.log(4550.0))
    # The lock-in CM per unit of the applied excitation.
    assert s.ln_p_w3 == -20.1 and s.ln_cm == pytest.approx(math.log(310.0 / 0.02))
    no_ref = HistorySession.from_features(1.0, {**feats, "ref_amplitude": None})
    assert math.isnan(no_ref.ln_cm) and no_ref.ln_p_w3 == -20.1
    assert math.isnan(s.temperature_c) and math.isnan(s.payload_kg)
    empty = HistorySession.from_features(2.0, None)
    assert math.isnan(empty.ln_speed) and math.isnan(empty.ln_cm)


def test_current_ac_dc_ratio_from_the_stored_lock_in_amplitudes() -> None:
    feats = {
        "amp_current_a": [
            [0.40, 0.50, 9.0, 0.44],
            [0.42, 0.50, 9.0, 0.46],
            [0.38, 0.50, 9.0, 0.45],
        ],
        "mean_current_a": [1.0, 1.25, 1.0, 1.5],
        "current_valid": [True, True, False, True],
        "ref_amplitude": 0.01,
    }
    s = HistorySession.from_features(1.0, feats)
    # Rotor 3's current channel is refused: the median of rotors 1, 2, 4, per
    # unit of the applied excitation.
    per_rotor = [math.log(0.40 / 1.0), math.log(0.50 / 1.25), math.log(0.45 / 1.5)]
    assert s.ln_current_ac_dc == pytest.approx(median(per_rotor) - math.log(0.01))
    twice = HistorySession.from_features(1.0, {**feats, "ref_amplitude": 0.02})
    assert twice.ln_current_ac_dc == pytest.approx(s.ln_current_ac_dc - math.log(2.0))
    none_valid = HistorySession.from_features(1.0, {**feats, "current_valid": [False] * 4})
    assert math.isnan(none_valid.ln_current_ac_dc)
    bare = {"mean_current_a": [1.0], "amp_current_a": [[0.4]], "ref_amplitude": 0.01}
    assert math.isfinite(HistorySession.from_features(1.0, bare).ln_current_ac_dc)
    assert math.isnan(HistorySession.from_features(1.0, {"mean_current_a": [1.0]}).ln_current_ac_dc)


def test_a_drop_of_the_current_ac_dc_ratio_is_flagged_by_that_indicator() -> None:
    # Friction of 5 % of hover torque on every rotor: -4.4 % on the ratio on the
    # emulator, against its 0.4 % session-to-session spread.
    rng = np.random.default_rng(11)
    delays = []
    for _ in range(40):
        a = assess_history(history(rng, 40, step_at=20, ac_dc=True, ac_dc_step=-0.044))
        assert a.flagged and a.indicator == "current AC/DC"
        assert a.change == pytest.approx(-0.044, abs=0.01)
        delays.append(_session_index(a.alarm_time_s) - 20)
    assert min(delays) >= 0 and max(delays) < 5


def test_healthy_histories_with_the_ac_dc_ratio_keep_the_stated_rate() -> None:
    rng = np.random.default_rng(12)
    flagged = sum(assess_history(history(rng, 40, ac_dc=True)).flagged for _ in range(100))
    # 100 x 40 sessions at 0.5 per 1,000: about 2 expected (fewer in the first sessions).
    assert flagged <= 6


def test_a_declared_payload_beyond_the_reference_is_not_predicted_until_fitted() -> None:
    rng = np.random.default_rng(13)
    sessions = history(rng, 30, payload_at=15, declared=True, ac_dc=True)
    ac = next(m for m in INDICATORS if m.name == "ln_current_ac_dc")
    tr = standardised_residuals(sessions, ac, CFG)
    # The first session with the payload lies beyond every reference session in
    # ln(1 + m_p/m0) and the slope is unfitted: not monitored. From the next one
    # the reference spans both masses and the slope is fitted.
    assert np.all(np.isfinite(tr.z[CFG.min_reference : 15]))
    assert math.isnan(tr.z[15])
    assert np.all(np.isfinite(tr.z[16:])) and "ln_mass" in tr.free
    # Without the rule the -4.7 % step would read as a change at once.
    blind = HistoryConfig(no_extrapolation=())
    assert abs(standardised_residuals(sessions, ac, blind).z[15]) > 5.0
    assert not assess_history(sessions).flagged


def test_a_payload_early_in_the_history_waits_for_its_fitted_slope() -> None:
    rng = np.random.default_rng(14)
    sessions = history(rng, 30, payload_at=3, declared=True, ac_dc=True)
    ac = next(m for m in INDICATORS if m.name == "ln_current_ac_dc")
    tr = standardised_residuals(sessions, ac, CFG)
    # Sessions 6..11 have both masses in their reference but too few sessions to
    # fit the slope: not monitored (a model without it would blur the payload
    # into its spread). From session 12 the slope is fitted.
    assert np.all(np.isnan(tr.z[: CFG.min_fit_sessions]))
    assert np.all(np.isfinite(tr.z[CFG.min_fit_sessions :]))
    speed = standardised_residuals(sessions, INDICATORS[0], CFG)
    assert np.all(np.isfinite(speed.z[CFG.min_reference :]))  # its mass exponent is fixed
