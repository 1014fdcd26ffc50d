"""The verdict table: severities, texts, NAMED_VALUE_FLOAT values and payloads."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta, timezone

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.reports import (
    NAMED_VALUE_NAMES,
    VERDICT_TABLE,
    SessionReport,
    iso_utc,
    json_safe,
    session_aborted_event,
    session_finished_event,
    session_report_from,
    session_started_event,
    session_state_event,
)
from companion.trend import TrendAssessment, TrendKind

T0 = datetime(2026, 12, 13, 13, 0, 0, tzinfo=UTC)


def _report(result: DiagnosisResult, **kw: object) -> SessionReport:
    return SessionReport(
        result=result,
        vehicle="sys1",
        started_utc=T0,
        finished_utc=T0 + timedelta(seconds=24.5),
        **kw,  # type: ignore[arg-type]
    )


RESULTS = {
    Verdict.HEALTHY: DiagnosisResult(
        Verdict.HEALTHY, s12=0.004, s34=-0.002, cm=-0.003, windows_used=7
    ),
    Verdict.LOCALIZED: DiagnosisResult(
        Verdict.LOCALIZED, rotors=(3,), s12=0.001, s34=0.071, cm=-0.01, windows_used=7
    ),
    Verdict.GLOBAL: DiagnosisResult(
        Verdict.GLOBAL, rotors=(1, 2, 3, 4), s12=0.001, s34=0.0, cm=-0.042, windows_used=7
    ),
    Verdict.INCONCLUSIVE: DiagnosisResult.inconclusive("only 1 valid window (need 3)"),
    Verdict.ABORTED: DiagnosisResult(Verdict.ABORTED, reason="tilt 23 deg beyond 20 deg"),
}


def test_table_covers_every_verdict_with_contract_severities() -> None:
    assert set(VERDICT_TABLE) == set(Verdict)
    expected = {
        Verdict.HEALTHY: mavlink.MAV_SEVERITY_INFO,
        Verdict.LOCALIZED: mavlink.MAV_SEVERITY_WARNING,
        Verdict.GLOBAL: mavlink.MAV_SEVERITY_NOTICE,
        Verdict.INCONCLUSIVE: mavlink.MAV_SEVERITY_NOTICE,
        Verdict.ABORTED: mavlink.MAV_SEVERITY_WARNING,
    }
    for verdict, result in RESULTS.items():
        severity, text = _report(result, baseline_present=True).statustext()
        assert severity == expected[verdict], verdict
        assert text.startswith("RH: ")


def test_texts_say_what_was_found() -> None:
    _, healthy = _report(RESULTS[Verdict.HEALTHY], baseline_present=True).statustext()
    assert "healthy" in healthy and "CM -0.3 %" in healthy
    _, loc = _report(RESULTS[Verdict.LOCALIZED], baseline_present=True).statustext()
    assert "rotor 3" in loc and "FAULT" in loc
    multi = DiagnosisResult(Verdict.LOCALIZED, rotors=(1, 3), s12=0.05, s34=0.06, windows_used=5)
    assert "rotors 1,3" in _report(multi).statustext()[1]
    _, glob = _report(RESULTS[Verdict.GLOBAL], baseline_present=True).statustext()
    assert "global" in glob and "-4.2 %" in glob
    _, inc = _report(RESULTS[Verdict.INCONCLUSIVE]).statustext()
    assert "inconclusive" in inc and "only 1 valid window" in inc
    _, ab = _report(RESULTS[Verdict.ABORTED]).statustext()
    assert "aborted" in ab and "tilt 23 deg" in ab


def test_trend_wording() -> None:
    glob = RESULTS[Verdict.GLOBAL]
    assert "trend: not assessed" in _report(glob).statustext()[1]
    short = TrendAssessment(TrendKind.INSUFFICIENT, "2 sessions")
    assert "trend: insufficient history" in _report(glob, trend=short).statustext()[1]
    env = TrendAssessment(TrendKind.ENVIRONMENT, "follows voltage")
    assert "trend: environment" in _report(glob, trend=env).statustext()[1]
    healthy = RESULTS[Verdict.HEALTHY]
    assert "trend" not in _report(healthy, trend=short).statustext()[1]
    deg = TrendAssessment(TrendKind.DEGRADATION, "fell")
    assert "trend: degradation" in _report(healthy, trend=deg).statustext()[1]


def test_without_baseline_the_common_mode_part_says_so() -> None:
    r = DiagnosisResult(Verdict.HEALTHY, s12=0.01, s34=0.0, cm=None, windows_used=7)
    text = _report(r, baseline_present=False).statustext()[1]
    assert "no baseline yet" in text
    assert math.isnan(dict(_report(r).named_values())["RH_CM"])


def test_named_values_follow_the_contract() -> None:
    values = _report(RESULTS[Verdict.LOCALIZED]).named_values()
    assert tuple(name for name, _ in values) == NAMED_VALUE_NAMES
    assert all(len(name) <= 10 for name in NAMED_VALUE_NAMES)
    d = dict(values)
    assert d == {
        "RH_VERDICT": 1.0,
        "RH_ROTORS": 4.0,
        "RH_S12": 0.001,
        "RH_S34": 0.071,
        "RH_CM": -0.01,
    }
    inc = dict(_report(RESULTS[Verdict.INCONCLUSIVE]).named_values())
    assert inc["RH_VERDICT"] == 3.0 and inc["RH_ROTORS"] == 0.0
    assert math.isnan(inc["RH_S12"]) and math.isnan(inc["RH_S34"]) and math.isnan(inc["RH_CM"])


def test_mqtt_payload_is_strict_json_with_the_contract_fields() -> None:
    trend = TrendAssessment(TrendKind.DEGRADATION, "fell 4 %", n_sessions=9, trend_p=0.01)
    rep = _report(
        RESULTS[Verdict.GLOBAL],
        trend=trend,
        baseline_present=True,
        session_id=42,
        bus_voltage_v=15.9,
        esc_temperature_c=(31.0, 32.5, math.nan, 30.0),
    )
    payload = rep.mqtt_payload()
    text = json.dumps(payload, allow_nan=False)
    back = json.loads(text)
    for key in (
        "verdict",
        "rotors",
        "s12",
        "s34",
        "cm",
        "started",
        "finished",
        "windows_used",
        "reason",
        "vehicle",
        "trend",
        "details",
    ):
        assert key in back
    assert back["verdict"] == "global"
    assert back["rotors"] == [1, 2, 3, 4]
    assert back["started"] == "2026-12-13T13:00:00.000Z"
    assert back["finished"] == "2026-12-13T13:00:24.500Z"
    assert back["duration_s"] == 24.5
    assert back["trend"]["kind"] == "degradation"
    assert back["severity"] == "notice"
    assert back["esc_temperature_c"] == [31.0, 32.5, None, 30.0]
    assert "trend: degradation" in back["text"]


def test_inconclusive_payload_carries_reason_and_nulls() -> None:
    back = json.loads(
        json.dumps(_report(RESULTS[Verdict.INCONCLUSIVE]).mqtt_payload(), allow_nan=False)
    )
    assert back["reason"] == "only 1 valid window (need 3)"
    assert back["s12"] is None and back["cm"] is None and back["trend"] is None


def test_details_are_made_json_safe() -> None:
    details = {
        "iso": np.array([0.1, np.nan]),
        "n": np.int64(3),
        "pair": (1, 2),
        "inf": float("inf"),
    }
    r = DiagnosisResult(Verdict.HEALTHY, s12=0.0, s34=0.0, details=details)
    back = json.loads(json.dumps(_report(r).mqtt_payload(), allow_nan=False))
    assert back["details"] == {"iso": [0.1, None], "n": 3, "pair": [1, 2], "inf": None}


def test_iso_utc_converts_zones_and_naive_is_utc() -> None:
    plus2 = timezone(timedelta(hours=2))
    assert iso_utc(datetime(2026, 1, 1, 14, 0, tzinfo=plus2)) == "2026-01-01T12:00:00.000Z"
    assert iso_utc(datetime(2026, 1, 1, 12, 0)) == "2026-01-01T12:00:00.000Z"


def test_events() -> None:
    start = session_started_event("sys1", T0, trigger="gcs", session_id=5)
    assert start == {
        "event": "session_start",
        "vehicle": "sys1",
        "time": "2026-12-13T13:00:00.000Z",
        "trigger": "gcs",
        "session_id": 5,
    }
    st = session_state_event("sys1", T0, from_state="gate", to_state="excite")
    assert (st["event"], st["from_state"], st["to_state"]) == ("state", "gate", "excite")
    ab = session_aborted_event("sys1", T0, reason="link lost")
    assert (ab["event"], ab["reason"], ab["severity"]) == ("session_abort", "link lost", "warning")
    fin = session_finished_event(_report(RESULTS[Verdict.LOCALIZED]))
    assert (fin["event"], fin["verdict"], fin["rotors"]) == ("session_finish", "localized", [3])
    for ev in (start, st, ab, fin):
        json.dumps(ev, allow_nan=False)


def test_render_text_names_the_rotor() -> None:
    text = _report(RESULTS[Verdict.LOCALIZED], baseline_present=True).render_text()
    assert "LOCALISED FAULT" in text and "rotor 3" in text


@pytest.mark.parametrize("value", [float("nan"), float("-inf")])
def test_json_safe_non_finite(value: float) -> None:
    assert json_safe({"x": value}) == {"x": None}


def test_session_report_from_the_session_core_report() -> None:
    session = pytest.importorskip("companion.session")
    md = session.SessionMetadata(
        trigger=session.TriggerSource.GROUND_STATION,
        started_local_s=10.0,
        finished_local_s=35.0,
        started_vehicle_s=100.0,
        finished_vehicle_s=125.0,
        excitation_start_vehicle_s=101.0,
        measure_start_vehicle_s=103.0,
        measure_end_vehicle_s=123.0,
        bus_voltage_mean_v=15.7,
        temperature_mean_c=(30.0, 31.0, 29.5, 30.5),
        esc_samples=5000,
        actuator_samples=5000,
        offsets_sent=1250,
        restore_confirmed=True,
        final_state=session.SessionState.FINISHED,
    )
    core = session.Report(
        result=RESULTS[Verdict.LOCALIZED], metadata=md, features={"version": 1, "n_rotors": 4}
    )
    rep = session_report_from(
        core,
        vehicle="sys1",
        started_utc=T0,
        finished_utc=T0 + timedelta(seconds=25),
        baseline_present=True,
    )
    assert rep.trigger == "ground_station"
    assert rep.bus_voltage_v == pytest.approx(15.7)
    assert rep.esc_temperature_c == (30.0, 31.0, 29.5, 30.5)
    assert rep.features == {"version": 1, "n_rotors": 4}
    assert rep.statustext()[0] == mavlink.MAV_SEVERITY_WARNING
    assert "features" not in rep.mqtt_payload()
