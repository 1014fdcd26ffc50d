"""plan_excitation: frequency and window from the measured per-ESC telemetry rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.diagnosis import (
    DiagnosisConfig,
    ExcitationPlan,
    PlanRefusal,
    Verdict,
    analyse_session,
    decide,
    plan_excitation,
    plan_for_session,
)
from companion.diagnosis.plan import samples_needed
from tests.companion.diagnosis._synth import make_session

CFG = DiagnosisConfig()


def test_emulator_rates_give_the_default_excitation() -> None:
    plan = plan_excitation([250.0] * 4, 1.0, 5.0)
    assert isinstance(plan, ExcitationPlan)
    assert plan.frequency_hz == 5.0
    assert plan.window_s == pytest.approx(CFG.window_s)
    assert plan.max_gap_s == pytest.approx(CFG.max_gap_s)  # a quarter period
    cfg = plan.apply(CFG)
    assert cfg.excitation_freq_hz == 5.0 and cfg.max_gap_s == pytest.approx(0.05)


def test_slowest_esc_sets_the_frequency_with_count_margin() -> None:
    plan = plan_excitation([48.0, 10.0, 11.0, 50.0], 0.5, 8.0)
    assert isinstance(plan, ExcitationPlan)
    assert plan.slowest_esc == 2 and plan.slowest_rate_hz == 10.0
    # n - 3 sqrt(n) >= 50 -> n = 76.2 expected samples per 10-period window.
    assert samples_needed(5.0, 10) == pytest.approx(76.2, abs=0.1)
    assert plan.frequency_hz == pytest.approx(10.0 * 10 / samples_needed(5.0, 10))
    assert plan.samples_per_period == pytest.approx(7.62, abs=0.01)
    # Gap limit: two lost messages in a row (3.5 intervals of the slowest ESC),
    # within [T/4, T/2].
    assert plan.max_gap_s == pytest.approx(0.35)
    period = 1.0 / plan.frequency_hz
    assert 0.25 * period <= plan.max_gap_s <= 0.5 * period
    # A preferred frequency below the cap is used as is; above it, the cap.
    pref = plan_excitation([10.0] * 4, 0.5, 8.0, preferred_hz=1.0)
    assert isinstance(pref, ExcitationPlan) and pref.frequency_hz == 1.0
    capped = plan_excitation([10.0] * 4, 0.5, 8.0, preferred_hz=5.0)
    assert isinstance(capped, ExcitationPlan) and capped.frequency_hz == plan.frequency_hz


def test_too_slow_or_silent_esc_is_refused_with_the_rate() -> None:
    r = plan_excitation([50.0, 6.0, 50.0, 50.0], 5.0, 8.0)
    assert isinstance(r, PlanRefusal)
    assert r.reason.startswith("ESC 2 telemetry at 6 Hz: too slow for a 5 Hz excitation")
    assert r.slowest_rate_hz == 6.0
    assert r.needed_rate_hz == pytest.approx(5.0 * samples_needed(5.0, 10) / 10)
    silent = plan_excitation([50.0, 50.0, math.nan, 50.0], 1.0, 5.0)
    assert isinstance(silent, PlanRefusal) and silent.reason == "ESC 3 sends no telemetry"
    assert isinstance(plan_excitation([], 1.0, 5.0), PlanRefusal)
    with pytest.raises(ValueError):
        plan_excitation([50.0], 5.0, 1.0)
    with pytest.raises(ValueError):
        plan_excitation([50.0], 0.0, 1.0)


def test_all_windows_invalid_at_6_hz_names_the_rate() -> None:
    s = make_session(np.random.default_rng(2), rate_hz=6.0, loss=0.0)
    f = analyse_session(*s.arrays(), CFG)
    assert f.windows_used == 0
    assert f.esc_rate_hz == pytest.approx((6.0,) * 4, rel=0.02)
    r = decide(f, None, CFG)
    assert r.verdict is Verdict.INCONCLUSIVE and r.reason is not None
    assert r.reason.startswith("ESC 1 telemetry at 6 Hz: too slow for a 5 Hz excitation")
    assert "(needs >= 25 Hz)" in r.reason


def test_the_planned_excitation_makes_slow_telemetry_usable() -> None:
    # 10 Hz per ESC (ArduPilot ESC_TELEMETRY), 10 % lost, +-2 ms jitter: the
    # default 5 Hz excitation cannot work; the plan's frequency can.
    rng = np.random.default_rng(5)
    assert (
        decide(
            analyse_session(*make_session(rng, rate_hz=10.0, loss=0.1).arrays(), CFG), None, CFG
        ).verdict
        is Verdict.INCONCLUSIVE
    )
    plan = plan_excitation([9.0] * 4, 0.5, 8.0)
    assert isinstance(plan, ExcitationPlan)
    cfg = plan.apply(CFG)
    s = make_session(rng, rate_hz=10.0, loss=0.1, freq_hz=plan.frequency_hz, duration_s=60.0)
    f = analyse_session(*s.arrays(), cfg)
    # Most windows inside the session are valid (the two at each end are
    # partial; a window holding 3 lost messages in a row, ~8 % each, is not).
    interior = f.windows_total - 4
    assert f.windows_used >= interior / 2 and interior > 5, f.invalid_reasons
    assert decide(f, None, cfg).verdict is Verdict.HEALTHY
    assert np.median(np.asarray(f.amp_current_a)) == pytest.approx(0.6, rel=0.1)


def test_a_pinned_frequency_tolerates_a_slightly_lower_rate() -> None:
    # Planned from 25 Hz with the count margin, 3.28 Hz stays usable when the
    # measured rate reads 24.9 Hz next time (it needs only 5 samples per period
    # on average: 16.4 Hz); a free band would plan a little lower.
    cfg = DiagnosisConfig()
    first = plan_for_session([25.0] * 4, (2.0, 5.0), cfg, preferred_hz=5.0, measure_s=20.0)
    assert isinstance(first, ExcitationPlan)
    f = first.frequency_hz
    again = plan_for_session([24.9] * 4, (f, f), cfg, preferred_hz=f, measure_s=20.0)
    assert isinstance(again, ExcitationPlan) and again.frequency_hz == f
    too_slow = plan_for_session([16.0] * 4, (f, f), cfg, preferred_hz=f, measure_s=20.0)
    assert isinstance(too_slow, PlanRefusal)
    assert "needs >= 16.4 Hz" in too_slow.reason, too_slow.reason
