"""Speed-response scores (speed per unit command) for open-loop ESCs without a current channel."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from datetime import UTC, datetime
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
    session_statistics,
)
from companion.errors import ConfigError
from companion.reports import SessionReport
from tests.companion.diagnosis._synth import make_session

SPEED = DiagnosisConfig()
DUTY = DiagnosisConfig(esc_mode="duty")


def _no_current(seed: int, **kwargs: Any) -> SessionFeatures:
    # A current sensor that reports a constant (ArduPilot SITL, a faked sensor):
    # refused, so only the speed channel is left.
    s = make_session(
        np.random.default_rng(seed), amp_current_a=np.zeros(4), current_noise=0.0, **kwargs
    )
    return analyse_session(*s.arrays(), SPEED)


def _with_current(seed: int, **kwargs: Any) -> SessionFeatures:
    return analyse_session(*make_session(np.random.default_rng(seed), **kwargs).arrays(), SPEED)


@pytest.fixture(scope="module")
def speed_only_baseline() -> Baseline:
    return Baseline.from_sessions([_no_current(300 + k) for k in range(6)], SPEED)


def test_scores_are_log_ratios_of_speed_amplitudes() -> None:
    aw = np.array([150.0, 150.0 * 0.97, 150.0, 150.0])
    f = _no_current(1, amp_speed_rpm=aw, rpm_noise=2.0)
    med = f.speed_response_medians()
    assert med["w12"] == pytest.approx(math.log(1 / 0.97), abs=0.004)
    assert med["w34"] == pytest.approx(0.0, abs=0.004)
    assert med["w_iso_2"] == pytest.approx(math.log(0.97), abs=0.004)
    for m in (1, 3, 4):
        assert med[f"w_iso_{m}"] == pytest.approx(0.0, abs=0.004)
    stats = session_statistics(f)
    assert {"w12", "w34", "w_iso_1", "w_iso_4"} <= set(stats)
    # The stored features keep them (derived from the stored amplitudes).
    again = SessionFeatures.from_dict(json.loads(json.dumps(f.to_dict(), allow_nan=False)))
    assert again.speed_response_medians() == pytest.approx(med)
    assert f.to_dict()["summary"]["speed_response"]["w12"] == pytest.approx(med["w12"])


def test_duty_esc_names_the_rotor_whose_speed_response_drops(
    speed_only_baseline: Baseline,
) -> None:
    # Friction on rotor 2 of an open-loop ESC lowers its |dw/dd| (docs/DIAGNOSIS.md,
    # "Open-loop (duty) ESCs"); 3 % here, against a healthy scatter of ~0.3 %.
    weak = _no_current(7, amp_speed_rpm=np.array([150.0, 145.5, 150.0, 150.0]))
    r = decide(weak, speed_only_baseline, DUTY)
    assert r.verdict is Verdict.LOCALIZED and r.rotors == (2,), r
    assert r.details["scores"] == "speed-only"
    assert r.details["localised_by"] == {"2": "speed response"}
    assert {"w12", "w_iso_2"} <= set(r.details["speed_response_judged"])
    assert r.details["speed_response_deviation"]["w12"] > 0
    assert r.details["speed_response_deviation"]["w_iso_2"] < 0
    json.dumps(dict(r.details), allow_nan=False)
    now = datetime(2026, 12, 16, tzinfo=UTC)
    text = SessionReport(r, "sys1", now, now, baseline_present=True).summary()
    assert "speed-only scores" in text and "w12 +0.0" in text, text
    # A rise names its rotor too (a blade that loses drag torque unloads the
    # motor), and the same w12 > 0 then points at rotor 1, not at its partner.
    up = _no_current(7, amp_speed_rpm=np.array([154.5, 150.0, 150.0, 150.0]))
    r_up = decide(up, speed_only_baseline, DUTY)
    assert r_up.verdict is Verdict.LOCALIZED and r_up.rotors == (1,), r_up


def test_speed_esc_reports_but_never_judges_the_speed_response(
    speed_only_baseline: Baseline,
) -> None:
    # A speed loop holds the gain whatever the rotor: the same data must not name a rotor.
    weak = _no_current(7, amp_speed_rpm=np.array([150.0, 145.5, 150.0, 150.0]))
    r = decide(weak, speed_only_baseline, SPEED)
    assert r.verdict is not Verdict.LOCALIZED, r
    assert r.details["speed_response_judged"] == []
    assert r.details["speed_response_deviation"]["w12"] > 0
    assert r.details["scores"] == "speed-only"


def test_healthy_duty_sessions_stay_healthy(speed_only_baseline: Baseline) -> None:
    verdicts = [decide(_no_current(500 + k), speed_only_baseline, DUTY) for k in range(8)]
    assert all(v.verdict is Verdict.HEALTHY for v in verdicts), verdicts
    assert all(v.details["scores"] == "speed-only" for v in verdicts)


def test_valid_current_keeps_the_speed_response_out_of_the_decision() -> None:
    base = Baseline.from_sessions([_with_current(400 + k) for k in range(6)], SPEED)
    f = _with_current(9, amp_speed_rpm=np.array([150.0, 145.5, 150.0, 150.0]))
    r = decide(f, base, DUTY)
    assert r.details["speed_response_judged"] == []
    assert r.details["scores"] == "current and speed"
    assert "s12" in r.details["statistics_used"]


def test_a_baseline_without_speed_response_statistics_judges_none(
    speed_only_baseline: Baseline,
) -> None:
    # Baselines stored before these statistics existed carry no centre for them.
    old = replace(
        speed_only_baseline,
        centre={k: v for k, v in speed_only_baseline.centre.items() if not k.startswith("w")},
    )
    weak = _no_current(7, amp_speed_rpm=np.array([150.0, 145.5, 150.0, 150.0]))
    r = decide(weak, old, DUTY)
    assert r.details["speed_response_judged"] == []
    assert 2 not in r.rotors


def test_unknown_esc_mode_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="esc_mode must be one of speed, duty"):
        DiagnosisConfig(esc_mode="foc")


def _with_mean_speeds(f: SessionFeatures, factors: np.ndarray) -> SessionFeatures:
    return replace(f, mean_speed_rpm=tuple(float(v) for v in 6000.0 * factors))


def test_mean_speed_isolation_ignores_a_yaw_trim_but_keeps_a_thrust_share() -> None:
    f = _no_current(1)
    d = f.spin_pattern()
    assert d is not None and d.tolist() == [1.0, 1.0, -1.0, -1.0]
    # A yaw re-trim (a torque fault on the CCW pair with open-loop ESCs): the
    # CW rotors 3 and 4 speed up alike, 1 and 2 slow down alike. Not a thrust loss.
    trim = np.exp(np.array([-0.002, -0.002, 0.002, 0.002]))
    assert np.allclose(_with_mean_speeds(f, trim).speed_isolation(), 0.0, atol=1e-12)
    # Without the removal, rotors 3 and 4 would both read +0.004 (and be named).
    # kT x 0.9 on rotor 3 of a yaw-balanced quad-X (tests' sitl_speed_factors):
    # speeds 1.013, 1.013, 1.040, 0.986: the weak rotor's isolation stays.
    kt3 = np.array([1.0130, 1.0130, 1.0400, 0.9860])
    iso = _with_mean_speeds(f, kt3).speed_isolation()
    assert iso[2] == pytest.approx(math.log(1.04) - math.log(1.013), abs=5e-4)
    assert iso[2] > 0.02 and max(iso[0], iso[1], iso[3]) < 0.001
    # A layout without two spin pairs keeps the plain isolation.
    odd = replace(f, pairs=((1, 2),))
    assert odd.spin_pattern() is None


def test_a_thrust_loss_keeps_the_speed_response_from_naming_other_rotors(
    speed_only_baseline: Baseline,
) -> None:
    # kT loss on rotor 3: the mean speeds show it (rotor 3 faster than its peers),
    # and every rotor's operating point moved, so the speed responses moved too.
    # Here rotor 4's response is made to drop by 4 %, far outside its band: it
    # must not be named next to the weak rotor.
    speeds = 6000.0 * np.array([1.0130, 1.0130, 1.0400, 0.9860])
    f = _no_current(11, speed_rpm=speeds, amp_speed_rpm=np.array([150.0, 150.0, 150.0, 144.0]))
    r = decide(f, speed_only_baseline, DUTY)
    assert r.verdict is Verdict.LOCALIZED and r.rotors == (3,), r
    assert r.details["speed_response_deviation"]["w_iso_4"] < -0.03
    assert r.details["localised_by"] == {"3": "isolation"}
