"""Channels that carry no response are refused, not scored (constant, stuck, quantised)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from companion.diagnosis import (
    Baseline,
    DiagnosisConfig,
    SessionAccumulator,
    SessionFeatures,
    Verdict,
    analyse_session,
    decide,
)
from companion.diagnosis.lockin import (
    CHANNEL_BELOW_STEP,
    CHANNEL_CONSTANT,
    CHANNEL_NO_RESPONSE,
    CHANNEL_OK,
    channel_status,
)
from tests.companion.diagnosis._synth import make_session, make_sitl_session

CFG = DiagnosisConfig()


def _session(seed: int, **kwargs: Any) -> SessionFeatures:
    s = make_session(np.random.default_rng(seed), **kwargs)
    return analyse_session(*s.arrays(), CFG)


def _sitl(seed: int, **kwargs: Any) -> SessionFeatures:
    s = make_sitl_session(np.random.default_rng(seed), **kwargs)
    return analyse_session(*s.arrays(), CFG)


@pytest.fixture(scope="module")
def baseline() -> Baseline:
    return Baseline.from_sessions([_session(100 + k) for k in range(6)], CFG)


@pytest.fixture(scope="module")
def sitl_baseline() -> Baseline:
    return Baseline.from_sessions([_sitl(200 + k) for k in range(5)], CFG)


# ----------------------------------------------------------------------------- the rule itself


def test_channel_status_constant_quantised_and_undetected() -> None:
    a = np.array
    # Constant: max == min, whatever the (rounding-level) fit says.
    code, snr = channel_status(a([1e-16]), a([1e-17]), a([0.0]), a([0.8]), a([0.8]), a([np.inf]), 3)
    assert code[0] == CHANNEL_CONSTANT and snr[0] == 0.0
    # 1 A steps, residual 0.3 A < q/2 (undithered): a 0.05 A response is within
    # the (2/pi) q worst-case quantisation error.
    code, _ = channel_status(a([0.05]), a([0.005]), a([0.3]), a([0.0]), a([2.0]), a([1.0]), 3)
    assert code[0] == CHANNEL_BELOW_STEP
    # The same steps dithered by 0.6 A of noise: quantisation is noise, the SNR decides.
    code, _ = channel_status(a([0.6]), a([0.05]), a([0.6]), a([0.0]), a([5.0]), a([1.0]), 3)
    assert code[0] == CHANNEL_OK
    # Undithered but a response of many steps (SITL rpm: 280 rpm on 19 rpm steps).
    code, snr = channel_status(a([280.0]), a([0.5]), a([5.0]), a([5e3]), a([7e3]), a([18.0]), 10)
    assert code[0] == CHANNEL_OK and 20 < snr[0] < 30
    # Fine resolution, response buried in noise.
    code, _ = channel_status(a([0.01]), a([0.02]), a([0.25]), a([7.0]), a([9.0]), a([1e-6]), 3)
    assert code[0] == CHANNEL_NO_RESPONSE


@pytest.mark.slow
def test_dead_channel_detection_false_alarm_matches_rayleigh() -> None:
    # Pure noise through the window fit: A/se must exceed 3 about exp(-4.5) = 1.1 %
    # of the time (the rule's stated false-detection rate per window).
    from companion.diagnosis.lockin import lockin_fit

    rng = np.random.default_rng(4)
    hits = 0
    runs = 3000
    for _ in range(runs):
        t = np.sort(rng.uniform(0.0, 2.0, 300))
        fit = lockin_fit(t, 0.8 + rng.normal(0, 0.25, t.size), CFG, centre_s=1.0)
        hits += fit.amplitude / fit.amplitude_se >= CFG.min_response_snr
    p = np.exp(-(CFG.min_response_snr**2) / 2)
    assert abs(hits / runs - p) < 4 * np.sqrt(p * (1 - p) / runs) + 0.004, hits / runs


# ----------------------------------------------------------------------------- current refused


def test_constant_current_is_refused_and_names_no_rotor(baseline: Baseline) -> None:
    s = make_session(np.random.default_rng(1))
    cur = s.current_a.copy()
    cur[:, 1] = 0.8  # ESC 2's current sensor faked / stuck
    ai = np.array([0.6, 0.6, 0.6 * 1.3, 0.6])  # and a real fault on rotor 3
    s3 = make_session(np.random.default_rng(1), amp_current_a=ai)
    cur3 = s3.current_a.copy()
    cur3[:, 1] = 0.8
    for current, expect in ((cur, ()), (cur3, (3,))):
        f = analyse_session(s.t_s, s.rpm, s.voltage_v, current, s.act_t_s, s.command, CFG)
        assert f.current_valid == (True, False, True, True)
        assert f.power_valid == (True, False, True, True)
        assert "ESC 2 current constant at 0.80 A: carries no response" in f.channel_reasons
        assert f.channels_used()["current"] == (1, 3, 4)
        assert np.all(np.isnan(np.asarray(f.amp_current_a)[:, 1]))
        r = decide(f, baseline, CFG)
        assert 2 not in r.rotors, r
        assert r.details["channels"]["current"] == [1, 3, 4]
        assert (
            "ESC 2 current constant at 0.80 A: carries no response" in r.details["refused_channels"]
        )
        # Pair (1,2) is not judged; pair (3,4) still is.
        assert "s12" not in r.details["statistics_used"]
        assert "s34" in r.details["statistics_used"]
        if expect:
            assert r.verdict is Verdict.LOCALIZED and r.rotors == expect, r
        json.dumps(dict(r.details), allow_nan=False)
        again = SessionFeatures.from_dict(json.loads(json.dumps(f.to_dict(), allow_nan=False)))
        assert again.current_valid == f.current_valid
        assert again.channel_reasons == f.channel_reasons


def test_all_current_constant_with_default_baseline_is_inconclusive() -> None:
    s = make_session(np.random.default_rng(2))
    f = analyse_session(
        s.t_s, s.rpm, s.voltage_v, np.full_like(s.current_a, 0.8), s.act_t_s, s.command, CFG
    )
    r = decide(f, None, CFG)
    assert r.verdict is Verdict.INCONCLUSIVE
    assert r.reason is not None and "current constant at 0.80 A" in r.reason
    assert r.rotors == ()


def test_one_amp_quantised_current_is_refused() -> None:
    rng = np.random.default_rng(3)
    ai = np.full(4, 0.02)  # a 0.02 A response...
    s = make_session(rng, amp_current_a=ai, mean_current_a=np.full(4, 0.8), current_noise=0.05)
    cur = np.round(s.current_a)  # ... reported in whole amperes
    f = analyse_session(s.t_s, s.rpm, s.voltage_v, cur, s.act_t_s, s.command, CFG)
    assert f.current_valid == (False,) * 4
    # Whole amperes with 0.05 A noise around 0.8 A: every sample reads 1 A.
    assert any("current constant at 1.00 A" in r for r in f.channel_reasons), f.channel_reasons
    # With noise that toggles the quantiser (0.25 A, still below q/2 of
    # dither), the step is seen and named.
    s = make_session(np.random.default_rng(3), amp_current_a=ai, mean_current_a=np.full(4, 0.8))
    f = analyse_session(s.t_s, s.rpm, s.voltage_v, np.round(s.current_a), s.act_t_s, s.command, CFG)
    assert f.current_valid == (False,) * 4
    assert all("current quantised to 1 A: the" in r for r in f.channel_reasons[::2]), (
        f.channel_reasons
    )
    assert "response is below one step" in f.channel_reasons[0]
    assert decide(f, None, CFG).verdict is Verdict.INCONCLUSIVE


def test_centiamp_current_and_integer_rpm_are_unchanged() -> None:
    # ESC_TELEMETRY's own resolution (rpm integer, current in cA) is far
    # finer than the noise: nothing is refused and the scores do not move.
    s = make_session(np.random.default_rng(6))
    f = analyse_session(*s.arrays(), CFG)
    q = analyse_session(
        s.t_s,
        np.round(s.rpm),
        s.voltage_v,
        np.round(s.current_a * 100) / 100,
        s.act_t_s,
        s.command,
        CFG,
    )
    assert f.channel_reasons == q.channel_reasons == ()
    assert (
        q.channels_used()
        == f.channels_used()
        == {
            "speed": (1, 2, 3, 4),
            "current": (1, 2, 3, 4),
            "power": (1, 2, 3, 4),
        }
    )
    assert q.s12 == pytest.approx(f.s12, abs=2e-3)


def test_stuck_rpm_invalidates_its_windows_with_the_reason() -> None:
    s = make_session(np.random.default_rng(4), duration_s=10.0)
    rpm = s.rpm.copy()
    rpm[:, 2] = 4500.0
    f = analyse_session(s.t_s, rpm, s.voltage_v, s.current_a, s.act_t_s, s.command, CFG)
    assert f.windows_used == 0
    assert "rotor 3: rpm stuck (constant in the window)" in f.invalid_reasons
    assert f.channel_reasons == ("ESC 3 rpm stuck at 4500 rpm: carries no response",)
    r = decide(f, None, CFG)
    assert r.verdict is Verdict.INCONCLUSIVE and r.reason is not None
    assert r.reason.startswith("ESC 3 rpm stuck at 4500 rpm: carries no response; only 0 valid")


def test_streaming_refuses_like_batch() -> None:
    s = make_session(np.random.default_rng(8), duration_s=8.0)
    cur = s.current_a.copy()
    cur[:, 3] = 0.8
    acc = SessionAccumulator(CFG)
    for k, t in enumerate(s.act_t_s):
        acc.add_actuator(t, tuple(s.command[k]))
    for k, t in enumerate(s.t_s):
        acc.add_esc(t, tuple(s.rpm[k]), tuple(s.voltage_v[k]), tuple(cur[k]))
    stream = acc.features()
    batch = analyse_session(s.t_s, s.rpm, s.voltage_v, cur, s.act_t_s, s.command, CFG)
    assert stream.current_valid == batch.current_valid == (True, True, True, False)
    assert stream.channel_reasons == batch.channel_reasons


# ----------------------------------------------------------------------------- ArduPilot SITL


def test_sitl_rpm_from_command_names_only_the_weak_rotor(sitl_baseline: Baseline) -> None:
    # rpm = 18.75 (pwm - 1150), noise-free; current 0.8 A on every motor;
    # motor 3 weak (kt 0.9). Before channels were refused the fake current's
    # steady state named rotors {3, 4}.
    for seed in range(3):
        f = _sitl(7 + seed, weak_rotor=3)
        assert f.current_valid == (False,) * 4
        r = decide(f, sitl_baseline, CFG)
        assert r.verdict in (Verdict.LOCALIZED, Verdict.INCONCLUSIVE), r
        assert set(r.rotors) <= {3}, r
        assert r.details["channels"] == {"speed": [1, 2, 3, 4], "current": [], "power": []}
        # Speed alone carries it: the weak rotor spins faster than its peers.
        assert r.rotors == (3,) and r.details["fault_type"] == {"3": "aerodynamic"}
        healthy = decide(_sitl(17 + seed), sitl_baseline, CFG)
        assert healthy.verdict is Verdict.HEALTHY, healthy
    # Without a vehicle baseline nothing usable is left: inconclusive, not a guess.
    r = decide(_sitl(7, weak_rotor=3), None, CFG)
    assert r.verdict is Verdict.INCONCLUSIVE and r.rotors == ()
    assert r.reason is not None and "ESC 1 current constant at 0.80 A" in r.reason


def test_sitl_rate_too_slow_is_inconclusive_naming_the_rate() -> None:
    f = _sitl(9, weak_rotor=3, rate_hz=10.0)
    r = decide(f, None, CFG)
    assert r.verdict is Verdict.INCONCLUSIVE
    assert r.reason is not None
    assert r.reason.startswith("ESC 1 telemetry at 10 Hz: too slow for a 5 Hz excitation"), r
    assert "(needs >= 25 Hz)" in r.reason
