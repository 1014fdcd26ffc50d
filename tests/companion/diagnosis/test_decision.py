"""Decision and baseline: verdicts on synthetic sessions, and never an exception."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from companion.diagnosis import (
    Baseline,
    DiagnosisConfig,
    SessionFeatures,
    Verdict,
    analyse_session,
    decide,
)
from companion.errors import BaselineError
from tests.companion.diagnosis._synth import make_session

CFG = DiagnosisConfig()


def _session(seed: int, **kwargs: Any) -> SessionFeatures:
    s = make_session(np.random.default_rng(seed), **kwargs)
    return analyse_session(*s.arrays(), CFG)


@pytest.fixture(scope="module")
def baseline() -> Baseline:
    return Baseline.from_sessions([_session(100 + k) for k in range(6)], CFG)


def test_healthy_session_is_healthy(baseline: Baseline) -> None:
    r = decide(_session(7), baseline, CFG)
    assert r.verdict is Verdict.HEALTHY, r
    assert r.cm is not None and abs(r.cm) < 0.01
    assert r.windows_used >= CFG.min_windows


@pytest.mark.parametrize("rotor", [1, 2, 3, 4])
def test_single_rotor_fault_is_localised_by_sign(baseline: Baseline, rotor: int) -> None:
    ai = np.full(4, 0.6)
    ai[rotor - 1] *= 1.15
    r = decide(_session(8, amp_current_a=ai), baseline, CFG)
    assert r.verdict is Verdict.LOCALIZED, r
    assert r.rotors == (rotor,)
    assert r.rotor_mask == 1 << (rotor - 1)


def test_same_pair_fault_named_by_isolation(baseline: Baseline) -> None:
    # Both rotors of pair (1,2): the pair score cannot see it, isolation does.
    ai = np.array([0.69, 0.69, 0.6, 0.6])
    i0 = np.array([8.4, 8.4, 8.0, 8.0])
    r = decide(_session(9, amp_current_a=ai, mean_current_a=i0), baseline, CFG)
    assert abs(r.s12) < 0.05
    assert r.verdict is Verdict.LOCALIZED, r
    assert r.rotors == (1, 2)


def test_common_mode_change_is_global(baseline: Baseline) -> None:
    r = decide(_session(10, amp_speed_rpm=np.full(4, 150.0 * 0.85)), baseline, CFG)
    assert r.verdict is Verdict.GLOBAL, r
    assert r.cm == pytest.approx(-0.15, abs=0.01)


def test_default_baseline_has_no_cm() -> None:
    r = decide(_session(11), None, CFG)
    assert r.verdict is Verdict.HEALTHY
    assert r.cm is None


def test_baseline_json_round_trip(baseline: Baseline) -> None:
    again = Baseline.from_json(baseline.to_json())
    assert again.centre == pytest.approx(dict(baseline.centre))
    assert again.spread == pytest.approx(dict(baseline.spread))
    assert again.n_sessions == baseline.n_sessions == 6
    f = _session(12)
    assert decide(f, again, CFG) == decide(f, baseline, CFG)
    with pytest.raises(BaselineError):
        Baseline.from_json('{"format": "something else"}')
    with pytest.raises(BaselineError):
        Baseline.from_json("not json")


def test_baseline_needs_a_usable_session() -> None:
    s = make_session(np.random.default_rng(1), duration_s=1.0)
    with pytest.raises(BaselineError):
        Baseline.from_sessions([analyse_session(*s.arrays(), CFG)], CFG)


def _bad_inputs() -> dict[str, tuple[np.ndarray, ...]]:
    s = make_session(np.random.default_rng(5), duration_s=8.0)
    t, rpm, v, i, ta, c = s.arrays()
    nan_rpm = rpm.copy()
    nan_rpm[:, 2] = np.nan
    inf_cur = i.copy()
    inf_cur[:, 0] = np.inf
    zero = rpm.copy()
    zero[:, 1] = 0.0
    return {
        "all nan": (t, np.full_like(rpm, np.nan), v, i, ta, c),
        "rotor 3 nan": (t, nan_rpm, v, i, ta, c),
        "inf current": (t, rpm, v, inf_cur, ta, c),
        "zero rpm": (t, zero, v, i, ta, c),
        "missing rotor": (t, rpm[:, :3], v[:, :3], i[:, :3], ta, c),
        "no actuator": (t, rpm, v, i, ta[:0], c[:0]),
        "nan times": (np.full_like(t, np.nan), rpm, v, i, ta, c),
        "empty": (t[:0], rpm[:0], v[:0], i[:0], ta[:0], c[:0]),
        "too short": (t[:100], rpm[:100], v[:100], i[:100], ta, c),
    }


@pytest.mark.parametrize("case", list(_bad_inputs()))
def test_bad_data_gives_inconclusive_with_reason(case: str, baseline: Baseline) -> None:
    t, rpm, v, i, ta, c = _bad_inputs()[case]
    f = analyse_session(t, rpm, v, i, ta, c, CFG)
    for base in (baseline, None):
        r = decide(f, base, CFG)
        assert r.verdict is Verdict.INCONCLUSIVE, (case, r)
        assert r.reason
    assert math.isnan(decide(f, baseline, CFG).s12)


def test_layout_mismatch_is_inconclusive(baseline: Baseline) -> None:
    hexa = DiagnosisConfig(
        n_rotors=6, pairs=((1, 2),), excitation_pattern=(1.0, 1.0, -1.0, -1.0, 1.0, -1.0)
    )
    r = decide(_session(3), baseline, hexa)
    assert r.verdict is Verdict.INCONCLUSIVE
    assert r.reason is not None and "layout" in r.reason


def test_isolation_adds_a_rotor_of_a_pair_that_stayed_in_band(baseline: Baseline) -> None:
    # Rotor 1's pair score is out; in pair (3,4) only rotor 3's mean speed rose
    # (a thrust loss whose lock-in signature is still inside the band).
    ai = np.array([0.6 * 1.15, 0.6, 0.6, 0.6])
    w0 = np.array([6000.0, 6000.0, 6000.0 * 1.025, 6000.0 * 0.975])
    i0 = 8.0 * (w0 / 6000.0) ** 3  # aerodynamic power ~ w^3 at an unchanged P/w^3
    r = decide(_session(13, amp_current_a=ai, speed_rpm=w0, mean_current_a=i0), baseline, CFG)
    assert r.verdict is Verdict.LOCALIZED, r
    assert r.rotors == (1, 3)
    assert r.details["localised_by"] == {"1": "pairwise", "3": "isolation"}
    assert r.details["fault_type"]["3"] == "aerodynamic"


def test_result_details_are_strict_json(baseline: Baseline) -> None:
    import json

    ai = np.array([0.69, 0.6, 0.6, 0.6])
    for f in (_session(14, amp_current_a=ai), _session(15)):
        r = decide(f, baseline, CFG)
        json.dumps(dict(r.details), allow_nan=False)


def test_two_session_baseline_does_not_judge_common_mode() -> None:
    # Two healthy sessions cannot show the between-session drift of the
    # common-mode statistics: they are reported, not decided on.
    base = Baseline.from_sessions([_session(40), _session(41)], CFG)
    assert not math.isfinite(base.spread["ln_cm"])
    drifted = _session(42, gain=np.full(4000, 1.02))
    r = decide(drifted, base, CFG)
    assert r.verdict is Verdict.HEALTHY, r
    assert r.cm == pytest.approx(0.02, abs=0.005)
    # ... while the ratio statistics have a within-session spread and work.
    ai = np.array([0.6 * 1.15, 0.6, 0.6, 0.6])
    assert decide(_session(43, amp_current_a=ai), base, CFG).rotors == (1,)


def test_short_session_is_judged_by_its_own_wider_scatter(baseline: Baseline) -> None:
    def mean_band(duration_s: float) -> float:
        bands = []
        for seed in range(50, 56):
            r = decide(_session(seed, duration_s=duration_s), baseline, CFG)
            assert r.verdict is Verdict.HEALTHY, r
            bands += list(r.details["pair_band"].values())
        return float(np.mean(bands))

    # 3 valid windows scatter ~2.5x more than 18; their own (noisy, low) scatter
    # estimate widens the band on average (without it the ratio would be 1).
    assert mean_band(5.0) > 1.1 * mean_band(20.0)


def test_baseline_records_its_excitation_frequency(baseline: Baseline) -> None:
    assert baseline.excitation_freq_hz == CFG.excitation_freq_hz
    assert Baseline.from_json(baseline.to_json()).excitation_freq_hz == CFG.excitation_freq_hz
    assert Baseline.default(CFG).excitation_freq_hz is None


def test_baseline_refuses_sessions_at_different_frequencies() -> None:
    cfg3 = replace(CFG, excitation_freq_hz=3.0)
    at3 = analyse_session(*make_session(np.random.default_rng(5), freq_hz=3.0).arrays(), cfg3)
    with pytest.raises(BaselineError, match="different excitation frequencies"):
        Baseline.from_sessions([_session(3), _session(4), at3], CFG)


def test_a_session_at_another_frequency_than_the_baseline_is_inconclusive(
    baseline: Baseline,
) -> None:
    cfg3 = replace(CFG, excitation_freq_hz=3.0)
    at3 = analyse_session(*make_session(np.random.default_rng(6), freq_hz=3.0).arrays(), cfg3)
    r = decide(at3, baseline, cfg3)
    assert r.verdict is Verdict.INCONCLUSIVE
    reason = r.reason or ""
    assert "baseline made at 5 Hz" in reason and "3 Hz" in reason, reason
    # ... while the same session against the default baseline is judged.
    assert decide(at3, None, cfg3).verdict is Verdict.HEALTHY
