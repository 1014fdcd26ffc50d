"""The gate plans the excitation from the measured ESC telemetry rates.

docs/DIAGNOSIS.md: the lock-in wants about seven fresh samples per excitation
period from every ESC; telemetry slower than the configured 5 Hz allows gets
a lower frequency (down to ``min_excitation_freq_hz``), a calibrated vehicle keeps
its baseline's frequency, and telemetry too slow for any gets a reasoned
inconclusive result before the vehicle is touched.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest

from companion.diagnosis import Baseline, DiagnosisConfig
from companion.diagnosis.plan import ExcitationPlan, PlanRefusal, samples_needed
from companion.diagnosis.result import Verdict
from companion.errors import ConfigError
from companion.excitation import ExcitationConfig
from companion.session import (
    CoreDiagnosis,
    DiagnosticSession,
    GateConfig,
    RequestMode,
    SendOffsets,
    SessionConfig,
    SessionState,
    StateChanged,
)
from tests.companion.session.test_machine import FakeAccumulator, FakeBackend, SimVehicle

S = SessionState


class PlanRecorder(FakeBackend):
    """The test backend, recording the plan each accumulator and decision got."""

    def __init__(self) -> None:
        super().__init__()
        self.plans: list[ExcitationPlan | None] = []

    def new_accumulator(self, plan: ExcitationPlan | None = None) -> FakeAccumulator:
        self.plans.append(plan)
        return super().new_accumulator(plan)


def _fly(
    esc_hz: float,
    baseline: object | None = None,
    frequency_hz: float | None = None,
    **config: object,
) -> tuple[SimVehicle, PlanRecorder]:
    kw: dict[str, object] = {
        "measure_s": 20.0,
        "gate": GateConfig(steady_time_s=2.0),
        "gate_timeout_s": 60.0,
        "excitation": ExcitationConfig(ramp_s=1.0),
    }
    kw.update(config)
    backend = PlanRecorder()
    session = DiagnosticSession(SessionConfig(**kw), backend)  # type: ignore[arg-type]
    sim = SimVehicle(session, esc_hz=esc_hz)
    sim.run_until(0.5)
    sim.start(baseline=baseline, frequency_hz=frequency_hz)
    sim.run_to_state(S.FINISHED)
    return sim, backend


def _expected_hz(rate_hz: float) -> float:
    cfg = DiagnosisConfig()
    return rate_hz * cfg.window_periods / samples_needed(5.0, cfg.window_periods)


def _zero_crossing_hz(sim: SimVehicle) -> float:
    """Frequency of rotor 1's offsets while measuring, from their sign changes."""
    rows = [(v, so.offsets[0]) for _, v, so, st in sim.sent if st is S.MEASURING]
    v = np.array([r[0] for r in rows])
    x = np.array([r[1] for r in rows])
    flips = np.count_nonzero(np.diff(np.sign(x)) != 0)
    return float(flips / (2.0 * (v[-1] - v[0])))


def test_full_rate_telemetry_keeps_the_configured_excitation() -> None:
    sim, backend = _fly(250.0)
    rep = sim.reports()[0]
    assert rep.metadata.excitation_frequency_hz == 5.0
    (plan,) = backend.plans
    assert plan is not None and plan.frequency_hz == 5.0
    assert _zero_crossing_hz(sim) == pytest.approx(5.0, rel=0.03)


def test_slow_telemetry_lowers_the_frequency_and_says_so() -> None:
    sim, backend = _fly(25.0)
    want = _expected_hz(25.0)  # 3.3 Hz: 7.6 samples per period at 25 Hz
    assert 2.0 < want < 5.0
    rep = sim.reports()[0]
    assert rep.result.verdict is Verdict.HEALTHY  # the fake backend's verdict: it ran
    assert rep.metadata.excitation_frequency_hz == pytest.approx(want, rel=0.05)
    (plan,) = backend.plans
    assert plan is not None and plan.frequency_hz == pytest.approx(want, rel=0.05)
    # The diagnosis got the same plan as the accumulator.
    assert backend.decided and len(backend.decided) == 1
    assert _zero_crossing_hz(sim) == pytest.approx(plan.frequency_hz, rel=0.05)
    why = [a.reason for _, _, a in sim.actions if isinstance(a, StateChanged) and a.reason]
    assert any("excitation at 3.3 Hz for ESC telemetry at 25 Hz" in w for w in why), why


def test_too_slow_for_any_allowed_frequency_is_refused_before_the_vehicle_moves() -> None:
    sim, backend = _fly(10.0)
    rep = sim.reports()[0]
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    reason = rep.result.reason or ""
    assert "telemetry at 10 Hz: too slow for a 2 Hz excitation" in reason, reason
    assert "SIM_ESC_RATE" in reason  # the generic stack's hint
    assert not [a for _, _, a in sim.actions if isinstance(a, (RequestMode, SendOffsets))]
    assert backend.plans == []


def test_a_lower_allowed_band_admits_10_hz_telemetry() -> None:
    sim, backend = _fly(10.0, min_excitation_freq_hz=1.0, measure_s=30.0)
    (plan,) = backend.plans
    assert plan is not None and plan.frequency_hz == pytest.approx(_expected_hz(10.0), rel=0.05)
    assert sim.reports()[0].result.verdict is Verdict.HEALTHY


def test_a_baseline_pins_its_frequency() -> None:
    at3 = replace(Baseline.default(DiagnosisConfig()), excitation_freq_hz=3.0)
    sim, backend = _fly(250.0, baseline=at3)
    (plan,) = backend.plans
    assert plan is not None and plan.frequency_hz == 3.0
    assert sim.reports()[0].metadata.excitation_frequency_hz == 3.0


def test_telemetry_too_slow_for_the_baselines_frequency_asks_for_recalibration() -> None:
    at5 = replace(Baseline.default(DiagnosisConfig()), excitation_freq_hz=5.0)
    sim, backend = _fly(25.0, baseline=at5)
    rep = sim.reports()[0]
    assert rep.result.verdict is Verdict.INCONCLUSIVE
    reason = rep.result.reason or ""
    assert "the baseline was made at 5 Hz; recalibrate" in reason, reason
    assert backend.plans == []


def test_min_frequency_must_lie_below_the_excitation_frequency() -> None:
    with pytest.raises(ConfigError, match="min_excitation_freq_hz"):
        SessionConfig(min_excitation_freq_hz=6.0)
    with pytest.raises(ConfigError, match="min_excitation_freq_hz"):
        SessionConfig(min_excitation_freq_hz=math.nan)


def _core_plan(rates: Sequence[float], measure_s: float) -> ExcitationPlan | PlanRefusal:
    return CoreDiagnosis(DiagnosisConfig()).plan(
        rates, (1.0, 5.0), preferred_hz=5.0, measure_s=measure_s
    )


def test_core_plan_refuses_windows_that_do_not_fit_the_measurement() -> None:
    # 10 Hz telemetry allows 1.3 Hz: 7.6 s windows, 3 of them (half-overlapping)
    # need 15 s of measurement.
    short = _core_plan([10.0] * 4, measure_s=12.0)
    assert isinstance(short, PlanRefusal)
    assert "need 15 s of measurement (measure_s is 12 s)" in short.reason, short.reason
    ok = _core_plan([10.0] * 4, measure_s=20.0)
    assert isinstance(ok, ExcitationPlan)
    cfg = ok.apply(DiagnosisConfig())
    assert cfg.excitation_freq_hz == ok.frequency_hz
    assert CoreDiagnosis(DiagnosisConfig()).new_accumulator(ok) is not None


def test_a_pinned_frequency_wins_over_the_baseline_and_the_rates() -> None:
    # A calibration's later sessions excite at its first session's frequency.
    at5 = replace(Baseline.default(DiagnosisConfig()), excitation_freq_hz=5.0)
    sim, backend = _fly(250.0, baseline=at5, frequency_hz=3.0)
    (plan,) = backend.plans
    assert plan is not None and plan.frequency_hz == 3.0
    sim, backend = _fly(25.0, frequency_hz=5.0)
    reason = sim.reports()[0].result.reason or ""
    assert "(this calibration excites at 5 Hz)" in reason, reason
    assert backend.plans == []
